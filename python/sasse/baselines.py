"""Peers of SASSE, fitted on the same descriptors, with their storage counted honestly.

Every peer has ``fit(X, poses)``, ``predict(X) -> (n, 7)`` and ``storage_bytes()``,
so a table or a frontier plot can put them next to SASSE (see :mod:`sasse.demo` and
:mod:`sasse.experiments`).  Storage conventions, stated once here:

- poses of a retrieval database are stored as float32, 7 x 4 = 28 bytes per image;
- descriptors of the full-retrieval database are float16 (2 bytes per value), the
  same storage type as SASSE's default weights;
- the ridge peer's weights are float16, (d + 1) x 7 values, for the same reason;
- compressed retrieval counts its codes, its PQ codebooks (float32), its PCA matrix and
  mean (float32) and the database poses.

Retrieval scores are inner products of L2-normalized descriptors (cosine similarity),
which for the L2-normalized VLAD/Fisher vectors of :mod:`sasse.features` is the same
ranking as the Euclidean nearest neighbour.
"""
from __future__ import annotations

import numpy as np

from sasse.pose import as_poses, mean_rotation

__all__ = ["MeanPose", "RandomPose", "Retrieval", "CompressedRetrieval", "DirectRidge",
           "POSE_BYTES", "faiss_available"]

#: Bytes of one stored database pose (7 float32).
POSE_BYTES = 28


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
        Storage type of the database descriptors (searched as float32).
    """

    def __init__(self, subsample: int = 1, dtype: str = "float16"):
        self.subsample = subsample
        self.dtype = dtype

    @property
    def name(self):
        base = f"top-1 retrieval ({'fp16' if self.dtype == 'float16' else 'fp32'} db)"
        return base if self.subsample == 1 else f"{base}, every {_ordinal(self.subsample)}"

    def fit(self, X, poses):
        if isinstance(self.subsample, bool) or not isinstance(self.subsample, (int, np.integer)) \
                or self.subsample < 1:
            raise ValueError(f"subsample must be a positive integer, got {self.subsample!r}")
        if self.dtype not in ("float16", "float32"):
            raise ValueError(f"dtype must be 'float16' or 'float32', got {self.dtype!r}")
        X, P = _check_fit_input(X, poses, self.name)
        keep = slice(None, None, int(self.subsample))
        db = _normalize_rows(X[keep]).astype(self.dtype)
        self.db_ = db.astype(np.float32)                 # the stored values, searched in float32
        self.poses_ = P[keep].copy()
        self.n_features_in_ = X.shape[1]
        return self

    def neighbours(self, X) -> np.ndarray:
        """Index into the database of each query's nearest descriptor."""
        self._fitted()
        X = _normalize_rows(_check_query(X, self.n_features_in_, self.name))
        return np.argmax(X @ self.db_.T, axis=1)

    def predict(self, X):
        return self.poses_[self.neighbours(X)]

    def storage_bytes(self):
        self._fitted()
        return int(self.db_.size * np.dtype(self.dtype).itemsize + len(self.poses_) * POSE_BYTES)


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
    """

    def __init__(self, n_components: int = 64, n_subquantizers: int = 8, nbits: int = 8,
                 backend: str = "auto", random_state=0):
        self.n_components = n_components
        self.n_subquantizers = n_subquantizers
        self.nbits = nbits
        self.backend = backend
        self.random_state = random_state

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
        backend = self.backend
        if backend == "auto":
            backend = "faiss" if faiss_available() else "numpy"
        elif backend == "faiss" and not faiss_available():
            raise ImportError("backend='faiss' needs faiss-cpu: pip install 'sasse[bench]'")
        Xn = _normalize_rows(X)
        pca = PCA(n_components=dp, random_state=self.random_state).fit(Xn)
        Y = np.ascontiguousarray(pca.transform(Xn), np.float32)
        self.pca_mean_ = pca.mean_.astype(np.float32)
        self.pca_components_ = pca.components_.astype(np.float32)   # (d', d)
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
            index.add(Y)
            self.index_ = index
            pq = index.pq
            self.codebooks_ = faiss.vector_to_array(pq.centroids).reshape(m, 2 ** nb, sub).astype(np.float32)
            codes = faiss.vector_to_array(index.codes).reshape(n, pq.code_size)
            self.codes_ = self._unpack_faiss_codes(codes, m, nb)
        else:
            from sklearn.cluster import KMeans

            self.codebooks_ = np.zeros((m, 2 ** nb, sub), np.float32)
            self.codes_ = np.zeros((n, m), np.int64)
            for j in range(m):
                km = KMeans(n_clusters=2 ** nb, n_init=1, max_iter=25,
                            random_state=self.random_state).fit(Y[:, j * sub:(j + 1) * sub])
                self.codebooks_[j] = km.cluster_centers_
                self.codes_[:, j] = km.labels_
        self.poses_ = P.copy()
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
        return int(code_bytes + self.codebooks_.size * 4 + self.pca_components_.size * 4
                   + self.pca_mean_.size * 4 + len(self.poses_) * POSE_BYTES)


class DirectRidge(_Peer):
    """Ridge regression of the 7-D pose (quaternion renormalized, qw >= 0).

    The same ridge penalty as SASSE (``alpha = 0.1``); weights counted as float16.
    """

    name = "direct ridge (7-D pose)"

    def __init__(self, alpha: float = 0.1):
        self.alpha = alpha

    def fit(self, X, poses):
        from sklearn.linear_model import Ridge

        X, P = _check_fit_input(X, poses, self.name)
        self.model_ = Ridge(alpha=self.alpha).fit(X.astype(np.float64), P)
        self.center_ = np.r_[mean_rotation(P[:, :4]), P[:, 4:].mean(0)]
        self.n_features_in_ = X.shape[1]
        return self

    def predict(self, X):
        self._fitted()
        X = _check_query(X, self.n_features_in_, self.name)
        V = self.model_.predict(X.astype(np.float64))
        n = np.linalg.norm(V[:, :4], axis=1, keepdims=True)
        small = n[:, 0] < 1e-6                            # degenerate: fall back to the mean rotation
        V[:, :4] = np.where(small[:, None], self.center_[:4], V[:, :4] / np.where(small[:, None], 1.0, n))
        V[V[:, 0] < 0, :4] *= -1
        return V

    def storage_bytes(self):
        self._fitted()
        return int((self.n_features_in_ + 1) * 7 * 2)
