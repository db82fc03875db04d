"""Sufficient statistics of one part, and the ridge solve from them.

Per part the fit needs only ``n``, the means of X (d) and Y (L) and the centred
cross-products ``Sxx = Xc^T Xc`` (d x d), ``Sxy = Xc^T Yc`` (d x L) and
``Syy = Yc^T Yc`` (L x L).  They are accumulated in chunks and merged with the
pairwise update of Chan, Golub & LeVeque (numerically stable: no raw ``X^T X``
minus ``n m m^T`` cancellation), so memory does not grow with n and partial
statistics computed elsewhere (other processes, other machines) merge exactly.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg

from sasse import codec
from sasse.pose import canonicalize, quat_to_rotmat

__all__ = ["PartStats", "PoseSummary", "accumulate", "ridge_from_stats", "ridge_solver", "ridge_solver_dual"]


class PartStats:
    """Mergeable centred second-order statistics of ``(X, Y)`` rows."""

    def __init__(self, d: int, L: int):
        self.n = 0
        self.mean_x = np.zeros(d)
        self.mean_y = np.zeros(L)
        self.Sxx = np.zeros((d, d))
        self.Sxy = np.zeros((d, L))
        self.Syy = np.zeros((L, L))
        self._cache = {}

    def cached(self, key, make):
        """``make()`` computed once per ``key`` until the statistics change (the ridge
        factor and the label Gram's eigendecomposition, shared by every r of a model
        search, :func:`sasse.select`)."""
        cache = self.__dict__.setdefault("_cache", {})
        if key not in cache:
            cache[key] = make()
        return cache[key]

    def __getstate__(self):                 # the cache is not shipped to Dask workers
        return {k: v for k, v in self.__dict__.items() if k != "_cache"}

    @classmethod
    def from_chunk(cls, X: np.ndarray, Y: np.ndarray) -> "PartStats":
        X = np.asarray(X, dtype=np.float64)
        Y = np.asarray(Y, dtype=np.float64)
        s = cls(X.shape[1], Y.shape[1])
        s.n = X.shape[0]
        if s.n:
            s.mean_x = X.mean(axis=0)
            s.mean_y = Y.mean(axis=0)
            Xc = X - s.mean_x
            Yc = Y - s.mean_y
            s.Sxx = Xc.T @ Xc
            s.Sxy = Xc.T @ Yc
            s.Syy = Yc.T @ Yc
        return s

    def merge(self, other: "PartStats") -> "PartStats":
        """Combine in place with another part's statistics (same d, L); returns self."""
        if other.n == 0:
            return self
        self._cache = {}
        if self.n == 0:
            self.__dict__.update({k: np.array(v, copy=True) if isinstance(v, np.ndarray) else v
                                  for k, v in other.__dict__.items() if k != "_cache"})
            return self
        n = self.n + other.n
        dx = other.mean_x - self.mean_x
        dy = other.mean_y - self.mean_y
        f = self.n * other.n / n
        self.Sxx += other.Sxx + f * np.outer(dx, dx)
        self.Sxy += other.Sxy + f * np.outer(dx, dy)
        self.Syy += other.Syy + f * np.outer(dy, dy)
        self.mean_x += dx * (other.n / n)
        self.mean_y += dy * (other.n / n)
        self.n = n
        return self

    def update(self, X: np.ndarray, Y: np.ndarray) -> "PartStats":
        """Accumulate a chunk of rows; returns self."""
        return self.merge(PartStats.from_chunk(X, Y))


def accumulate(stats: PartStats, X, P, rows, encoding: str, bits: int, lo, hi, chunk_size: int,
               rotation: str = "quaternion", reference=None) -> PartStats:
    """Add rows ``rows`` of descriptors ``X`` and poses ``P`` to ``stats`` in chunks of
    ``chunk_size``; labels are ``codec.encode`` of the poses' components in ``rotation``
    (:func:`sasse.codec.pose_components`, ``reference``: the part's mean rotation) with
    the part's range ``lo, hi``.  One code path for the in-memory fit and the chunks of
    the out-of-core one."""
    rows = np.asarray(rows, dtype=np.intp)
    for s in range(0, rows.size, chunk_size):
        r = rows[s:s + chunk_size]
        comps = codec.pose_components(P[r], rotation, reference)
        stats.update(X[r], codec.encode(comps, encoding, bits, lo, hi))
    return stats


