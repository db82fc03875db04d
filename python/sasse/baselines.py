"""Peers of SASSE, fitted on the same descriptors, with their storage counted honestly.

Every peer has ``fit(X, poses)``, ``predict(X) -> (n, 7)`` and ``storage_bytes()``,
so a table or a frontier plot can put them next to SASSE (see :mod:`sasse.demo` and
:mod:`sasse.experiments`).  Peers get the same advantages as SASSE and are counted at
the same precision.  Conventions, stated once here:

- every stored real number of a peer is counted at its ``dtype`` (default float16, the
  storage type of SASSE's default weights), and the peer predicts with the values
  rounded to that type, so what is counted is what is used;
- database poses are stored relative to the database centre (one float32 centre,
  12 bytes): 7 values per image at ``dtype`` (:func:`pose_bytes`), quaternions
  renormalized after rounding;
- full retrieval stores its L2-normalized descriptors; compressed retrieval its codes,
  PQ codebooks, PCA matrix and mean; the ridge peer its weights and intercepts plus the
  clamp bounds (2 values per output) that give it the same safe decode as SASSE.

Retrieval scores are inner products of L2-normalized descriptors (cosine similarity),
which for the L2-normalized VLAD/Fisher vectors of :mod:`sasse.features` is the same
ranking as the Euclidean nearest neighbour.
"""
from __future__ import annotations

import numpy as np

from sasse import codec
from sasse.pose import as_poses, mean_rotation, nearest_rotation, rotmat_to_quat

__all__ = ["MeanPose", "RandomPose", "Retrieval", "InterpolatedRetrieval", "CompressedRetrieval",
           "DirectRidge", "POSE_BYTES", "ROTATIONS", "pose_bytes", "faiss_available"]

#: Bytes of one pose stored as 7 float32 (the mean-pose peer's single pose).
POSE_BYTES = 28
#: Rotation targets of the ridge peer, SASSE's (``sasse.codec.ROTATIONS``, the C++ rotation
#: table): the canonical quaternion (qw >= 0), the quaternion with its sign taken nearest
#: the training mean rotation (one hemisphere, no flip discontinuity near qw = 0), or the
#: 9 entries of the rotation matrix projected back onto SO(3).
ROTATIONS = codec.ROTATIONS
_DTYPES = ("float16", "float32")


def _check_dtype(dtype):
    if dtype not in _DTYPES:
        raise ValueError(f"dtype must be 'float16' or 'float32', got {dtype!r}")
    return np.dtype(dtype)


def pose_bytes(n_poses: int, dtype="float16") -> int:
    """Bytes of ``n_poses`` database poses stored at ``dtype`` relative to a float32 centre."""
    return int(n_poses * 7 * _check_dtype(dtype).itemsize + 12)


def _stored_poses(P: np.ndarray, dtype) -> np.ndarray:
    """The poses a database at ``dtype`` holds: the centre (float32) plus the rounded
    offsets, quaternions rounded and renormalized (canonical qw >= 0)."""
    c = _rounded(P[:, 4:].mean(0), np.float32, np.float64)
    q = _rounded(P[:, :4], dtype, np.float64)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    t = c + _rounded(P[:, 4:] - c, dtype, np.float64)
    return np.concatenate([q, t], axis=1)


def _rounded(a, dtype, held=np.float32) -> np.ndarray:
    """``a`` rounded to the storage ``dtype``, held as ``held`` (float32 for a search)."""
    return np.asarray(a).astype(dtype).astype(held)


def _check_fit_input(X, poses, name):
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[0] == 0 or X.shape[1] == 0:
        raise ValueError(f"{name}: X must be a non-empty 2-D (n, d) array, got shape {X.shape}")
    if not np.issubdtype(X.dtype, np.number):
        raise ValueError(f"{name}: X must be numeric, got dtype {X.dtype}")
    X = X.astype(np.float32)
    if not np.isfinite(X).all():
        raise ValueError(f"{name}: X contains NaN or infinite values")
    P = as_poses(poses)
    if P.shape[0] != X.shape[0]:
        raise ValueError(f"{name}: X has {X.shape[0]} rows but poses has {P.shape[0]}")
    return X, P


