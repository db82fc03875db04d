"""VLAD: vectors of locally aggregated descriptors (Jegou et al. 2010).

With codebook ``C (K x D)`` (k-means over sampled training local descriptors) and the
local descriptors ``x_i`` of one image, each assigned to its nearest codeword
``a(i) = argmin_k ||x_i - c_k||^2`` (lowest k on ties):

1. residual aggregation  ``v_k = sum_{a(i) = k} (x_i - c_k)``;
2. intra-normalization (``intra_norm``)  ``v_k <- v_k / ||v_k||`` per block (Arandjelovic
   & Zisserman 2013; a zero block stays zero);
3. power normalization (``power_norm``)  ``v <- sign(v) sqrt(|v|)`` elementwise;
4. L2 normalization (``l2_norm``)  ``v <- v / ||v||`` (the zero vector stays zero).

Every step can be switched off.  An image without keypoints gives the zero vector.
The output is ``K * D`` floats, block k first-to-last (the paper: K = 8, SIFT, 1024).
The default ``backend="cpp"`` runs the C++ aggregation (``sasse::VladEncoder``, the one
an embedded user links); :func:`vlad_numpy` is the numpy implementation (float64).
"""
from __future__ import annotations

import struct

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.cluster import KMeans
from sklearn.exceptions import NotFittedError

from sasse import _core

__all__ = ["VLAD", "vlad_numpy", "VLAD_TAG", "sample_descriptors"]

VLAD_TAG = b"VLAD"
BACKENDS = ("cpp", "numpy")
_HEAD = struct.Struct("<IIIIII")      # K, D, option bits, local kind, max_features, orb_levels


def vlad_numpy(X, codebook, intra_norm=True, power_norm=True, l2_norm=True) -> np.ndarray:
    """VLAD ``(K*D,)`` float32 of local descriptors ``X (n, D)``, computed in float64."""
    C = np.asarray(codebook, np.float64)
    K, D = C.shape
    X = np.asarray(X, np.float64).reshape(-1, D)
    V = np.zeros((K, D))
    if len(X):
        d2 = (X * X).sum(1)[:, None] - 2.0 * X @ C.T + (C * C).sum(1)[None, :]
        a = np.argmin(d2, axis=1)
        np.add.at(V, a, X - C[a])
    if intra_norm:
        n = np.linalg.norm(V, axis=1, keepdims=True)
        V = np.divide(V, n, out=np.zeros_like(V), where=n > 0)
    v = V.ravel()
    if power_norm:
        v = np.sign(v) * np.sqrt(np.abs(v))
    if l2_norm:
        n = np.linalg.norm(v)
        if n > 0:
            v = v / n
    return v.astype(np.float32)


def sample_descriptors(locals_, max_samples, seed) -> np.ndarray:
    """Stack local descriptors (a list of (n_i, D) arrays, or one array) and sample at
    most ``max_samples`` rows without replacement (seeded)."""
    if isinstance(locals_, np.ndarray) and locals_.ndim == 2:
        X = locals_
    else:
        arrs = [np.asarray(a, np.float32) for a in locals_]
        if not arrs:
            raise ValueError("need local descriptors of at least one image, got none")
        dims = {a.shape[1] for a in arrs if a.ndim == 2}
        if len(dims) != 1 or any(a.ndim != 2 for a in arrs):
            raise ValueError(f"local descriptors must all have shape (n_i, D) with one D, got D in {sorted(dims)}")
        X = np.concatenate(arrs)
    X = np.asarray(X, np.float32)
    if not np.isfinite(X).all():
        raise ValueError("local descriptors must be finite")
    if len(X) > max_samples:
        X = X[np.sort(np.random.default_rng(seed).choice(len(X), max_samples, replace=False))]
    return X


def _check_flag(name, v):
    if not isinstance(v, (bool, np.bool_)):
        raise ValueError(f"{name} must be a bool, got {v!r}")


