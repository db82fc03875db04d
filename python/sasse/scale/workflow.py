"""``sasse train --scheduler`` / ``--keep-stats``, ``sasse update``, ``sasse strip``: the
logic behind the CLI's scale options.

Scheduler names: ``none`` (this process, no Dask), ``local`` (a
:class:`distributed.LocalCluster` of one single-threaded worker process per core) or a
scheduler address ``tcp://host:8786``.  ``auto`` is ``local`` when the training split
has more than :data:`LOCAL_THRESHOLD_IMAGES` images, ``none`` below.

An address is probed before any work (:func:`probe_scheduler`): nothing listening, a
server that accepts and never answers (:data:`HANDSHAKE_TIMEOUT`), one that answers
something other than the Dask protocol, or a scheduler without workers is a
:class:`SchedulerError` (one line in the CLI).  Once connected, every wait on the cluster
goes through :func:`completed`, which pings the scheduler while it waits: no reply for
:data:`SILENCE_TIMEOUT` seconds is a :class:`SchedulerError` too (a long task on a live
scheduler is no error).
"""
from __future__ import annotations

import asyncio
import contextlib
import os
import time
from pathlib import Path

import numpy as np

__all__ = ["LOCAL_THRESHOLD_IMAGES", "HANDSHAKE_TIMEOUT", "SILENCE_TIMEOUT", "SchedulerError", "resolve_scheduler",
           "uses_store", "probe_scheduler", "connect", "completed", "result", "results", "scatter", "train_scaled",
           "store_plan", "build_landmarks", "refuse_store_options"]

#: Above this many training images ``--scheduler auto`` starts a LocalCluster: at the
#: default VLAD d = 1,024 that is 200 MB of float32 descriptors and about 15 minutes of
#: extraction on one core (measured ~18 images/s a core for 640 x 480 RootSIFT-VLAD),
#: where the cluster's start (a few seconds) no longer matters.
LOCAL_THRESHOLD_IMAGES = 50_000
#: Images whose local features fit the codebook (VLAD / GMM) of a scaled training run:
#: all of them up to this many, which is the in-memory route's rule, so both routes fit
#: the same codebook on scenes of up to 1,000 training images (the built-in scenes have
#: 600); at most ~0.5 GB of RootSIFT (1,000 features of 128 float32 an image) held here.
CODEBOOK_IMAGES = 1000

#: Seconds a scheduler address has to accept the connection and answer the handshake.
HANDSHAKE_TIMEOUT = 10.0
#: Seconds without any reply from a connected scheduler after which a wait fails.
SILENCE_TIMEOUT = 60.0
#: Seconds between the pings of a wait (each bounded by as much).
PING_INTERVAL = 5.0
#: What a timed-out Dask call raises (one class from Python 3.11 on, two before).
_TIMEOUTS = (TimeoutError, asyncio.TimeoutError)


class SchedulerError(ValueError):
    """A Dask scheduler address that cannot be used: unreachable, silent, not a Dask
    scheduler, without workers, or silent for :data:`SILENCE_TIMEOUT` s in the middle of
    the work.  ``.address``, ``.what``."""

    def __init__(self, address, what):
        self.address, self.what = address, what
        super().__init__(f"Dask scheduler {address}: {what}")


def resolve_scheduler(name: str, n_images: int) -> str:
    """``auto`` → ``local`` above the threshold, else ``none``; addresses pass through."""
    if name == "auto":
        return "local" if n_images > LOCAL_THRESHOLD_IMAGES else "none"
    if name in ("none", "local") or "://" in name:
        return name
    raise ValueError(f"scheduler must be auto, none, local or an address such as tcp://host:8786, got {name!r}")