def _check_query(X, d, name):
    X = np.asarray(X)
    if X.ndim == 1:
        X = X[None, :]
    if X.ndim != 2 or X.shape[1] != d:
        raise ValueError(f"{name}: queries must have shape (m, {d}), got {np.asarray(X).shape}")
    X = X.astype(np.float32)
    if not np.isfinite(X).all():
        raise ValueError(f"{name}: queries contain NaN or infinite values")
    return X


def _normalize_rows(X):
    n = np.linalg.norm(X, axis=1, keepdims=True)
    return X / np.where(n > 0, n, 1.0)


class _Peer:
    name = "peer"

    def _fitted(self):
        if not hasattr(self, "n_features_in_"):
            raise RuntimeError(f"{type(self).__name__} is not fitted; call fit(X, poses) first")


class MeanPose(_Peer):
    """Predicts the mean training pose (chordal L2 mean rotation, mean centre)."""

    name = "mean training pose"

    def fit(self, X, poses):
        _, P = _check_fit_input(X, poses, self.name)
        self.pose_ = np.r_[mean_rotation(P[:, :4]), P[:, 4:].mean(0)]
        self.n_features_in_ = np.asarray(X).shape[1]
        return self

    def predict(self, X):
        self._fitted()
        X = _check_query(X, self.n_features_in_, self.name)
        return np.tile(self.pose_, (len(X), 1))

    def storage_bytes(self):
        self._fitted()
        return POSE_BYTES


class RandomPose(_Peer):
    """A uniformly random rotation and a centre uniform in the training bounding box:
    the chance level every method must beat by a wide margin."""

    name = "random pose"

    def __init__(self, random_state=0):
        self.random_state = random_state

    def fit(self, X, poses):
        _, P = _check_fit_input(X, poses, self.name)
        self.lo_, self.hi_ = P[:, 4:].min(0), P[:, 4:].max(0)
        self.n_features_in_ = np.asarray(X).shape[1]
        self._rng = np.random.default_rng(self.random_state)
        return self

    def predict(self, X):
        self._fitted()
        X = _check_query(X, self.n_features_in_, self.name)
        q = self._rng.standard_normal((len(X), 4))       # isotropic in R^4: uniform on SO(3)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        q[q[:, 0] < 0] *= -1
        return np.concatenate([q, self._rng.uniform(self.lo_, self.hi_, (len(X), 3))], axis=1)

    def storage_bytes(self):
        self._fitted()
        return 2 * 3 * 8


class Retrieval(_Peer):
    """Top-1 image retrieval: the pose of the most similar training descriptor.

    Parameters
    ----------
    subsample : int, default 1
        Keep every ``subsample``-th training image (in the given order) as the database:
        the subsampled-retrieval peer, whose storage shrinks by the same factor.
    dtype : {"float16", "float32"}, default "float16"
        Storage type of the database descriptors and poses (searched as float32).
    """

    def __init__(self, subsample: int = 1, dtype: str = "float16"):
        self.subsample = subsample
        self.dtype = dtype

    _kind = "top-1 retrieval"

    @property
    def name(self):
        base = f"{self._kind} ({'fp16' if self.dtype == 'float16' else 'fp32'} db)"
        return base if self.subsample == 1 else f"{base}, every {_ordinal(self.subsample)}"

    def fit(self, X, poses):
        if isinstance(self.subsample, bool) or not isinstance(self.subsample, (int, np.integer)) \
                or self.subsample < 1:
            raise ValueError(f"subsample must be a positive integer, got {self.subsample!r}")
        _check_dtype(self.dtype)
        X, P = _check_fit_input(X, poses, self.name)
        keep = slice(None, None, int(self.subsample))
        self.db_ = _rounded(_normalize_rows(X[keep]), self.dtype)   # the stored values, searched in float32
        self.poses_ = _stored_poses(P[keep], self.dtype)
        self.n_features_in_ = X.shape[1]
        return self

    def similarities(self, X) -> np.ndarray:
        """Cosine similarity ``(m, n_db)`` of each query to each database descriptor."""
        self._fitted()
        return _normalize_rows(_check_query(X, self.n_features_in_, self.name)) @ self.db_.T

    def neighbours(self, X) -> np.ndarray:
        """Index into the database of each query's nearest descriptor."""
        return np.argmax(self.similarities(X), axis=1)

    def predict(self, X):
        return self.poses_[self.neighbours(X)]

    def storage_bytes(self):
        self._fitted()
        return int(self.db_.size * np.dtype(self.dtype).itemsize + pose_bytes(len(self.poses_), self.dtype))


