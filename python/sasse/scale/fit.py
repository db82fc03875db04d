"""The fit from a descriptor store, out of core, on Dask or in this process.

:func:`fit_store` runs the same fit as :meth:`sasse.SASSE.fit` with the descriptors on
disk (:class:`sasse.scale.store.DescriptorStore`):

1. memory predicted and checked before anything is read (:mod:`sasse.scale.memory`);
2. partition: k-means on a sample of rows (``partition="sample"``; the whole store when
   it has at most ``sample_size`` rows, which is then the in-memory fit's k-means) or
   ``MiniBatchKMeans.partial_fit`` over the shards (``"minibatch"``); every row is then
   labelled by its nearest centre, a map over the shards;
3. router: ``SGDClassifier(loss="hinge", alpha=1/(C n))`` (the LinearSVC objective of the
   in-memory router, one-vs-rest) streamed over the shards in a shuffled order for
   ``router_epochs`` epochs (``router="sgd"``), or the in-memory ``LinearSVC`` router
   (``"svm"``, the descriptors must fit in memory);
4. statistics: per shard, the k parts' :class:`sasse.stats.PartStats` (float64), merged
   as a Dask tree reduction (``dask.bag`` reduction, ``split_every`` inputs a node);
5. column selection and solve on the client: :meth:`SASSE._fit_from_stats`, the code of
   the in-memory fit.

``client``: a :class:`dask.distributed.Client` (the workers read the shards, which must
be on a filesystem they share), or None: every step in this process, without Dask.
"""
from __future__ import annotations

import functools
import os

import numpy as np

from sasse import codec
from sasse.pose import as_poses
from sasse.scale.memory import check_fit_memory
from sasse.scale.store import DescriptorStore, read_shard
from sasse.stats import PartStats, PoseSummary, accumulate

__all__ = ["fit_store", "TrainingStats", "PARTITIONS", "ROUTERS"]

PARTITIONS = ("sample", "minibatch")
ROUTERS = ("sgd", "svm")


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
    """Nearest-centre labels of one shard (ties: lowest index, as k-means)."""
    X = _shard_rows(spec).astype(np.float64)
    d2 = (X * X).sum(1)[:, None] - 2 * X @ centers.T + (centers * centers).sum(1)[None, :]
    return np.argmin(d2, axis=1).astype(np.intp)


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


def _sample_rows(specs, rows_by_shard):
    return np.concatenate([_shard_rows(s)[r] for s, r in zip(specs, rows_by_shard) if r.size]) \
        if specs else np.zeros((0, 0), np.float32)


def _minibatch_kmeans(specs, k, seed, epochs, batch):
    from sklearn.cluster import MiniBatchKMeans

    km = MiniBatchKMeans(n_clusters=k, random_state=seed, batch_size=batch, n_init=3)
    rng = np.random.default_rng(seed)
    for _ in range(epochs):
        for i in rng.permutation(len(specs)):
            X = _shard_rows(specs[i])
            for s in range(0, X.shape[0], batch):
                if X[s:s + batch].shape[0] >= k:
                    km.partial_fit(X[s:s + batch])
    return km.cluster_centers_.astype(np.float64)


def _sgd_router(specs, labels_by_shard, k, C, n, seed, epochs):
    """Stored router rows ``h_j - h_{k-1}`` of a streamed one-vs-rest hinge-loss SGD."""
    from sklearn.linear_model import SGDClassifier

    sgd = SGDClassifier(loss="hinge", alpha=1.0 / (C * n), random_state=seed)
    rng = np.random.default_rng(seed)
    classes = np.arange(k)
    for _ in range(epochs):
        for i in rng.permutation(len(specs)):
            sgd.partial_fit(_shard_rows(specs[i]), labels_by_shard[i], classes=classes)
    H = np.c_[sgd.coef_, sgd.intercept_].astype(np.float64)
    if k == 2:          # one binary hyperplane, positive for part 1: h_0 - h_1 = -h
        return -H
    return H[:-1] - H[-1]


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


def _check_choice(name, v, options):
    if v not in options:
        raise ValueError(f"{name} must be one of {options}, got {v!r}")