def uses_store(scheduler: str, dataset_path, fmt="auto", keep_stats=False, store_dir=None, dedupe=False,
               images_dir=None, test_list=None, skip_missing=False) -> bool:
    """Whether ``sasse train`` goes through a descriptor store (:func:`train_scaled`):
    asked for by ``--keep-stats`` or ``--store``, a scheduler other than none, or
    ``auto`` above the threshold; else the in-memory fit (:func:`sasse.workflow.train`)."""
    if keep_stats or store_dir is not None:
        return True
    if scheduler == "auto":
        import warnings

        from sasse.datasets import DatasetWarning, load_dataset

        with warnings.catch_warnings():    # only counted here: the training's own load warns
            warnings.simplefilter("ignore", DatasetWarning)
            ds = load_dataset(dataset_path, fmt, dedupe=dedupe, images_dir=images_dir, test_list=test_list,
                              skip_missing=skip_missing)
            scheduler = resolve_scheduler(scheduler, len(ds.split("train")))
    return resolve_scheduler(scheduler, 0) != "none"


def _tcp_refuses(address, timeout) -> str | None:
    """Why a plain TCP connection to a ``tcp://host:port`` address fails at once (refused,
    unknown host), else None; other schemes are left to Dask's own connect."""
    import socket

    if not address.startswith("tcp://"):
        return None
    host, _, port = address[len("tcp://"):].rpartition(":")
    if not host or not port.isdigit():
        return f"expected tcp://HOST:PORT, got {address!r}"
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return None
    except socket.timeout:
        return None                         # slow network: Dask's connect has the deadline
    except OSError as e:
        return f"cannot connect ({e.strerror or e}); is a scheduler running there (dask scheduler)?"


def probe_scheduler(address: str, timeout: float | None = None) -> dict:
    """The scheduler's ``identity`` (type, address, workers), asked over a fresh
    connection whose TCP connect, handshake and reply together must take less than
    ``timeout`` seconds (default :data:`HANDSHAKE_TIMEOUT`); :class:`SchedulerError`
    otherwise, or when the reply is not a scheduler's or it has no workers."""
    from sasse.scale import require_dask

    require_dask()
    from distributed.comm import connect as comm_connect

    timeout = HANDSHAKE_TIMEOUT if timeout is None else float(timeout)
    why = _tcp_refuses(address, timeout)
    if why is not None:
        raise SchedulerError(address, why)

    async def ask():
        comm = await comm_connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    async def bounded():
        return await asyncio.wait_for(ask(), timeout)

    try:
        reply = asyncio.run(bounded())
    except asyncio.TimeoutError:
        raise SchedulerError(address, f"no answer within {timeout:g} s (the connection is accepted but the "
                                      f"Dask handshake gets no reply: is this a Dask scheduler's port?)") from None
    except OSError as e:          # Dask's CommClosedError too: the peer hung up
        raise SchedulerError(address, f"cannot talk to it: {' '.join(str(e).split()) or type(e).__name__}") from None
    except Exception as e:        # junk bytes: a huge frame length (MemoryError), bad msgpack, ...
        raise SchedulerError(address, f"answers something that is not the Dask protocol ({type(e).__name__}: "
                                      f"{' '.join(str(e).split())[:120]})") from None
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        raise SchedulerError(address, f"is not a Dask scheduler (its identity: {str(reply)[:120]})")
    if not reply.get("workers"):
        raise SchedulerError(address, "has no workers; start some (dask worker ADDRESS) or use --scheduler local")
    return reply


def _alive(client) -> bool:
    """Whether the scheduler answers an ``identity`` call within :data:`PING_INTERVAL` s."""
    try:
        client.sync(client.scheduler.identity, callback_timeout=PING_INTERVAL)
        return True
    except (*_TIMEOUTS, OSError):
        return False


def completed(client, futures, silence: float | None = None):
    """Yield ``futures`` as they finish, pinging the scheduler while none does; a
    :class:`SchedulerError` when it answered nothing for ``silence`` seconds (default
    :data:`SILENCE_TIMEOUT`)."""
    import distributed

    silence = SILENCE_TIMEOUT if silence is None else silence
    pending, heard = set(futures), time.monotonic()
    while pending:
        try:
            done, pending = distributed.wait(list(pending), timeout=PING_INTERVAL, return_when="FIRST_COMPLETED")
        except _TIMEOUTS:
            done = set()
        if done:
            heard = time.monotonic()
            yield from done
        elif _alive(client):
            heard = time.monotonic()
        elif time.monotonic() - heard > silence:
            raise SchedulerError(getattr(client.scheduler, "address", "?"),
                                 f"no reply for {silence:g} s (the scheduler stopped answering); the finished "
                                 f"shards of an extraction are kept, run the command again to resume")


