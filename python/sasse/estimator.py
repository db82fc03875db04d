"""The SASSE estimator (scikit-learn conventions): partition, router, per-part fit.

Fit, per part (paper Sec. "Binary Learning for Pose Regression"):
  1. labels ``Y = encode(poses)`` (±1 bits, or the poses for ``continuous``);
  2. sufficient statistics of ``(X, Y)`` accumulated in chunks (:mod:`sasse.stats`);
  3. ``r`` label columns ``C`` chosen on the centred Gram (:mod:`sasse.embedding`);
  4. ridge ``W`` of the centred ``Y_C`` (unregularized intercept), ``Z = pinv(Yc_C) Yc``;
  5. decode bounds: the per-component training range and a fallback pose.
Prediction: ``scores = Z^T (W^T x + c) + mu``, words by the decoder (bit = score > 0,
or range decoding), safe decode (C++).
"""
from __future__ import annotations

import numbers
import os
from dataclasses import dataclass, field

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.cluster import KMeans
from sklearn.exceptions import NotFittedError
from sklearn.svm import LinearSVC
from sklearn.utils.validation import check_array
from threadpoolctl import threadpool_limits

from sasse import _core, codec, embedding
from sasse.pose import as_poses, rotation_error_deg, translation_error
from sasse.stats import PartStats, PoseSummary, accumulate, ridge_from_stats

__all__ = ["SASSE", "FittedPart", "FitSpec", "PartTooSmallError", "MIN_PART_SAMPLES", "PARTITION_SAMPLE",
           "STORAGE_DTYPES", "RECOMMENDED", "PAPER", "PRESETS", "preset_label", "partition_rows", "nearest_centre",
           "check_part_counts", "check_rows"]

#: A part (cluster) needs at least this many training samples: fewer cannot support
#: a ridge fit, a column selection and a training range worth the name.
MIN_PART_SAMPLES = 10
#: k-means and the router train on at most this many rows (:func:`partition_rows`), on
#: every route: all of them up to it, else a seeded sample, so the out-of-core fit keeps
#: a bounded sample in memory and the in-memory fit takes the same one.  At d = 1,024 the
#: sample is 80 MB of float32 descriptors.
PARTITION_SAMPLE = 20_000
#: Training descriptors kept by ``fit`` (``check_X_``, evenly spaced rows) for the
#: save check of :func:`sasse.model_io.save`.
CHECK_SAMPLES = 128

# The named configurations, in one table (PRESETS); everything else reads them.
#: The paper's configuration (Le et al.): IEEE bits with b = 16 ("b = 16 works well for
#: most of the cases"), lambda = 0.1 (fixed "throughout all the experiments"), r = 50
#: (its k sweep), sign decoding.  The paper leaves k open (its errors improve with k and
#: then level off); we take k = 4, where that curve has flattened on our scenes and every
#: part still gets enough frames of a 7-Scenes-sized split.  ``sasse train --paper``, the
#: demo's "(paper)" row and the experiments' default use it.
PAPER = dict(encoding="ieee", precision=16, r=50, n_clusters=4, decoder="sign")
#: The library's recommended fixed configuration (``SASSE(**sasse.RECOMMENDED)``, the
#: demo's "(default)" row, what explicit ``sasse train`` options leave open):
#: thermometer code with 16 thresholds of the 9 rotation-matrix entries and the centre,
#: r = 20, k = 4 parts by k-means on the camera positions.  Chosen on validation data,
#: never a test split: of the configurations that :func:`sasse.select` fits within its
#: default budget on both built-in scenes with the full search (every code at every
#: k in {1, 2, 4, 8}; validation on the held-out training sequence seq-02), the one with
#: the lowest geometric mean of the two validation scores (``python
#: bench/choose_recommended.py``: 0.0513, against 0.0531 for thermometer b = 32 with quaternions on
#: position parts; the previous preset, thermometer b = 32 with quaternions on descriptor
#: parts, had been picked from the demo scene's test split).  ``sasse train`` itself selects per
#: scene (docs/architecture.md, "Model selection").
RECOMMENDED = dict(encoding="thermometer", precision=16, r=20, n_clusters=4, decoder="sign", cluster_on="positions",
                   rotation="matrix")
PRESETS = {"paper": PAPER, "recommended": RECOMMENDED}


def preset_label(p: dict) -> str:
    """``"sasse <encoding> b=<b> r=<r> k=<k>"`` (``"sasse continuous k=<k>"``) of a
    configuration, then `` <rotation>`` unless quaternion and `` (positions)`` for parts
    by camera positions (k > 1)."""
    if p["encoding"] == "continuous":
        s = f"sasse continuous k={p['n_clusters']}"
    else:
        s = f"sasse {p['encoding']} b={p['precision']} r={p['r']} k={p['n_clusters']}"
    if p.get("rotation", "quaternion") != "quaternion":
        s += f" {p['rotation']}"
    if p.get("cluster_on", "descriptors") != "descriptors" and p["n_clusters"] > 1:
        s += " (positions)"
    return s
