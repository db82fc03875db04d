"""Fisher vectors with a diagonal GMM (Perronnin et al. 2010, "improved" FV).

GMM ``(w_k, mu_k, sigma_k^2)``, K components over D-dimensional local descriptors
(scikit-learn ``GaussianMixture(covariance_type="diag")``).  With posteriors
``gamma_ik`` of the n descriptors of one image:

    G_mu_k    = 1 / (n sqrt(w_k))   sum_i gamma_ik (x_i - mu_k) / sigma_k
    G_sigma_k = 1 / (n sqrt(2 w_k)) sum_i gamma_ik [((x_i - mu_k) / sigma_k)^2 - 1]

The vector is ``[G_mu_0 .. G_mu_{K-1}, G_sigma_0 .. G_sigma_{K-1}]``, ``2 K D`` floats.
Improved FV normalization: signed square root (``power_norm``) then L2 (``l2_norm``).
No keypoints: the zero vector.  Posteriors are computed in float64 from the stored
(float32-rounded) GMM, so a loaded model reproduces the training descriptors.
"""
from __future__ import annotations

import struct

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.exceptions import NotFittedError
from sklearn.mixture import GaussianMixture

from sasse.features.vlad import _check_flag, sample_descriptors

__all__ = ["FisherVector", "FISHER_TAG"]

FISHER_TAG = b"FISH"
_HEAD = struct.Struct("<IIIIII")      # K, D, option bits, local kind, max_features, orb_levels