def result(client, future):
    """``future.result()`` within :data:`SILENCE_TIMEOUT` seconds (the data of a finished
    task, fetched from its worker)."""
    try:
        return future.result(timeout=SILENCE_TIMEOUT)
    except _TIMEOUTS:
        raise SchedulerError(getattr(client.scheduler, "address", "?"),
                             f"fetching a result got no reply for {SILENCE_TIMEOUT:g} s") from None


def results(client, futures) -> list:
    """The results of ``futures`` in their order, each waited for by :func:`completed`
    and fetched by :func:`result`."""
    for _ in completed(client, futures):
        pass
    return [result(client, f) for f in futures]


def scatter(client, value):
    """``client.scatter(value, broadcast=True)`` within :data:`SILENCE_TIMEOUT` seconds."""
    try:
        return client.scatter(value, broadcast=True, timeout=SILENCE_TIMEOUT)
    except _TIMEOUTS:
        raise SchedulerError(getattr(client.scheduler, "address", "?"),
                             f"scattering data got no reply for {SILENCE_TIMEOUT:g} s") from None


@contextlib.contextmanager
def connect(scheduler: str):
    """A ``distributed.Client`` for ``local`` or an address (probed first:
    :func:`probe_scheduler`), None for ``none``."""
    if scheduler == "none":
        yield None
        return
    from sasse._pool import sigint_blocked
    from sasse.scale import require_dask

    # --scheduler local: the worker processes must never see a terminal's Ctrl-C (they
    # would print tracebacks); only this process handles it (one line, the cluster
    # closed).  Dask spawns them from its event-loop thread, which `import distributed`
    # starts: imported with SIGINT blocked, that thread and every process it starts keep
    # it blocked, and a Ctrl-C meanwhile is delivered here right after.  (A library caller
    # that imported distributed before gets workers that see SIGINT, as Dask's own.)
    with sigint_blocked() if scheduler == "local" else contextlib.nullcontext():
        _, distributed = require_dask()
    if scheduler == "local":
        with sigint_blocked():
            cluster = distributed.LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1,
                                               silence_logs="ERROR")
        with cluster, distributed.Client(cluster) as client:
            yield client
    else:
        probe_scheduler(scheduler)
        try:
            client = distributed.Client(scheduler, timeout=f"{HANDSHAKE_TIMEOUT:g}s")
        except OSError as e:
            raise SchedulerError(scheduler, f"cannot connect: {e}") from None
        with client:
            yield client


def refuse_store_options(option: str, scheduler="auto", keep_stats=False, store_dir=None) -> None:
    """ValueError naming ``option`` (a route of ``sasse train`` that trains in memory) when
    the out-of-core route is asked for too: ``keep_stats``, ``store_dir`` or a scheduler
    other than auto and none."""
    if keep_stats or store_dir is not None or scheduler not in ("auto", "none"):
        raise ValueError(f"{option}: the out-of-core route (--scheduler local or an address, --store, --keep-stats) "
                         f"trains on the dataset's images; leave out --scheduler, --store and --keep-stats")