STORAGE_DTYPES = ("float16", "float32")
CLUSTER_ON = ("descriptors", "positions")


class PartTooSmallError(ValueError):
    """A part of the partition received fewer training samples than ``minimum``.

    Fields: ``part`` (its index), ``size`` (samples it received), ``minimum``
    (:data:`MIN_PART_SAMPLES`), ``n_clusters`` (the k that was asked for).  Callers
    that can retry with fewer parts catch this class, never the message.
    """

    def __init__(self, part: int, size: int, minimum: int, n_clusters: int):
        self.part, self.size, self.minimum, self.n_clusters = int(part), int(size), int(minimum), int(n_clusters)
        super().__init__(
            f"cluster {self.part} received {self.size} training samples; each cluster needs at "
            f"least {self.minimum}. Lower n_clusters (now {self.n_clusters}) or add data")

    def __reduce__(self):      # picklable across process pools
        return type(self), (self.part, self.size, self.minimum, self.n_clusters)


@dataclass
class FittedPart:
    """One fitted part, in float64 (rounded to the storage dtype only on export)."""

    columns: np.ndarray      # (r,) selected label columns, sorted
    W: np.ndarray            # (d, r)
    c: np.ndarray            # (r,)
    Z: np.ndarray            # (r, L)
    mu: np.ndarray           # (L,) mean label row
    lo: np.ndarray           # (C,) training range of the components, decode clamp / gray range
    hi: np.ndarray           # (C,)
    center: np.ndarray       # (C,) fallback pose: mean centre, chordal-mean rotation
    n_samples: int
    objective: float         # ||Yc - Yc_C Z||_F
    label_norm: float        # ||Yc||_F, so objective / label_norm is the relative residual
    mean_x: np.ndarray = None  # (d,) descriptor mean: c is re-derived from the rounded W
    extra: dict = field(default_factory=dict)


def _check_int(name, value, low, high=None):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < low or (high is not None and value > high):
        rng = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be {rng}, got {value}")
    return int(value)


def check_rows(n: int) -> np.ndarray:
    """Indices of the training rows kept for the save check: up to CHECK_SAMPLES evenly
    spaced rows of ``n``."""
    return np.unique(np.linspace(0, n - 1, min(n, CHECK_SAMPLES)).astype(np.intp))


def check_part_counts(counts):
    """Each part must hold at least MIN_PART_SAMPLES rows (PartTooSmallError naming the
    part); ``counts``: (k,) rows per part."""
    if counts.min() < MIN_PART_SAMPLES:
        j = int(np.argmin(counts))
        raise PartTooSmallError(j, counts[j], MIN_PART_SAMPLES, counts.size)


def partition_rows(n: int, seed: int, sample_size: int | None = None):
    """Rows (sorted indices into ``n``) that k-means and the router train on: None (all
    rows) when ``n <= sample_size`` (default :data:`PARTITION_SAMPLE`), else
    ``sample_size`` rows drawn without replacement by ``numpy.random.default_rng(seed)``,
    the partition's seed."""
    sample_size = PARTITION_SAMPLE if sample_size is None else int(sample_size)
    if n <= sample_size:
        return None
    return np.sort(np.random.default_rng(seed).choice(n, sample_size, replace=False))


def nearest_centre(F, centers) -> np.ndarray:
    """``(m,)`` index of the nearest of ``centers (k, f)`` to each row of ``F (m, f)``,
    by squared Euclidean distance in float64 (ties: the lowest index, as k-means)."""
    F = np.asarray(F, dtype=np.float64)
    C = np.asarray(centers, dtype=np.float64)
    d2 = (F * F).sum(1)[:, None] - 2 * F @ C.T + (C * C).sum(1)[None, :]
    return np.argmin(d2, axis=1).astype(np.intp)


@dataclass(frozen=True)
class FitSpec:
    """What :meth:`SASSE.validate` checked: ``bits`` per component, ``r``, ``k`` parts,
    ``L`` label bits, ``seeds``: k + 1 seeds (one per part's column sampling, the last
    for the partition)."""

    bits: int
    r: int
    k: int
    L: int
    seeds: list