def fit_store(store, estimator=None, *, client=None, partition="sample", sample_size=20000,
              router="sgd", router_epochs=5, labels=None, split_every=4, keep_stats=False, log=None):
    """Fit ``estimator`` (default ``SASSE()``) on a descriptor store; returns it.

    store : a :class:`DescriptorStore` or its folder (with poses).  partition, router:
    see the module docstring; router may also be given rows ``(k-1, d+1)``.  labels : (n,) given training parts (skips k-means; the
    centres are then the parts' descriptor means).  keep_stats : keep the statistics
    as ``estimator.training_stats_`` (:class:`TrainingStats`, for the model file's
    ``STAT`` section and ``sasse update``).
    """
    from sasse.estimator import SASSE, _check_part_counts, check_rows

    _check_choice("partition", partition, PARTITIONS)
    given_router = router if isinstance(router, np.ndarray) else None
    if given_router is None:
        _check_choice("router", router, ROUTERS)
    st = store if isinstance(store, DescriptorStore) else DescriptorStore(store)
    est = estimator if estimator is not None else SASSE()
    bits, r, k = est._check_params()
    est._reset_fitted()
    est.__dict__.pop("training_stats_", None)
    n, d = len(st), st.dim
    L = codec.label_dim(est.encoding, bits, est.rotation)
    est._check_sizes(n, r, k, L)
    run = _Runner(client)
    chunk = max((rows for _, rows in st.shards), default=0)
    client_rows = 0 if k == 1 or labels is not None else min(n, sample_size) if partition == "sample" else 0
    client_rows += n if (k > 1 and given_router is None and router == "svm") else 0
    check_fit_memory(d=d, k=k, L=L, chunk_rows=chunk, client=client, n=n, split_every=split_every,
                     client_rows=client_rows)
    if client is not None and log is not None:
        log(f"dask: {len(client.scheduler_info().get('workers', {}))} workers, dashboard {client.dashboard_link}")
    P = as_poses(st.poses())
    specs = [(os.fspath(st.root), name, rows, d, None) for name, rows in st.shards]
    offsets = np.cumsum([0] + [rows for _, rows in st.shards])
    part_seeds = est._part_seeds(k)

    # Partition.
    if labels is not None:
        labels = np.asarray(labels)
        if labels.shape != (n,) or not np.issubdtype(labels.dtype, np.integer) or \
                (n and (labels.min() < 0 or labels.max() >= k)):
            raise ValueError(f"labels must be ({n},) integers in [0, {k}), got {labels.dtype} {labels.shape}")
        labels = labels.astype(np.intp)
        centers = None
    elif k == 1:
        labels = np.zeros(n, dtype=np.intp)
        centers = None
    elif est.cluster_on == "positions":
        km = est._kmeans(P[:, 4:], k, part_seeds[k])
        labels, centers = km.labels_.astype(np.intp), km.cluster_centers_
    elif partition == "sample" and n <= sample_size:
        km = est._kmeans(st.descriptors(), k, part_seeds[k])   # the in-memory fit's k-means
        labels, centers = km.labels_.astype(np.intp), km.cluster_centers_
    else:
        if partition == "sample":
            rows = np.sort(np.random.default_rng(part_seeds[k]).choice(n, sample_size, replace=False))
            by_shard = [rows[(rows >= a) & (rows < b)] - a for a, b in zip(offsets[:-1], offsets[1:])]
            centers = est._kmeans(_sample_rows(specs, by_shard), k, part_seeds[k]).cluster_centers_
        else:
            centers = run.one(_minibatch_kmeans, specs, k, part_seeds[k], 3, 1024)
        labels = np.concatenate(run.map(_assign, specs, centers=np.asarray(centers, np.float64)))
    _check_part_counts(np.bincount(labels, minlength=k))
    by_shard = [labels[a:b] for a, b in zip(offsets[:-1], offsets[1:])]
    specs = [s[:4] + (lab,) for s, lab in zip(specs, by_shard)]

    # Router.
    if given_router is not None:
        if given_router.shape != (k - 1, d + 1):
            raise ValueError(f"router must have shape ({k - 1}, {d + 1}), got {given_router.shape}")
        router = given_router
    elif k == 1:
        router = np.zeros((0, d + 1))
    elif router == "svm":
        router = est._fit_router(st.descriptors(), labels, part_seeds[k])
    else:
        router = run.one(_sgd_router, specs, [s[4] for s in specs], k, float(est.router_C), n,
                         part_seeds[k], int(router_epochs))

    # Statistics (tree reduction) and the solve on the client.
    poses = [PoseSummary.from_poses(P[labels == j], est.rotation) for j in range(k)]
    stats = run.reduce_stats(specs, split_every, k=k, d=d, L=L, encoding=est.encoding, bits=bits,
                             lo=[p.lo for p in poses], hi=[p.hi for p in poses], rotation=est.rotation,
                             references=[p.reference() for p in poses])
    if centers is None:
        centers = np.stack([s.mean_x for s in stats]) if est.cluster_on == "descriptors" else \
            np.stack([p.tsum / p.n for p in poses])
    rows = check_rows(n)                              # the save check's sample, as the in-memory fit keeps
    check_X = _sample_rows(specs, [rows[(rows >= a) & (rows < b)] - a for a, b in zip(offsets[:-1], offsets[1:])])
    est._fit_from_stats(stats, poses, labels=labels, cluster_centers=centers, router=router,
                        n_features=d, part_seeds=part_seeds, check_X=check_X)
    if keep_stats:
        est.training_stats_ = TrainingStats(stats, poses, centers, router, labels, part_seeds, est.get_params())
    return est