class VLAD(BaseEstimator):
    """VLAD aggregator (scikit-learn conventions; fitted attribute ``codebook_``).

    Parameters
    ----------
    n_clusters : int, default 8
        Codewords K (the paper: 8).
    intra_norm, power_norm, l2_norm : bool, default True
        The normalization steps of the module docstring.
    max_samples : int, default 100_000
        Training local descriptors sampled for k-means.
    backend : {"cpp", "numpy"}, default "cpp"
    random_state : int, default 0
        Seeds the sample and k-means.
    """

    kind = "vlad"
    tag = VLAD_TAG

    def __init__(self, n_clusters=8, intra_norm=True, power_norm=True, l2_norm=True,
                 max_samples=100_000, backend="cpp", random_state=0):
        self.n_clusters = n_clusters
        self.intra_norm = intra_norm
        self.power_norm = power_norm
        self.l2_norm = l2_norm
        self.max_samples = max_samples
        self.backend = backend
        self.random_state = random_state

    def _validate(self):
        for name in ("intra_norm", "power_norm", "l2_norm"):
            _check_flag(name, getattr(self, name))
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if not isinstance(self.n_clusters, (int, np.integer)) or self.n_clusters < 1:
            raise ValueError(f"n_clusters must be an integer >= 1, got {self.n_clusters!r}")

    def fit(self, locals_, y=None):
        """k-means codebook over sampled local descriptors (list of (n_i, D) or one array)."""
        self._validate()
        X = sample_descriptors(locals_, self.max_samples, self.random_state)
        if len(X) < self.n_clusters:
            raise ValueError(f"need at least n_clusters = {self.n_clusters} local descriptors, got {len(X)}")
        km = KMeans(n_clusters=self.n_clusters, n_init=3, random_state=self.random_state).fit(X)
        # Rounded to float32 once: training and localization use the stored codebook.
        self.set_codebook(km.cluster_centers_)
        return self

    def set_codebook(self, codebook):
        C = np.ascontiguousarray(codebook, np.float32)
        if C.ndim != 2 or not (1 <= C.shape[0] <= 65536 and 1 <= C.shape[1] <= 65536):
            raise ValueError(f"codebook must have shape (K, D) with K, D in [1, 65536], got {C.shape}")
        if not np.isfinite(C).all():
            raise ValueError("codebook must be finite (after rounding to float32)")
        self.codebook_ = C
        self.n_features_in_ = C.shape[1]
        self._encoder = None
        return self

    def _check_fitted(self):
        if not hasattr(self, "codebook_"):
            raise NotFittedError("This VLAD instance is not fitted yet; call fit(local_descriptors) first")

    @property
    def dim(self) -> int:
        self._check_fitted()
        return self.codebook_.size

    def encoder(self) -> "_core.VladEncoder":
        self._check_fitted()
        if getattr(self, "_encoder", None) is None:
            self._encoder = _core.VladEncoder(self.codebook_, bool(self.intra_norm), bool(self.power_norm),
                                              bool(self.l2_norm))
        return self._encoder

    def encode(self, X) -> np.ndarray:
        """VLAD ``(K*D,)`` float32 of one image's local descriptors ``X (n, D)``."""
        self._check_fitted()
        self._validate()
        D = self.codebook_.shape[1]
        X = np.asarray(X, np.float32)
        if X.size == 0:
            X = X.reshape(0, D)
        if X.ndim != 2 or X.shape[1] != D:
            raise ValueError(f"local descriptors must have shape (n, {D}), got {X.shape}")
        if self.backend == "numpy":
            return vlad_numpy(X, self.codebook_, self.intra_norm, self.power_norm, self.l2_norm)
        return self.encoder().encode(np.ascontiguousarray(X))

    def transform(self, locals_) -> np.ndarray:
        """VLAD rows ``(n_images, K*D)`` of a list of local descriptor arrays."""
        return np.stack([self.encode(x) for x in locals_]) if len(locals_) else np.zeros((0, self.dim), np.float32)

    def params(self) -> dict:
        return {"kind": "vlad", "n_clusters": int(self.n_clusters), "intra_norm": bool(self.intra_norm),
                "power_norm": bool(self.power_norm), "l2_norm": bool(self.l2_norm)}

    def parameter_bytes(self, as_float64=False) -> int:
        """Storage of the codebook: K D numbers (float32 as stored; 8 bytes if as_float64)."""
        return self.dim * (8 if as_float64 else 4)

    def to_section(self, local_code: int, max_features: int, orb_levels: int = 8) -> bytes:
        """Body of the model file's ``VLAD`` section (docs/model-format.md)."""
        self._check_fitted()
        K, D = self.codebook_.shape
        bits = int(self.intra_norm) | int(self.power_norm) << 1 | int(self.l2_norm) << 2
        return _HEAD.pack(K, D, bits, local_code, max_features, orb_levels) + self.codebook_.astype("<f4").tobytes()

    def __getstate__(self):
        state = self.__dict__.copy()
        state.pop("_encoder", None)
        return state
