"""The fit from a descriptor store, out of core, on Dask or in this process.

:func:`fit_store` composes the public stages of :meth:`sasse.SASSE.fit` with the
descriptors on disk (:class:`sasse.scale.store.DescriptorStore`), and gives the same
model as the in-memory fit on the same rows:

1. validate (:meth:`SASSE.validate`); memory predicted and checked before anything is
   read (:mod:`sasse.scale.memory`);
2. partition: the rows of :func:`sasse.estimator.partition_rows` (the whole store up to
   :data:`sasse.estimator.PARTITION_SAMPLE` rows, else a seeded sample: the rule of the
   in-memory fit) are read once into this process; :meth:`SASSE.cluster` (k-means) and
   :meth:`SASSE.fit_router` (the LinearSVC router) train on them; beyond the sample,
   every row is labelled by its nearest centre (:meth:`SASSE.assign`), a map over the
   shards;
3. statistics: per shard, the k parts' :class:`sasse.stats.PartStats` (float64, the
   in-memory fit's :func:`sasse.stats.accumulate`), merged as a Dask tree reduction
   (``dask.bag`` reduction, ``split_every`` inputs a node; the Chan et al. merge, equal
   to the in-memory statistics within rounding);
4. column selection and solve on the client: :meth:`SASSE.solve`, the code of the
   in-memory fit.

So the store is read at most three times (sample, labels, statistics), whatever k.
``client``: a :class:`dask.distributed.Client` (the workers read the shards, which must
be on a filesystem they share), or None: every step in this process, without Dask.
"""
from __future__ import annotations

import functools
import os

import numpy as np

from sasse import estimator as _estimator
from sasse.estimator import check_part_counts, check_rows, nearest_centre, partition_rows
from sasse.pose import as_poses
from sasse.scale.memory import check_fit_memory
from sasse.scale.store import DescriptorStore, read_shard
from sasse.stats import PartStats, accumulate

__all__ = ["fit_store", "TrainingStats", "ROUTERS"]

#: The router of the out-of-core fit: the in-memory fit's LinearSVC, on the partition's
#: rows (or given rows ``(k-1, d+1)``).
ROUTERS = ("svm",)


class TrainingStats:
    """What an update needs besides new frames: per part statistics and pose summaries,
    the k-means centres (the partition), the router, the training labels, the seeds."""

    def __init__(self, stats, poses, centers, router, labels, part_seeds, params):
        self.stats, self.poses = list(stats), list(poses)
        self.centers = np.asarray(centers, dtype=np.float64)
        self.router = np.asarray(router, dtype=np.float64)
        self.labels = np.asarray(labels, dtype=np.intp)
        self.part_seeds = [int(s) for s in part_seeds]
        self.params = dict(params)


# ------------------------------------------------------------------ tasks (workers)
def _shard_rows(spec):
    root, name, rows, dim, _ = spec
    return read_shard(root, name, dim, rows, False)[0]


def _assign(spec, centers):
    """Nearest-centre labels of one shard's descriptors (:func:`nearest_centre`)."""
    return nearest_centre(_shard_rows(spec), centers)


def _chunk_stats(specs, *, k, d, L, encoding, bits, lo, hi, rotation="quaternion", references=None):
    """Per-partition step of the reduction: the k parts' statistics of some shards."""
    out = [PartStats(d, L) for _ in range(k)]
    for root, name, rows, dim, labels in specs:
        X, P = read_shard(root, name, dim, rows, True)
        for j in range(k):
            accumulate(out[j], X, P, np.flatnonzero(labels == j), encoding, bits, lo[j], hi[j], max(rows, 1),
                       rotation, None if references is None else references[j])
    return out


def _merge_stats(groups):
    """Aggregate step of the reduction: element-wise merge of lists of k statistics."""
    groups = iter(groups)
    acc = next(groups)
    for g in groups:
        for a, b in zip(acc, g):
            a.merge(b)
    return acc


def _shard_sample(spec, rows):
    """Rows ``rows`` of one shard's descriptors, read through a memory map (only their
    pages are read)."""
    root, name, n, dim, _ = spec
    return np.array(read_shard(root, name, dim, n, False, mmap=True)[0][rows])


def _sample_rows(specs, rows_by_shard):
    return np.concatenate([_shard_sample(s, r) for s, r in zip(specs, rows_by_shard) if r.size]) \
        if specs else np.zeros((0, 0), np.float32)


def _by_shard(rows, offsets):
    """Global row indices ``rows`` (sorted) as per-shard local indices."""
    return [rows[(rows >= a) & (rows < b)] - a for a, b in zip(offsets[:-1], offsets[1:])]


# ------------------------------------------------------------------ the engine
class _Runner:
    """Dask when a client is given, this process otherwise; the same task functions."""

    def __init__(self, client):
        self.client = client
        if client is not None:
            from sasse.scale import require_dask

            require_dask()

    def _results(self, futures):
        from sasse.scale.workflow import results

        return results(self.client, futures)        # a silent scheduler fails here, in one line

    def map(self, fn, items, **kw):
        if self.client is None:
            return [fn(x, **kw) for x in items]
        from sasse.scale.workflow import scatter

        kw = {key: (scatter(self.client, v) if isinstance(v, np.ndarray) else v) for key, v in kw.items()}
        return self._results(self.client.map(fn, items, pure=False, **kw))

    def one(self, fn, *args):
        if self.client is None:
            return fn(*args)
        return self._results([self.client.submit(fn, *args, pure=False)])[0]

    def reduce_stats(self, specs, split_every, **kw):
        per = functools.partial(_chunk_stats, **kw)
        if self.client is None:
            return _merge_stats(per([s]) for s in specs)
        import dask.bag as db

        bag = db.from_sequence(specs, npartitions=len(specs))
        red = bag.reduction(per, _merge_stats, split_every=split_every)
        return self._results([self.client.compute(red)])[0]