def store_plan(*, paper=False, budget=None, objective="both", r=None, clusters=None, precision=None, encoding=None,
               decoder=None, rotation=None, keep_stats=False, report=None, vlad_sizes=None, cache_dir=None,
               map_budget=None, landmarks="auto", log=None,
               route="the out-of-core route (--scheduler local or an address, --store, --keep-stats)") -> dict:
    """The fixed configuration (SASSE parameters) that the out-of-core route trains, from
    the options of ``sasse train`` (:func:`sasse.workflow.train_plan`: the same rule as
    the in-memory route, so both give the same model), or ValueError naming the option
    that this route cannot honour:

    * no configuration, ``budget``, ``report`` or ``vlad_sizes``: the in-memory route
      selects a configuration on validation (:func:`sasse.selection.select_images`);
      this route does not, so it asks for one (--paper or --encoding/--precision/--r/
      --clusters/--rotation) or for ``--scheduler none``;
    * ``cache_dir``: the in-memory route's feature cache; this route keeps its
      descriptors in its store (``--store``), resumable;
    * ``map_budget`` without ``landmarks``.

    With ``keep_stats`` and no ``rotation``, the rotation is the canonical quaternion
    (logged): ``sasse update`` keeps the quaternion arithmetic of the statistics.
    ``route``: how the messages name the route."""
    from sasse.workflow import train_plan

    mode, plan = train_plan(paper=paper, budget=budget, objective=objective, r=r, clusters=clusters,
                            precision=precision, encoding=encoding, decoder=decoder, rotation=rotation)
    if mode == "select" or report is not None or vlad_sizes is not None:
        what = "--budget" if budget is not None else "--report" if report is not None else \
            "--vlad-sizes" if vlad_sizes is not None else "no configuration"
        raise ValueError(f"{what}: {route} trains a fixed configuration and does not run the selection; give "
                         f"--paper or --encoding/--precision/--r/--clusters/--rotation, or --scheduler none to "
                         f"select in memory")
    if cache_dir is not None:
        raise ValueError(f"--cache: {route} keeps its descriptors in its store (--store DIR, resumable), not in a "
                         f"feature cache; leave out --cache")
    if map_budget is not None and landmarks == "none":
        raise ValueError("--map-budget needs a landmark map: leave out --landmarks none")
    if keep_stats and rotation is None and plan.get("rotation", "quaternion") != "quaternion":
        if log is not None:
            log(f"--keep-stats: rotation quaternion instead of {plan['rotation']} (sasse update regresses quaternions; "
                f"--rotation to choose)")
        plan = {**plan, "rotation": "quaternion"}
    return plan