class InterpolatedRetrieval(Retrieval):
    """Top-k retrieval with similarity-weighted pose interpolation.

    The ``k`` most similar database images vote with weights ``max(s_i - s_{k+1}, 0)``
    (cosine similarity above the first excluded neighbour's, so a clear winner
    dominates and near-ties share; equal weights when all ``k + 1`` tie): the centre is
    the weighted mean of their centres, the rotation their weighted chordal mean
    (:func:`sasse.pose.mean_rotation`).  ``k = 1`` is top-1 retrieval.  Storage is the
    same database as :class:`Retrieval`'s.
    """

    def __init__(self, k: int = 3, subsample: int = 1, dtype: str = "float16"):
        super().__init__(subsample=subsample, dtype=dtype)
        self.k = k

    @property
    def _kind(self):
        return f"top-{self.k} interpolated retrieval"

    def fit(self, X, poses):
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or self.k < 1:
            raise ValueError(f"k must be a positive integer, got {self.k!r}")
        return super().fit(X, poses)

    def predict(self, X):
        S = self.similarities(X)
        k = min(int(self.k), S.shape[1])
        order = np.argsort(-S, axis=1, kind="stable")
        top = order[:, :k]
        s = np.take_along_axis(S, top, axis=1)
        ref = np.take_along_axis(S, order[:, k:k + 1], axis=1) if k < S.shape[1] else s[:, -1:] - 1.0
        w = np.maximum(s - ref, 0.0)
        w[w.sum(1) <= 0] = 1.0
        w /= w.sum(1, keepdims=True)
        P = self.poses_[top]                                  # (m, k, 7)
        t = np.einsum("mk,mkc->mc", w, P[..., 4:])
        q = np.stack([mean_rotation(P[i, :, :4], weights=w[i]) for i in range(len(P))])
        return np.concatenate([q, t], axis=1)


def _ordinal(m: int) -> str:
    suffix = "th" if 10 <= m % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(m % 10, "th")
    return f"{m}{suffix}"


def faiss_available() -> bool:
    try:
        import faiss  # noqa: F401
    except ImportError:
        return False
    return True