class PoseSummary:
    """Mergeable pose summary of a part: count, per-component range ``lo, hi`` (C: 7, or
    12 for ``rotation="matrix"``) of the components regressed in ``rotation``
    (:func:`sasse.codec.pose_components`), ``sum q q^T`` (4 x 4) and ``sum t`` (3);
    :meth:`reference` is the mean rotation, :meth:`center` the fallback pose."""

    def __init__(self, rotation: str = "quaternion"):
        self.rotation = codec.check_rotation(rotation)
        C = codec.n_components(rotation)
        self.n = 0
        self.lo = np.full(C, np.inf)
        self.hi = np.full(C, -np.inf)
        self.qq = np.zeros((4, 4))
        self.tsum = np.zeros(3)

    @classmethod
    def from_poses(cls, P: np.ndarray, rotation: str = "quaternion") -> "PoseSummary":
        P = np.asarray(P, dtype=np.float64)
        s = cls(rotation)
        if P.shape[0]:
            s.n = P.shape[0]
            s.qq = P[:, :4].T @ P[:, :4]
            s.tsum = P[:, 4:].sum(axis=0)
            comps = s.components(P)
            s.lo, s.hi = comps.min(axis=0), comps.max(axis=0)
        return s

    def reference(self) -> np.ndarray:
        """(4,) the part's mean rotation: the chordal mean (top eigenvector of
        ``sum q q^T``, sign-free), canonical (qw >= 0).  The hemisphere of a part."""
        if self.n == 0:
            raise ValueError("the pose summary of an empty part has no mean rotation")
        w, v = np.linalg.eigh(self.qq)
        m = v[:, np.argmax(w)]
        return canonicalize(m / np.linalg.norm(m))

    def components(self, P: np.ndarray) -> np.ndarray:
        """Poses ``(n, 7)`` of this part as its regressed components ``(n, C)``."""
        ref = self.reference() if self.rotation == "hemisphere" else None
        return codec.pose_components(P, self.rotation, ref)

    def merge(self, other: "PoseSummary") -> "PoseSummary":
        """Combine in place (exact: min, max and sums); returns self.  Not for
        ``rotation="hemisphere"``: its range is of quaternions aligned to the part's mean
        rotation, which the merge changes (ValueError)."""
        if self.rotation != other.rotation:
            raise ValueError(f"cannot merge pose summaries of rotation {self.rotation!r} and {other.rotation!r}")
        if self.rotation == "hemisphere" and self.n and other.n:
            raise ValueError("pose summaries of rotation='hemisphere' do not merge: the alignment "
                             "depends on the part's mean rotation; summarize all poses at once")
        self.n += other.n
        self.lo = np.minimum(self.lo, other.lo)
        self.hi = np.maximum(self.hi, other.hi)
        self.qq = self.qq + other.qq
        self.tsum = self.tsum + other.tsum
        return self

    def center(self) -> np.ndarray:
        """(C,) fallback pose: the chordal-mean rotation (top eigenvector of ``sum q q^T``)
        and the mean centre.  quaternion, hemisphere: the quaternion clipped into the
        training range and renormalized; matrix: its rotation matrix (row-major, not
        clipped: a clipped matrix is no rotation)."""
        if self.n == 0:
            raise ValueError("the pose summary of an empty part has no centre")
        q = self.reference()
        t = self.tsum / self.n
        if self.rotation == "matrix":
            return np.concatenate([quat_to_rotmat(q).reshape(9), t])
        q = np.clip(q, self.lo[:4], self.hi[:4])
        return np.concatenate([q / np.linalg.norm(q), t])


def ridge_solver(Sxx: np.ndarray, alpha: float):
    """``solve(B) = (Sxx + alpha I)^-1 B`` by a Cholesky factorization in float64 (never an
    explicit inverse)."""
    A = Sxx.copy()
    A.flat[::A.shape[0] + 1] += float(alpha)                 # + alpha I without a d x d identity
    cf = scipy.linalg.cho_factor(A, lower=False, check_finite=False, overwrite_a=True)
    return lambda B: scipy.linalg.cho_solve(cf, B, check_finite=False)


def ridge_solver_dual(Xc: np.ndarray, alpha: float):
    """The same ``solve`` from the n centred rows ``Xc`` (n x d) themselves, for n < d:
    by Woodbury, ``(Xc^T Xc + a I)^-1 B = (B - Xc^T (Xc Xc^T + a I)^-1 Xc B) / a``, an
    n x n factorization instead of d x d (and no d x d Gram matrix)."""
    a = float(alpha)
    K = Xc @ Xc.T
    K.flat[::K.shape[0] + 1] += a
    cf = scipy.linalg.cho_factor(K, lower=False, check_finite=False, overwrite_a=True)
    return lambda B: (B - Xc.T @ scipy.linalg.cho_solve(cf, Xc @ B, check_finite=False)) / a


def ridge_from_stats(stats: PartStats, cols, alpha: float):
    """Ridge regression of the selected centred label columns (paper Eq. W_solution).

    ``W = (Xc^T Xc + alpha I)^-1 Xc^T Yc_C`` (:func:`ridge_solver`; the solver is cached
    on ``stats``, so every r of a model search shares one factorization).  The
    intercept is not regularized: the data are centred, which is exactly
    scikit-learn's ``Ridge(fit_intercept=True)``.  Returns ``(W (d x r), c (r,))`` with
    ``W^T x + c`` the prediction of the centred labels ``Yc_C`` (so ``c = -mean_x^T W``;
    add ``mean_y[cols]`` for the raw labels).
    """
    cols = np.asarray(cols, dtype=np.intp)
    solve = stats.cached(("ridge", float(alpha)), lambda: ridge_solver(stats.Sxx, alpha))
    W = solve(stats.Sxy[:, cols])
    c = -stats.mean_x @ W
    return W, c