class _StageClock:
    """``clock(stage)`` logs ``fit: <stage> <seconds since the previous call> s`` (no-op
    without a log)."""

    def __init__(self, log):
        import time

        self.log, self.now, self.t = log, time.perf_counter, time.perf_counter()

    def __call__(self, stage):
        if self.log is not None:
            t = self.now()
            self.log(f"fit: {stage} {t - self.t:.2f} s")
            self.t = t


def _check_choice(name, v, options):
    if v not in options:
        raise ValueError(f"{name} must be one of {options}, got {v!r}")


def fit_store(store, estimator=None, *, client=None, router="svm", labels=None, split_every=4,
              keep_stats=False, log=None):
    """Fit ``estimator`` (default ``SASSE()``) on a descriptor store; returns it.  The same
    model as ``estimator.fit`` on the store's rows in memory (the module docstring).

    store : a :class:`DescriptorStore` or its folder (with poses).  router : ``"svm"``
    (the in-memory fit's router) or given rows ``(k-1, d+1)``.  labels : (n,) given
    training parts (skips k-means; the centres are then the parts' descriptor means).
    keep_stats : keep the statistics as ``estimator.training_stats_``
    (:class:`TrainingStats`, for the model file's ``STAT`` section and ``sasse update``).
    """
    from sasse.estimator import SASSE

    given_router = router if isinstance(router, np.ndarray) else None
    if given_router is None:
        _check_choice("router", router, ROUTERS)
    st = store if isinstance(store, DescriptorStore) else DescriptorStore(store)
    est = estimator if estimator is not None else SASSE()
    est.__dict__.pop("training_stats_", None)
    n, d = len(st), st.dim
    spec = est.validate(n, d)
    k, L, part_seeds = spec.k, spec.L, spec.seeds
    run = _Runner(client)
    chunk = max((rows for _, rows in st.shards), default=0)
    # The partition's rows held here: k-means and the router (LinearSVC) train on them.
    client_rows = 0 if k == 1 else min(n, _estimator.PARTITION_SAMPLE)
    check_fit_memory(d=d, k=k, L=L, chunk_rows=chunk, client=client, n=n, split_every=split_every,
                     client_rows=client_rows)
    if client is not None and log is not None:
        log(f"dask: {len(client.scheduler_info().get('workers', {}))} workers, dashboard {client.dashboard_link}")
    P = as_poses(st.poses())
    specs = [(os.fspath(st.root), name, rows, d, None) for name, rows in st.shards]
    offsets = np.cumsum([0] + [rows for _, rows in st.shards])

    clock = _StageClock(log)
    # Partition: SASSE.partition's stages, with the sample read from the shards.
    centers = Xs = sample_labels = None
    if labels is not None:
        labels = np.asarray(labels)
        if labels.shape != (n,) or not np.issubdtype(labels.dtype, np.integer) or \
                (n and (labels.min() < 0 or labels.max() >= k)):
            raise ValueError(f"labels must be ({n},) integers in [0, {k}), got {labels.dtype} {labels.shape}")
        labels = labels.astype(np.intp)
    elif k == 1:
        labels = np.zeros(n, dtype=np.intp)
    else:
        rows = partition_rows(n, part_seeds[k])
        Xs = st.descriptors() if rows is None else _sample_rows(specs, _by_shard(rows, offsets))
        centers, sample_labels = est.cluster(Xs, P if rows is None else P[rows], k, part_seeds[k])
        if rows is None:
            labels = sample_labels
        elif est.cluster_on == "positions":
            labels = est.assign(None, P, centers)
        else:
            labels = np.concatenate(run.map(_assign, specs, centers=np.asarray(centers, np.float64)))
    check_part_counts(np.bincount(labels, minlength=k))
    specs = [s[:4] + (lab,) for s, lab in zip(specs, (labels[a:b] for a, b in zip(offsets[:-1], offsets[1:])))]

    clock("partition")
    # Router.
    if given_router is not None:
        if given_router.shape != (k - 1, d + 1):
            raise ValueError(f"router must have shape ({k - 1}, {d + 1}), got {given_router.shape}")
        router = given_router
    elif k == 1:
        router = np.zeros((0, d + 1))
    else:
        if Xs is None:                      # given labels: the router trains on the partition's rows
            rows = partition_rows(n, part_seeds[k])
            Xs = st.descriptors() if rows is None else _sample_rows(specs, _by_shard(rows, offsets))
            sample_labels = labels if rows is None else labels[rows]
        router = est.fit_router(Xs, sample_labels, part_seeds[k])
    del Xs

    clock("router")
    # Statistics (tree reduction) and the solve on the client.
    poses = est.pose_summaries(P, labels, k)
    stats = run.reduce_stats(specs, split_every, k=k, d=d, L=L, encoding=est.encoding, bits=spec.bits,
                             lo=[p.lo for p in poses], hi=[p.hi for p in poses], rotation=est.rotation,
                             references=[p.reference() for p in poses])
    if centers is None:
        centers = np.stack([s.mean_x for s in stats]) if est.cluster_on == "descriptors" else \
            np.stack([p.tsum / p.n for p in poses])
    check_X = _sample_rows(specs, _by_shard(check_rows(n), offsets))   # the save check's sample, as in memory
    clock("statistics")
    est.solve(stats, poses, labels=labels, cluster_centers=centers, router=router,
              n_features=d, part_seeds=part_seeds, check_X=check_X)
    clock("solve")
    if keep_stats:
        est.training_stats_ = TrainingStats(stats, poses, centers, router, labels, part_seeds, est.get_params())
    return est