class CompressedRetrieval(_Peer):
    """Top-1 retrieval on PCA-reduced, product-quantized descriptors (asymmetric search).

    Descriptors are L2-normalized, projected by PCA to ``n_components`` dimensions, and
    the projections encoded by a product quantizer of ``n_subquantizers`` sub-vectors with
    ``2**nbits`` centroids each.  A query is projected (not quantized) and compared with
    the decoded database by squared Euclidean distance (asymmetric distance computation).

    backend : {"auto", "faiss", "numpy"}
        faiss (``pip install sasse[bench]``) when available; "numpy" uses scikit-learn
        k-means per sub-space and a lookup-table search, the same algorithm.  "auto"
        picks faiss if it imports.
    dtype : {"float16", "float32"}, default "float16"
        Storage type of the PCA matrix and mean, the codebooks and the poses; the
        search uses the rounded values (the database is encoded with the rounded
        codebooks and PCA).
    """

    def __init__(self, n_components: int = 64, n_subquantizers: int = 8, nbits: int = 8,
                 backend: str = "auto", random_state=0, dtype: str = "float16"):
        self.n_components = n_components
        self.n_subquantizers = n_subquantizers
        self.nbits = nbits
        self.backend = backend
        self.random_state = random_state
        self.dtype = dtype

    @property
    def name(self):
        return f"PCA{self.n_components}+PQ{self.n_subquantizers}x{self.nbits} retrieval"

    def fit(self, X, poses):
        from sklearn.decomposition import PCA

        X, P = _check_fit_input(X, poses, self.name)
        n, d = X.shape
        for nm in ("n_components", "n_subquantizers", "nbits"):
            v = getattr(self, nm)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{nm} must be a positive integer, got {v!r}")
        dp, m, nb = int(self.n_components), int(self.n_subquantizers), int(self.nbits)
        if dp > min(n, d):
            raise ValueError(f"n_components = {dp} exceeds min(n_samples, n_features) = {min(n, d)}")
        if dp % m:
            raise ValueError(f"n_components = {dp} must be a multiple of n_subquantizers = {m}")
        if nb > 16:
            raise ValueError(f"nbits must be at most 16, got {nb}")
        if n < 2 ** nb:
            raise ValueError(f"{n} training descriptors are fewer than the 2**nbits = {2 ** nb} "
                             "centroids of each sub-quantizer; lower nbits")
        if self.backend not in ("auto", "faiss", "numpy"):
            raise ValueError(f"backend must be 'auto', 'faiss' or 'numpy', got {self.backend!r}")
        _check_dtype(self.dtype)
        backend = self.backend
        if backend == "auto":
            backend = "faiss" if faiss_available() else "numpy"
        elif backend == "faiss" and not faiss_available():
            raise ImportError("backend='faiss' needs faiss-cpu: pip install 'sasse[bench]'")
        Xn = _normalize_rows(X)
        pca = PCA(n_components=dp, random_state=self.random_state).fit(Xn)
        self.pca_mean_ = _rounded(pca.mean_, self.dtype)
        self.pca_components_ = _rounded(pca.components_, self.dtype)   # (d', d)
        Y = np.ascontiguousarray((Xn - self.pca_mean_) @ self.pca_components_.T, np.float32)
        self.backend_ = backend
        sub = dp // m
        if backend == "faiss":
            import faiss

            # IndexPQ searches asymmetrically (exact query sub-vectors against the
            # centroids), the same as the numpy path below; faiss does the search too.
            index = faiss.IndexPQ(dp, m, nb)
            index.pq.cp.seed = int(self.random_state or 0)
            # Small scenes have fewer than faiss's 39 points per centroid: that is the
            # experiment's choice (stated by the peer's name), not worth a warning line.
            index.pq.cp.min_points_per_centroid = 1
            index.train(Y)
            pq = index.pq
            # The stored (rounded) codebooks encode the database and answer the queries.
            self.codebooks_ = _rounded(faiss.vector_to_array(pq.centroids).reshape(m, 2 ** nb, sub), self.dtype)
            faiss.copy_array_to_vector(self.codebooks_.ravel(), pq.centroids)
            index.add(Y)
            self.index_ = index
            codes = faiss.vector_to_array(index.codes).reshape(n, pq.code_size)
            self.codes_ = self._unpack_faiss_codes(codes, m, nb)
        else:
            from sklearn.cluster import KMeans

            self.codebooks_ = np.zeros((m, 2 ** nb, sub), np.float32)
            self.codes_ = np.zeros((n, m), np.int64)
            for j in range(m):
                Yj = Y[:, j * sub:(j + 1) * sub]
                km = KMeans(n_clusters=2 ** nb, n_init=1, max_iter=25, random_state=self.random_state).fit(Yj)
                self.codebooks_[j] = _rounded(km.cluster_centers_, self.dtype)
                # nearest rounded centroid (ties: lowest index)
                self.codes_[:, j] = np.argmin(((Yj[:, None, :] - self.codebooks_[j][None]) ** 2).sum(-1), axis=1)
        self.poses_ = _stored_poses(P, self.dtype)
        self.n_features_in_ = d
        return self

    @staticmethod
    def _unpack_faiss_codes(codes, m, nb):
        """faiss packs m codes of nb bits little-endian into ceil(m nb / 8) bytes."""
        codes = np.asarray(codes, np.uint8)
        if nb == 8:
            return codes.astype(np.int64)
        bits = np.unpackbits(codes, axis=1, bitorder="little")[:, :m * nb].reshape(len(codes), m, nb)
        return (bits.astype(np.int64) << np.arange(nb)).sum(axis=2)

    def neighbours(self, X) -> np.ndarray:
        self._fitted()
        X = _normalize_rows(_check_query(X, self.n_features_in_, self.name))
        Y = (X - self.pca_mean_) @ self.pca_components_.T       # (q, d')
        if getattr(self, "backend_", None) == "faiss":
            _, idx = self.index_.search(np.ascontiguousarray(Y, np.float32), 1)
            return idx[:, 0].astype(np.intp)
        m, K, sub = self.codebooks_.shape
        # Lookup tables: squared distance of each query sub-vector to each centroid.
        Yq = Y.reshape(len(Y), m, 1, sub)
        tables = ((Yq - self.codebooks_[None]) ** 2).sum(-1)      # (q, m, K)
        dist = np.zeros((len(Y), len(self.codes_)), np.float32)
        for j in range(m):
            dist += tables[:, j, self.codes_[:, j]]
        return np.argmin(dist, axis=1)

    def predict(self, X):
        return self.poses_[self.neighbours(X)]

    def storage_bytes(self):
        self._fitted()
        m, K, sub = self.codebooks_.shape
        code_bytes = -(-len(self.codes_) * m * int(self.nbits) // 8)
        item = np.dtype(self.dtype).itemsize
        return int(code_bytes + (self.codebooks_.size + self.pca_components_.size + self.pca_mean_.size) * item
                   + pose_bytes(len(self.poses_), self.dtype))


class DirectRidge(_Peer):
    """Ridge regression of the pose, with SASSE's safe decode.

    Targets: the centre and the rotation in the ``rotation`` representation of
    :data:`ROTATIONS` (4 quaternion values, or 9 matrix entries).  Predictions are
    clamped into the training range of each output (as SASSE's safe decode clamps
    into its part's range); the quaternion is renormalized (the mean rotation below
    norm 1e-6), the matrix projected onto SO(3) (SVD, det +1).  The same ridge
    penalty as SASSE (``alpha = 0.1``); weights, intercepts and bounds counted and
    used at ``dtype``.
    """

    def __init__(self, alpha: float = 0.1, rotation: str = "quaternion", clamp: bool = True,
                 dtype: str = "float16"):
        self.alpha = alpha
        self.rotation = rotation
        self.clamp = clamp
        self.dtype = dtype

    @property
    def name(self):
        target = {"quaternion": "7-D pose", "hemisphere": "hemisphere quaternion", "matrix": "rotation matrix"}
        return f"direct ridge ({target.get(self.rotation, self.rotation)}{'' if self.clamp else ', no clamp'})"

    def _targets(self, P):
        return codec.pose_components(P, self.rotation, self.center_[:4])

    def fit(self, X, poses):
        from sklearn.linear_model import Ridge

        codec.check_rotation(self.rotation)
        _check_dtype(self.dtype)
        X, P = _check_fit_input(X, poses, self.name)
        self.center_ = np.r_[mean_rotation(P[:, :4]), P[:, 4:].mean(0)]
        T = self._targets(P)
        m = Ridge(alpha=self.alpha).fit(X.astype(np.float64), T)
        # the stored weights; the intercept re-derived from them (as SASSE's export does)
        self.coef_ = _rounded(m.coef_, self.dtype, np.float64)          # (L, d)
        x_mean = X.astype(np.float64).mean(0)
        self.intercept_ = _rounded(T.mean(0) - self.coef_ @ x_mean, self.dtype, np.float64)
        self.lo_ = _rounded(T.min(0), self.dtype, np.float64)
        self.hi_ = _rounded(T.max(0), self.dtype, np.float64)
        self.n_features_in_ = X.shape[1]
        return self

    def predict(self, X):
        self._fitted()
        X = _check_query(X, self.n_features_in_, self.name)
        V = X.astype(np.float64) @ self.coef_.T + self.intercept_
        if self.clamp:
            V = np.clip(np.nan_to_num(V, nan=0.0), self.lo_, self.hi_)
        t = V[:, -3:]
        if self.rotation == "matrix":
            q = rotmat_to_quat(nearest_rotation(V[:, :9].reshape(-1, 3, 3)))
        else:
            q = V[:, :4]
            n = np.linalg.norm(q, axis=1, keepdims=True)
            small = n[:, 0] < 1e-6                            # degenerate: fall back to the mean rotation
            q = np.where(small[:, None], self.center_[:4], q / np.where(small[:, None], 1.0, n))
            q[q[:, 0] < 0] *= -1
        return np.concatenate([q, t], axis=1)

    def storage_bytes(self):
        self._fitted()
        L = self.coef_.shape[0]
        bounds = 2 * L if self.clamp else 0
        return int(((self.n_features_in_ + 1) * L + bounds) * np.dtype(self.dtype).itemsize)