def _check_X(X, name="X", n_features=None):
    """Dense, real, 2-D, finite descriptors; errors name the shape or the bad row."""
    if np.ndim(X) != 2 and not hasattr(X, "tocsr"):
        raise ValueError(f"{name} must have shape (n, d), got {np.shape(X)}")
    # check_array gives scikit-learn's standard errors for sparse, complex, object
    # and empty input; finiteness is checked below to name the offending row.
    X = check_array(X, accept_sparse=False, dtype=[np.float64, np.float32],
                    ensure_all_finite=False, input_name=name)
    if n_features is not None and X.shape[1] != n_features:
        raise ValueError(f"{name} must have shape (n, {n_features}), got {X.shape}")
    finite = np.isfinite(X).all(axis=1)
    if not finite.all():
        raise ValueError(f"{name} must be finite: row {int(np.flatnonzero(~finite)[0])} holds NaN or Inf")
    return X


class SASSE(BaseEstimator):
    """Storage-adaptive binary pose regressor (Le et al.).

    Parameters
    ----------
    r : int, default 50
        Embedding size: label columns kept per part (at most the rank of the part's
        centred labels is used; see ``r_``).
    n_clusters : int, default 1
        Parts k.  k > 1 adds k-means partitioning and a one-vs-rest linear SVM router.
    precision : int, default 16
        Bits b per component: 16/32/64 for ``ieee``, 1..32 for ``gray``, 1..64
        thresholds for ``thermometer``; unused by ``continuous``.
    encoding : {"ieee", "gray", "continuous", "thermometer"}, default "ieee"
        ``thermometer``: b thresholds over the part's training range, bit j = value
        above threshold j, decoded by counting (see :func:`sasse.codec.encode`);
        ``ieee`` is the paper's bit patterns; ``gray`` fixed point over the part's
        training range, Gray-coded; ``continuous`` regresses the 7-D pose directly.
    alpha : float, default 0.1
        Ridge lambda (paper: 0.1 throughout).
    selection : {"leverage", "qr"}, default "leverage"
        Column-subset selection, see :mod:`sasse.embedding`.
    cluster_on : {"descriptors", "positions"}, default "descriptors"
        What k-means partitions.  Descriptor clusters are what the router can
        separate linearly (the paper's argument), and routed far better in tests.
    router_C : float, default 1.0
        LinearSVC regularization of the router.
    chunk_size : int, default 4096
        Rows per chunk when accumulating sufficient statistics.
    random_state : int, RandomState, Generator or None
        Seeds k-means, the router and the leverage sampler.
    decoder : {"sign", "range"}, default "sign"
        Scores to words (``sasse/decode.hpp``): ``sign`` takes each bit separately (the
        paper), ``range`` the best-scoring ieee word whose value lies in the part's
        training range.  For gray (every word is in range) and continuous (no bits) both
        give the same poses.  An inference-time choice: it is read when predicting,
        exporting and saving, so ``set_params(decoder=...)`` needs no refit.
    dtype : {"float16", "float32"}, default "float16"
        Weight storage.  ``predict`` computes with the weights rounded to it and
        ``save`` writes it, so the model in memory and its file give the same poses.
        Also an inference-time choice (no refit).
    rotation : {"quaternion", "hemisphere", "matrix"}, default "quaternion"
        What the rotation is regressed as (``sasse._core.rotations()``, one table with the
        model file's rotation byte): ``quaternion`` the canonical quaternion, qw >= 0 (the
        paper); ``hemisphere`` the quaternion with the sign of each training pose nearest
        its part's mean rotation (no sign flip within a part); ``matrix`` the 9 entries of
        the rotation matrix (12 components with the centre, so ``L = 12 b``), projected
        onto SO(3) when decoding.  Works with every encoding.
    n_jobs : int or None, default None
        Threads for batch prediction in the C++ core (the router's SVMs are trained
        one after the other: liblinear's coordinate order comes from one process-wide
        generator).  ``None`` or -1: the CPUs this process may use, from the core's
        persistent pool, one thread for small batches (unlike scikit-learn, where None
        means 1, because threads here cost no process start); a positive int: at most
        that many.  Results do not depend on it.
    """

    # Defaults: the paper's regressor (PAPER) without the partition (k = 1, the paper's
    # r sweep; a partition needs MIN_PART_SAMPLES frames per part, so k = 1 fits any
    # scene).  SASSE(**PAPER) is the paper's configuration, SASSE(**RECOMMENDED) ours.
    def __init__(self, r=PAPER["r"], n_clusters=1, precision=PAPER["precision"], encoding=PAPER["encoding"],
                 alpha=0.1,
                 selection="leverage", cluster_on="descriptors", router_C=1.0,
                 chunk_size=4096, random_state=None, decoder=PAPER["decoder"], dtype="float16", n_jobs=None,
                 rotation="quaternion"):
        self.r = r
        self.n_clusters = n_clusters
        self.precision = precision
        self.encoding = encoding
        self.alpha = alpha
        self.selection = selection
        self.cluster_on = cluster_on
        self.router_C = router_C
        self.chunk_size = chunk_size
        self.random_state = random_state
        self.decoder = decoder
        self.dtype = dtype
        self.n_jobs = n_jobs
        self.rotation = rotation

    # ----------------------------------------------------------------- fitting
    # Not named _validate_params: scikit-learn's BaseEstimator has a private method of
    # that name (checking _parameter_constraints) with a different contract.
    def check_params(self):
        """``(bits, r, k)`` of the parameters, each checked (ValueError naming it)."""
        bits = codec.check_precision(self.encoding, self.precision)
        codec.check_decoder(self.decoder)
        codec.check_rotation(self.rotation)
        self._check_dtype(self.dtype)
        r = _check_int("r", self.r, 1)
        k = _check_int("n_clusters", self.n_clusters, 1)
        _check_int("chunk_size", self.chunk_size, 1)
        if self.selection not in embedding.SELECTIONS:
            raise ValueError(f"selection must be one of {embedding.SELECTIONS}, got {self.selection!r}")
        if self.cluster_on not in CLUSTER_ON:
            raise ValueError(f"cluster_on must be one of {CLUSTER_ON}, got {self.cluster_on!r}")
        for name in ("alpha", "router_C"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        self._threads()
        return bits, r, k

    _check_params = check_params

    def _threads(self) -> int:
        """``n_jobs`` as a thread count >= 1 (None and -1: ``os.cpu_count()``)."""
        n = self.n_jobs
        is_int = isinstance(n, numbers.Integral) and not isinstance(n, (bool, np.bool_))
        if n is None or is_int and n == -1:
            return os.cpu_count() or 1
        if not is_int or n < 1:
            raise ValueError(f"n_jobs must be None, -1 or a positive integer, got {n!r}")
        return int(n)

    def _seed(self):
        rs = self.random_state
        if isinstance(rs, np.random.RandomState):
            return int(rs.randint(0, 2**31 - 1))
        if isinstance(rs, np.random.Generator):
            return int(rs.integers(0, 2**31 - 1))
        return rs

    def fit(self, X, poses):
        """Fit on descriptors ``X (n, d)`` and poses ``(n, 7)`` or ``(n, 4, 4)``; returns self.

        The composition of the public stages: :meth:`validate`, :meth:`partition`
        (:meth:`cluster`, :meth:`assign`, :meth:`fit_router`), :meth:`accumulate`,
        :meth:`solve`; the out-of-core fit (:func:`sasse.scale.fit.fit_store`) composes
        the same stages over a descriptor store and gives the same model."""
        self.check_params()                 # parameter errors first, and no stale model after a failure
        self._reset_fitted()
        X = _check_X(X)
        P = as_poses(poses)
        n, d = X.shape
        if P.shape[0] != n:
            raise ValueError(f"X has {n} rows but poses has {P.shape[0]}")
        spec = self.validate(n, d)
        from sasse.scale.memory import check_fit_memory

        check_fit_memory(d=d, k=spec.k, L=spec.L, chunk_rows=min(int(self.chunk_size), n), client=None,
                         resident_bytes=0)
        labels, centers, router = self.partition(X, P, spec.k, spec.seeds[spec.k])
        poses, stats = self.accumulate(X, P, labels, spec)
        return self.solve(stats, poses, labels=labels, cluster_centers=centers, router=router,
                          n_features=d, part_seeds=spec.seeds, check_X=X[check_rows(n)])

    # ------------------------------------------------------------ fit stages
    # Public, so that every route composes the same code: SASSE.fit (in memory),
    # sasse.select (one partition and one set of statistics shared by its candidates),
    # sasse.scale.fit.fit_store (a descriptor store, in this process or on Dask) and
    # sasse.scale.incremental.update (stored statistics plus new frames).
    def validate(self, n: int, d: int | None = None) -> FitSpec:
        """Stage 1: the parameters, then ``n`` training rows against r and k
        (ValueError naming them); clears any fitted model (a refit that fails must not
        leave the previous one answering); returns the :class:`FitSpec`, whose
        ``seeds`` are drawn from ``random_state`` here, once per fit."""
        bits, r, k = self.check_params()
        self._reset_fitted()
        L = codec.label_dim(self.encoding, bits, self.rotation)
        self._check_sizes(int(n), r, k, L)
        return FitSpec(bits=bits, r=r, k=k, L=L, seeds=self.part_seeds(k))

    def partition(self, X, P, k: int, seed: int):
        """Stage 2, in memory: ``(labels (n,), centres, router rows (k-1, d+1))`` of the
        training rows ``X (n, d)``, poses ``P (n, 7)``.  k-means (:meth:`cluster`) and the
        router (:meth:`fit_router`) train on :func:`partition_rows` (all rows up to
        :data:`PARTITION_SAMPLE`, else a seeded sample: the rule the out-of-core fit
        follows too), every row is then labelled by its nearest centre (:meth:`assign`).
        Independent of the encoding, so :func:`sasse.select` shares one partition among
        all the candidates of a k.  PartTooSmallError (before the router is trained)
        when a part holds fewer than MIN_PART_SAMPLES rows."""
        n, d = X.shape
        if k == 1:
            centers = X.mean(axis=0, keepdims=True) if self.cluster_on == "descriptors" \
                else P[:, 4:].mean(axis=0, keepdims=True)
            return np.zeros(n, dtype=np.intp), centers, np.zeros((0, d + 1))
        rows = partition_rows(n, seed)
        Xs, Ps = (X, P) if rows is None else (X[rows], P[rows])
        centers, sample_labels = self.cluster(Xs, Ps, k, seed)
        labels = sample_labels if rows is None else self.assign(X, P, centers)
        check_part_counts(np.bincount(labels, minlength=k))
        return labels, centers, self.fit_router(Xs, sample_labels, seed)

    def cluster(self, X, P, k: int, seed: int):
        """``(centres (k, d) or (k, 3), labels (m,))``: k-means (scikit-learn, ``n_init="auto"``,
        seeded) of the rows' descriptors ``X (m, d)`` or camera positions ``P[:, 4:]``
        (``cluster_on``), on one OpenMP thread."""
        feats = X if self.cluster_on == "descriptors" else np.asarray(P)[:, 4:]
        # k-means on one OpenMP thread: at the sizes of a scene the threads save nothing
        # measurable on an idle 2-core machine (n = 2000, d = 1024, k = 4 fit: 1.11 s
        # default / 1.03 s one thread in bench/test_bench_training.py, 1.18 / 1.24 s in
        # a 5-run timeit: within noise) and spin against any other work on a busy one
        # (13.5 s against 2.1 s measured under load; bench/README.md).
        km = self._kmeans(feats, k, seed)
        return km.cluster_centers_, km.labels_.astype(np.intp)

    def assign(self, X, P, centers) -> np.ndarray:
        """Part of each row: its nearest centre (:func:`nearest_centre` of the
        descriptors ``X (m, d)`` or the positions ``P[:, 4:]``, ``cluster_on``), the rule
        for rows beyond the k-means sample and for the new frames of an update."""
        feats = X if self.cluster_on == "descriptors" else np.asarray(P)[:, 4:]
        return nearest_centre(feats, centers)

    def fit_router(self, X, labels, seed: int) -> np.ndarray:
        """One-vs-rest linear SVM, stored as (k-1) x (d+1) rows ``h_j - h_{k-1}``.

        Each part j gets a binary scikit-learn ``LinearSVC`` (part j vs the rest, dual
        coordinate descent, seeded ``seed + j``); stacked, their ``decision_function``
        columns are the OvR scores.  Subtracting the last hyperplane from every row
        leaves the argmax unchanged, so k-1 rows suffice (the paper's (k-1)(d+1) router
        storage); the last part scores 0.  The k SVMs are trained one after the other:
        liblinear draws its coordinate order from one process-wide generator, so SVMs
        trained in threads at once are not reproducible, and the router must be the
        same on every route (in memory, out of core, on Dask).
        """
        labels = np.asarray(labels, dtype=np.intp)
        k = int(labels.max()) + 1
        svms = [LinearSVC(C=self.router_C, dual=True, max_iter=20000, random_state=seed + j)
                .fit(X, (labels == j).astype(np.int8)) for j in range(k)]
        H = np.array([np.r_[s.coef_[0], s.intercept_[0]] for s in svms], dtype=np.float64)
        self.router_svms_ = svms
        return H[:-1] - H[-1]

    def pose_summaries(self, P, labels, k: int) -> list:
        """The k parts' :class:`PoseSummary` (label ranges, mean rotation, centre) of
        poses ``P (n, 7)`` with parts ``labels (n,)``."""
        return [PoseSummary.from_poses(P[labels == j], self.rotation) for j in range(k)]

    def accumulate(self, X, P, labels, spec: FitSpec):
        """Stage 3: ``(pose summaries, statistics)`` of the k parts: labels encoded
        over each part's range and :func:`sasse.stats.accumulate` in float64 chunks of
        ``chunk_size`` rows (a generator of :class:`PartStats`: one d x d matrix alive
        at a time).  The out-of-core fit accumulates its shards with the same function
        and merges them (Chan et al.), equal within rounding."""
        k = spec.k
        poses = self.pose_summaries(P, labels, k)
        stats = (accumulate(PartStats(X.shape[1], spec.L), X, P, np.flatnonzero(labels == j), self.encoding,
                            spec.bits, poses[j].lo, poses[j].hi, int(self.chunk_size), self.rotation,
                            poses[j].reference()) for j in range(k))
        return poses, stats

    def solve(self, stats, poses, *, labels, cluster_centers, router, n_features, part_seeds, check_X):
        """Stage 4: solve every part from its statistics and set the fitted attributes;
        returns self.

        stats : iterable of k :class:`PartStats` (may be a generator); poses : k
        :class:`PoseSummary`; labels : (n,) training part of each row; router :
        (k-1, d+1) stored router rows; check_X : (m, d) training descriptors kept as
        ``check_X_``, the save check's sample (:func:`check_rows` picks them).
        """
        bits, r, k = self.check_params()
        L = codec.label_dim(self.encoding, bits, self.rotation)
        # Assigned only once every part succeeded.
        parts = [self._part_from_stats(s, poses[j], r, part_seeds[j]) for j, s in enumerate(stats)]
        if len(parts) != k:
            raise ValueError(f"got statistics of {len(parts)} parts for n_clusters = {k}")
        self.cluster_centers_ = np.asarray(cluster_centers)
        self.router_ = np.asarray(router, dtype=np.float64)
        self.parts_ = parts
        self.n_features_in_ = int(n_features)
        self.bits_ = bits
        self.label_dim_ = L
        self.encoding_ = self.encoding
        self.rotation_ = self.rotation
        self.r_ = np.array([p.columns.size for p in self.parts_])
        self.train_parts_ = np.asarray(labels, dtype=np.intp)
        self.check_X_ = np.ascontiguousarray(check_X, np.float32)
        self._core_cache = {}
        return self

    def part_seeds(self, k: int) -> list:
        """k + 1 seeds from ``random_state``: one per part (column sampling), the last for
        k-means and the router."""
        seed = self._seed()
        ss = np.random.SeedSequence(seed if isinstance(seed, (int, np.integer)) else None)
        return [int(s.generate_state(1)[0] % (2**31 - 2**20)) for s in ss.spawn(k + 1)]

    def _reset_fitted(self):
        for attr in ("parts_", "router_", "router_svms_", "cluster_centers_", "r_", "train_parts_",
                     "n_features_in_", "bits_", "label_dim_", "encoding_", "rotation_", "_core_cache", "check_X_"):
            self.__dict__.pop(attr, None)

    def _check_sizes(self, n, r, k, L):
        r_cap = min(r, L)
        if n <= r_cap:
            raise ValueError(f"n_samples = {n} is too small for r = {r}: need more than {r_cap} samples")
        if n < k * MIN_PART_SAMPLES:
            raise ValueError(f"n_samples = {n} is too small for n_clusters = {k}: "
                             f"need at least {k * MIN_PART_SAMPLES} ({MIN_PART_SAMPLES} per cluster)")

    @staticmethod
    def _kmeans(feats, k, seed):
        with threadpool_limits(limits=1, user_api="openmp"):
            return KMeans(n_clusters=k, n_init="auto", random_state=seed).fit(feats)

    def _part_from_stats(self, stats, pose_summary, r, seed):
        """Column selection, ridge and projection of one part from its statistics."""
        eig = stats.cached("syy_eig", lambda: embedding.eig_desc(stats.Syy))
        cols, obj = embedding.select_columns(stats.Syy, r, self.selection, seed, eig=eig)
        W, c = ridge_from_stats(stats, cols, self.alpha)
        Z = embedding.projection(stats.Syy, cols)
        return FittedPart(columns=cols, W=W, c=c, Z=Z, mu=stats.mean_y.copy(), lo=pose_summary.lo.copy(),
                          hi=pose_summary.hi.copy(), center=pose_summary.center(), n_samples=int(stats.n),
                          objective=obj, label_norm=float(np.sqrt(max(np.trace(stats.Syy), 0.0))),
                          mean_x=stats.mean_x.copy())

    # -------------------------------------------------------------- inference
    def _check_fitted(self):
        if not hasattr(self, "parts_"):
            raise NotFittedError("This SASSE instance is not fitted yet; call fit(X, poses) first")

    @staticmethod
    def _check_dtype(dtype):
        if dtype not in STORAGE_DTYPES:
            raise ValueError(f"dtype must be one of {STORAGE_DTYPES}, got {dtype!r}")
        return dtype

    def export_arrays(self, dtype: str = "float32") -> dict:
        """The model as stored: weights (W, Z, router) rounded to ``dtype``, biases float32.

        This is exactly what the C++ core computes with; the model file and the tests'
        numpy mirror (``sasse._reference``) use the same arrays.
        """
        self._check_fitted()
        self._check_dtype(dtype)

        def w(a):
            # Overflow to +-inf is left for the caller to see (model_io.save names it).
            with np.errstate(over="ignore"):
                return np.ascontiguousarray(np.asarray(a).astype(dtype).astype(np.float32))

        def part(p):
            W = w(p.W)
            # The intercept is re-derived from the *rounded* W: the prediction of the
            # centred labels is (x - mean_x)^T W, so c = -mean_x^T W must use the W that
            # is stored, or rounding error grows with the descriptor mean.
            with np.errstate(over="ignore", invalid="ignore"):
                c = (-(p.mean_x @ W.astype(np.float64))).astype(np.float32)
            return dict(W=W, c=c, Z=w(p.Z), mu=p.mu.astype(np.float32), lo=p.lo.copy(),
                        hi=p.hi.copy(), center=p.center.copy())

        return {
            "encoding": self.encoding_, "rotation": self.rotation_, "bits": int(self.bits_), "dim": int(self.n_features_in_),
            "storage": dtype, "decoder": codec.check_decoder(self.decoder), "router": w(self.router_),
            "parts": [part(p) for p in self.parts_],
        }

    def core_model(self, dtype: str | None = None) -> "_core.Model":
        """The C++ :class:`sasse._core.Model` of this estimator, weights stored as ``dtype``
        (default: the estimator's ``dtype``, the model ``predict`` uses and ``save``
        writes), decoding with the current ``decoder``."""
        self._check_fitted()
        dtype = self._check_dtype(self.dtype if dtype is None else dtype)
        cache = self.__dict__.setdefault("_core_cache", {})
        key = (dtype, codec.check_decoder(self.decoder))
        if key not in cache:
            a = self.export_arrays(dtype)
            parts = [_core.Part(p["W"], p["c"], p["Z"], p["mu"], p["lo"], p["hi"], p["center"])
                     for p in a["parts"]]
            cache[key] = _core.Model(a["encoding"], a["bits"], a["dim"], dtype, a["router"], parts,
                                     decoder=a["decoder"], rotation=a["rotation"])
        return cache[key]

    def _check_query(self, X):
        """``(X as (n, d) float32 rows, whether X was one (d,) vector)``."""
        self._check_fitted()
        d = self.n_features_in_
        # Fast path, the common case: a float32/float64 ndarray of the right shape needs
        # only the finiteness check (the full check below names the bad row).
        if type(X) is np.ndarray and X.dtype.char in "fd" and (
                X.ndim == 1 and X.shape[0] == d or X.ndim == 2 and X.shape[1] == d and X.shape[0] > 0):
            X2 = X.reshape(1, d) if X.ndim == 1 else X
            if np.isfinite(X2).all():
                return np.ascontiguousarray(X2, dtype=np.float32), X.ndim == 1
        single = not hasattr(X, "tocsr") and np.ndim(X) == 1
        if single and np.shape(X)[0] != d or not single and np.ndim(X) != 2 and not hasattr(X, "tocsr"):
            raise ValueError(f"X must have shape ({d},) or (n, {d}), got {np.shape(X)}")
        X = _check_X(np.reshape(X, (1, -1)) if single else X, n_features=d)
        return np.ascontiguousarray(X, dtype=np.float32), single

    def _predict_model(self):
        """The C++ model ``predict`` uses (``core_model()``), from the cache without
        re-validating the parameters when it is there."""
        cache = self.__dict__.get("_core_cache")
        m = cache.get((self.dtype, self.decoder)) if cache else None
        return self.core_model(self._check_dtype(self.dtype)) if m is None else m

    def _batch_threads(self) -> int:
        """``num_threads`` for the core: 0 (the CPUs this process may use, the core's
        persistent pool) for ``n_jobs`` None or -1, else ``n_jobs``."""
        n = self.n_jobs
        return 0 if n is None or type(n) is int and n == -1 else self._threads()

    def predict(self, X, out=None) -> np.ndarray:
        """Poses ``[qw qx qy qz tx ty tz]`` for descriptors (C++ core, weights rounded to
        ``dtype``: what the saved file predicts): ``(n, 7)`` for ``X (n, d)``, ``(7,)`` for
        one descriptor ``X (d,)``.  ``out``: a writable C-contiguous float64 array of that
        shape to write the poses into (returned; no allocation per call)."""
        # Kept lean: for one row the core call is about a microsecond (docs/architecture.md).
        cache = self.__dict__.get("_core_cache")
        model = cache.get((self.dtype, self.decoder)) if cache else None
        if model is None:
            model = self._predict_model()
        if type(X) is np.ndarray and X.dtype.char in "fd":
            d = self.n_features_in_
            shape = X.shape
            # The core checks finiteness itself; on an error the full check below gives
            # the estimator's message (the bad row named).
            try:
                if len(shape) == 1 and shape[0] == d:
                    return model.predict(X) if out is None else model.predict(X, 0, out)
                if len(shape) == 2 and shape[1] == d and shape[0] > 0:
                    return model.predict(X, self._batch_threads(), out)
            except ValueError as e:
                err = e
            else:
                err = None
            if err is not None:
                self._check_query(X)
                raise err
        X, single = self._check_query(X)
        return model.predict(X[0] if single else X, self._batch_threads(), out)

    def score(self, X, poses) -> float:
        """Minus the median normalized pose error, ``-median_i(||t_i - t̂_i|| / s + θ_i / 180°)``.

        Higher is better and 0 is perfect, as scikit-learn's model selection expects
        (``GridSearchCV``, ``cross_val_score``).  ``t`` are the camera centres (metres),
        ``θ`` the rotation errors in degrees (:func:`sasse.pose.rotation_error_deg`), and
        ``s`` the scene scale: the RMS distance of the true centres of ``poses`` from
        their mean (1 m if they coincide), so both terms lie in about [0, 1] and a
        prediction at the mean pose scores about -1.5.  ``poses``: ``(n, 7)`` or
        ``(n, 4, 4)`` as in ``fit``.
        """
        P = as_poses(poses)
        X, _ = self._check_query(X)
        if P.shape[0] != X.shape[0]:
            raise ValueError(f"X has {X.shape[0]} rows but poses has {P.shape[0]}")
        pred = self.core_model(self._check_dtype(self.dtype)).predict_batch(X, num_threads=self._threads())
        centres = P[:, 4:]
        scale = float(np.sqrt(np.mean(np.sum((centres - centres.mean(axis=0)) ** 2, axis=1))))
        err = (translation_error(pred[:, 4:], centres) / (scale if scale > 0 else 1.0)
               + rotation_error_deg(pred[:, :4], P[:, :4]) / 180.0)
        return -float(np.median(err))

    def predict_with_confidence(self, X):
        """``(poses (n, 7), confidence (n,))``; confidence in (0, 1], higher = more
        trustworthy: expected value change under bit flips of low-margin bits (ieee,
        gray) or the quaternion norm defect and range excess (continuous), times a router
        margin term (``sasse._core.Model.confidence``, docs/architecture.md)."""
        X, single = self._check_query(X)
        P, conf = self.core_model(self._check_dtype(self.dtype)).predict_batch_with_confidence(X, num_threads=self._threads())
        return (P[0], float(conf[0])) if single else (P, conf)

    def route(self, X) -> np.ndarray:
        """Part index of each row of ``X (n, d)`` (an int for one descriptor ``X (d,)``)."""
        X, single = self._check_query(X)
        parts, _ = self.core_model(self._check_dtype(self.dtype)).decision_batch(X)
        return int(parts[0]) if single else parts

    def storage_bytes(self, dtype: str | None = None, as_float64: bool = False) -> dict:
        """Storage breakdown in bytes (W, Z, router, biases, bounds, total) at ``dtype``
        (default: the estimator's ``dtype``, what ``save`` writes).

        ``as_float64=True`` counts W, Z and the router at 8 bytes, the paper's
        convention: then ``W + Z + router == 8 (k r (d + 7b) + (k - 1)(d + 1))``.
        """
        return self.core_model(self._check_dtype(self.dtype if dtype is None else dtype)).storage_bytes(as_float64)

    def save(self, path, dtype: str | None = None, metadata: dict | None = None,
             dataset: str | None = None):
        """Write the model file (verified, atomically; an existing file survives a failed
        save: :func:`sasse.model_io.save`).

        ``dtype`` is the weight storage, "float16" or "float32" (default: ``self.dtype``).
        """
        from sasse import model_io

        self._check_fitted()
        return model_io.save(self, path, dtype=dtype, metadata=metadata, dataset=dataset)

    @property
    def selection_objective_(self) -> np.ndarray:
        """Per part: relative embedding residual ``||Yc - Yc_C Z||_F / ||Yc||_F``."""
        self._check_fitted()
        return np.array([p.objective / p.label_norm if p.label_norm > 0 else 0.0 for p in self.parts_])

    # pybind11 objects are rebuilt on demand, never pickled.
    def __getstate__(self):
        state = self.__dict__.copy()
        state.pop("_core_cache", None)
        return state
