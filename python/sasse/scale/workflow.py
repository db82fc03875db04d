"""``sasse train --scheduler`` / ``--keep-stats``, ``sasse update``, ``sasse strip``: the
logic behind the CLI's scale options.

Scheduler names: ``none`` (this process, no Dask), ``local`` (a
:class:`distributed.LocalCluster` of one single-threaded worker process per core) or a
scheduler address ``tcp://host:8786``.  ``auto`` is ``local`` when the training split
has more than :data:`LOCAL_THRESHOLD_IMAGES` images, ``none`` below.
"""
from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

import numpy as np

__all__ = ["LOCAL_THRESHOLD_IMAGES", "resolve_scheduler", "uses_store", "connect", "train_scaled"]

#: Above this many training images ``--scheduler auto`` starts a LocalCluster: at the
#: default VLAD d = 1,024 that is 200 MB of float32 descriptors and about 15 minutes of
#: extraction on one core (measured ~18 images/s a core for 640 x 480 RootSIFT-VLAD),
#: where the cluster's start (a few seconds) no longer matters.
LOCAL_THRESHOLD_IMAGES = 50_000
#: Images whose local features fit the codebook (VLAD / GMM) of a scaled training run.
CODEBOOK_IMAGES = 500


def resolve_scheduler(name: str, n_images: int) -> str:
    """``auto`` → ``local`` above the threshold, else ``none``; addresses pass through."""
    if name == "auto":
        return "local" if n_images > LOCAL_THRESHOLD_IMAGES else "none"
    if name in ("none", "local") or "://" in name:
        return name
    raise ValueError(f"scheduler must be auto, none, local or an address such as tcp://host:8786, got {name!r}")


def uses_store(scheduler: str, dataset_path, fmt="auto", keep_stats=False, store_dir=None, dedupe=False) -> bool:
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
            scheduler = resolve_scheduler(scheduler, len(load_dataset(dataset_path, fmt, dedupe=dedupe).split("train")))
    return resolve_scheduler(scheduler, 0) != "none"


@contextlib.contextmanager
def connect(scheduler: str):
    """A ``distributed.Client`` for ``local`` or an address, None for ``none``."""
    if scheduler == "none":
        yield None
        return
    from sasse.scale import require_dask

    _, distributed = require_dask()
    if scheduler == "local":
        with distributed.LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1) as cluster, \
                distributed.Client(cluster) as client:
            yield client
    else:
        try:
            client = distributed.Client(scheduler, timeout="10s")
        except OSError as e:
            raise ValueError(f"cannot reach the Dask scheduler at {scheduler}: {e}") from None
        with client:
            yield client


def train_scaled(dataset_path, out, *, estimator, descriptor, scheduler="auto", store_dir=None, fmt="auto",
                 dtype="float16", keep_stats=False, descriptor_name=None, progress=False, log=print,
                 dedupe=False) -> dict:
    """Fit a Localizer through a descriptor store (resumable extraction, out-of-core fit).

    The descriptor's codebook is fitted on the local features of at most
    :data:`CODEBOOK_IMAGES` training images (evenly spaced), in this process.  ``dedupe``:
    as :func:`sasse.datasets.load_dataset`'s."""
    from sasse.datasets import check_same_size, load_dataset
    from sasse.features.extract import extract
    from sasse.localizer import Localizer
    from sasse.scale.extract import extract_to_store
    from sasse.scale.fit import fit_store
    from sasse.scale.incremental import save_with_stats

    ds = load_dataset(dataset_path, fmt, dedupe=dedupe)
    tr = ds.split("train")
    check_same_size(tr.image_paths)
    sched = resolve_scheduler(scheduler, len(tr))
    log(f"{ds.name}: {len(tr)} training images ({ds.info.get('layout')}); scheduler {sched}")
    t0 = time.perf_counter()
    pick = np.unique(np.linspace(0, len(tr) - 1, min(len(tr), CODEBOOK_IMAGES)).astype(int))
    locs = extract([tr.image_paths[i] for i in pick], descriptor.local, progress=progress,
                   progress_desc="codebook features").descriptors
    descriptor.fit(locs)
    store = Path(store_dir) if store_dir is not None else Path(f"{out}.store")
    with connect(sched) as client:
        st = extract_to_store(tr.image_paths, tr.poses, descriptor, store, client=client, progress=progress,
                              log=log)
        est = fit_store(st, estimator, client=client, keep_stats=keep_stats, log=log)
    loc = Localizer(est, descriptor)
    meta = {"descriptor_name": descriptor_name}
    if keep_stats:
        path = save_with_stats(loc, out, dtype=dtype, dataset=ds.name, metadata=meta)
    else:
        path = loc.save(out, dtype=dtype, dataset=ds.name, metadata=meta)
    return {"model": str(path), "train_images": len(tr), "train_s": time.perf_counter() - t0,
            "storage_bytes": loc.storage_bytes()["total"], "file_bytes": Path(path).stat().st_size,
            "store": str(store)}