def train_scaled(dataset_path, out, *, descriptor, estimator=None, scheduler="auto", store_dir=None, fmt="auto",
                 dtype="float16", keep_stats=False, descriptor_name=None, progress=False, log=print,
                 dedupe=False, images_dir=None, test_list=None, skip_missing=False, landmarks="auto",
                 map_budget=None, seed=0, n_jobs=1, **options) -> dict:
    """Fit a Localizer through a descriptor store (resumable extraction, out-of-core fit)
    and save it to ``out``; the same model as :func:`sasse.workflow.train` with the same
    fixed configuration (docs/architecture.md, "Training").

    ``estimator``: a SASSE to fit, or None: the configuration from ``options`` (those of
    :func:`store_plan`, which refuses what this route cannot honour), seeded ``seed``,
    weights ``dtype``.  The descriptor's codebook is fitted on the local features of at
    most :data:`CODEBOOK_IMAGES` training images (evenly spaced; all of them up to that),
    in this process.  ``landmarks``: 'auto' (the default), a source or 'none', resolved
    by :func:`sasse.landmarks.build.resolve_source` as in memory: the map is built from the training
    images exactly as the in-memory route builds it (``map_budget``: chosen by
    :func:`sasse.landmarks.budget.select_map`), and kept with ``keep_stats``.
    ``dedupe``, ``images_dir``, ``test_list``, ``skip_missing``: as
    :func:`sasse.datasets.load_dataset`'s; ``n_jobs``: processes of the codebook's and
    the map's feature extraction (the store's runs on the scheduler's workers)."""
    from sasse.datasets import check_same_size, load_dataset
    from sasse.estimator import SASSE
    from sasse.features.extract import extract
    from sasse.localizer import Localizer
    from sasse.model_io import check_target
    from sasse.scale.extract import extract_to_store
    from sasse.scale.fit import fit_store
    from sasse.scale.incremental import save_with_stats

    if estimator is None:
        if scheduler == "auto" and not keep_stats and store_dir is None:
            options.setdefault("route", f"--scheduler auto above {LOCAL_THRESHOLD_IMAGES:,} training images "
                                        f"(the out-of-core route)")
        plan = store_plan(keep_stats=keep_stats, map_budget=map_budget, landmarks=landmarks, log=log, **options)
        estimator = SASSE(**plan, random_state=seed, dtype=dtype)
    elif options:
        raise TypeError(f"train_scaled() takes configuration options or an estimator, not both: {sorted(options)}")
    estimator.check_params()
    check_target(out)
    ds = load_dataset(dataset_path, fmt, images_dir=images_dir, test_list=test_list, skip_missing=skip_missing,
                      dedupe=dedupe)
    tr = ds.split("train")
    check_same_size(tr.image_paths)
    from sasse.landmarks.build import resolve_source

    landmarks, source_meta = resolve_source(tr, landmarks, log, need_map=map_budget is not None)
    sched = resolve_scheduler(scheduler, len(tr))
    log(f"{ds.name}: {len(tr)} training images ({ds.info.get('layout')}); scheduler {sched}")
    t0 = time.perf_counter()
    store = Path(store_dir) if store_dir is not None else Path(f"{out}.store")
    with connect(sched) as client:          # the scheduler is checked before any extraction
        pick = np.unique(np.linspace(0, len(tr) - 1, min(len(tr), CODEBOOK_IMAGES)).astype(int))
        locs = extract([tr.image_paths[i] for i in pick], descriptor.local, n_jobs=n_jobs, progress=progress,
                       progress_desc="codebook features").descriptors
        descriptor.fit(locs)
        del locs
        st = extract_to_store(tr.image_paths, tr.poses, descriptor, store, client=client, progress=progress,
                              log=log, dataset=ds.name)
        est = fit_store(st, estimator, client=client, keep_stats=keep_stats, log=log)
    loc = Localizer(est, descriptor)
    kept = {} if keep_stats else None              # the map's pool, kept for `sasse update`
    if landmarks != "none":
        lm, search_meta = build_landmarks(tr, landmarks, descriptor, estimator=est, map_budget=map_budget, seed=seed,
                                          n_jobs=n_jobs, progress=progress, log=log, pool_out=kept)
        loc.set_landmarks(lm)
    meta = {"descriptor_name": descriptor_name, **source_meta}
    if landmarks != "none" and search_meta is not None:
        meta["map_search"] = search_meta
    if keep_stats:
        path = save_with_stats(loc, out, dtype=dtype, dataset=ds.name, metadata=meta, pool=kept or None)
    else:
        path = loc.save(out, dtype=dtype, dataset=ds.name, metadata=meta)
    from sasse import model_io

    return {"model": str(path), "train_images": len(tr), "train_s": time.perf_counter() - t0,
            "storage_bytes": loc.storage_bytes()["total"], "storage": model_io.storage(loc),
            "file_bytes": Path(path).stat().st_size, "store": str(store)}


def build_landmarks(train, source, descriptor, *, estimator=None, map_budget=None, seed=0, n_jobs=1,
                    cache_dir=None, progress=False, log=print, pool_out=None) -> tuple:
    """``(LandmarkMapData, map_search metadata or None)`` of a training split as
    :func:`sasse.workflow.train` builds them for a fixed configuration
    (:func:`sasse.workflow.fixed_map`): from the descriptor's own RootSIFT when it is
    ``vlad-rootsift-map`` (one extraction, the query's features), else the map's own;
    ``estimator``: the fixed configuration whose priors choose the query's candidate mode
    and acceptance on validation; ``pool_out``: a dict that receives the map's pool and its
    settings (:func:`sasse.landmarks.build.keep_pool`)."""
    from sasse.workflow import fixed_map, shared_extraction

    map_kw, locals_ = {}, None
    if descriptor.local.kind == "rootsift-map":
        locals_, map_kw = shared_extraction(train.image_paths, descriptor.local, n_jobs=n_jobs, cache_dir=cache_dir,
                                            progress=progress)
    return fixed_map(train, source, estimator, descriptor, locals_, map_kw,
                     map_budget=map_budget, seed=seed, n_jobs=n_jobs, log=log, pool_out=pool_out)