class FisherVector(BaseEstimator):
    """Fisher-vector aggregator; fitted attributes ``weights_ (K,)``, ``means_ (K, D)``,
    ``variances_ (K, D)`` (float32).

    Parameters
    ----------
    n_components : int, default 8
    power_norm, l2_norm : bool, default True
    max_samples : int, default 100_000
    reg_covar : float, default 1e-3
        Added to the variances (the GaussianMixture parameter); SIFT/ORB have
        near-constant dimensions.
    random_state : int, default 0
    """

    kind = "fisher"
    tag = FISHER_TAG

    def __init__(self, n_components=8, power_norm=True, l2_norm=True, max_samples=100_000,
                 reg_covar=1e-3, random_state=0):
        self.n_components = n_components
        self.power_norm = power_norm
        self.l2_norm = l2_norm
        self.max_samples = max_samples
        self.reg_covar = reg_covar
        self.random_state = random_state

    def fit(self, locals_, y=None):
        _check_flag("power_norm", self.power_norm)
        _check_flag("l2_norm", self.l2_norm)
        if not isinstance(self.n_components, (int, np.integer)) or self.n_components < 1:
            raise ValueError(f"n_components must be an integer >= 1, got {self.n_components!r}")
        X = sample_descriptors(locals_, self.max_samples, self.random_state)
        if len(X) < self.n_components:
            raise ValueError(f"need at least n_components = {self.n_components} local descriptors, got {len(X)}")
        gmm = GaussianMixture(self.n_components, covariance_type="diag", reg_covar=self.reg_covar,
                              random_state=self.random_state, max_iter=100).fit(X.astype(np.float64))
        return self.set_gmm(gmm.weights_, gmm.means_, gmm.covariances_)

    def set_gmm(self, weights, means, variances):
        w = np.asarray(weights, np.float32)
        mu = np.ascontiguousarray(means, np.float32)
        var = np.ascontiguousarray(variances, np.float32)
        K = w.shape[0]
        if w.ndim != 1 or mu.ndim != 2 or mu.shape[0] != K or var.shape != mu.shape:
            raise ValueError(f"GMM must be weights (K,), means (K, D), variances (K, D), got "
                             f"{w.shape}, {mu.shape}, {var.shape}")
        if not (np.isfinite(w).all() and np.isfinite(mu).all() and np.isfinite(var).all()) \
                or (w <= 0).any() or (var <= 0).any():
            raise ValueError("GMM weights and variances must be positive and finite, means finite")
        self.weights_, self.means_, self.variances_ = w, mu, var
        self.n_features_in_ = mu.shape[1]
        return self

    def _check_fitted(self):
        if not hasattr(self, "means_"):
            raise NotFittedError("This FisherVector instance is not fitted yet; call fit(local_descriptors) first")

    @property
    def dim(self) -> int:
        self._check_fitted()
        return 2 * self.means_.size

    def posteriors(self, X) -> np.ndarray:
        """gamma (n, K): component posteriors of the rows of X under the stored GMM."""
        w = self.weights_.astype(np.float64)
        mu = self.means_.astype(np.float64)
        var = self.variances_.astype(np.float64)
        X = np.asarray(X, np.float64)
        prec = 1.0 / var
        # log N(x | mu_k, diag var_k), expanded so the n x K x D tensor is never formed
        quad = (X * X) @ prec.T - 2.0 * X @ (mu * prec).T + ((mu * mu) * prec).sum(1)
        logp = -0.5 * (quad + np.log(var).sum(1) + X.shape[1] * np.log(2 * np.pi)) + np.log(w)
        logp -= logp.max(axis=1, keepdims=True)
        g = np.exp(logp)
        return g / g.sum(axis=1, keepdims=True)

    def encode(self, X) -> np.ndarray:
        """Fisher vector ``(2 K D,)`` float32 of one image's local descriptors ``X (n, D)``."""
        self._check_fitted()
        K, D = self.means_.shape
        X = np.asarray(X, np.float32)
        if X.size == 0:
            return np.zeros(2 * K * D, np.float32)
        if X.ndim != 2 or X.shape[1] != D:
            raise ValueError(f"local descriptors must have shape (n, {D}), got {X.shape}")
        n = len(X)
        g = self.posteriors(X)                                   # n x K
        w = self.weights_.astype(np.float64)
        mu = self.means_.astype(np.float64)
        sigma = np.sqrt(self.variances_.astype(np.float64))
        Xd = X.astype(np.float64)
        s0 = g.sum(0)                                            # K
        s1 = g.T @ Xd                                            # K x D
        s2 = g.T @ (Xd * Xd)                                     # K x D
        # sum_i g (x - mu)/sigma and sum_i g [((x - mu)/sigma)^2 - 1] from the moments
        gmu = (s1 - s0[:, None] * mu) / sigma / (n * np.sqrt(w))[:, None]
        gsig = ((s2 - 2 * mu * s1 + s0[:, None] * mu * mu) / sigma ** 2 - s0[:, None]) \
            / (n * np.sqrt(2 * w))[:, None]
        v = np.concatenate([gmu.ravel(), gsig.ravel()])
        if self.power_norm:
            v = np.sign(v) * np.sqrt(np.abs(v))
        if self.l2_norm:
            nv = np.linalg.norm(v)
            if nv > 0:
                v /= nv
        return v.astype(np.float32)

    def transform(self, locals_) -> np.ndarray:
        return np.stack([self.encode(x) for x in locals_]) if len(locals_) else np.zeros((0, self.dim), np.float32)

    def params(self) -> dict:
        return {"kind": "fisher", "n_components": int(self.n_components), "power_norm": bool(self.power_norm),
                "l2_norm": bool(self.l2_norm)}

    def parameter_bytes(self, as_float64=False) -> int:
        """Storage of the GMM: K (1 + 2 D) numbers (float32 as stored; 8 bytes if as_float64)."""
        self._check_fitted()
        return self.weights_.size * (1 + 2 * self.n_features_in_) * (8 if as_float64 else 4)

    def to_section(self, local_code: int, max_features: int, orb_levels: int = 8) -> bytes:
        """Body of the model file's ``FISH`` section (docs/model-format.md)."""
        self._check_fitted()
        K, D = self.means_.shape
        bits = int(self.power_norm) | int(self.l2_norm) << 1
        return (_HEAD.pack(K, D, bits, local_code, max_features, orb_levels) + self.weights_.astype("<f4").tobytes()
                + self.means_.astype("<f4").tobytes() + self.variances_.astype("<f4").tobytes())
