"""Column-subset selection of the label matrix (paper Sec. "Embedding of Label Matrix").

Everything works on the Gram matrix ``G = Yc^T Yc`` of the *centred* labels
``Yc = Y - 1 mu^T`` (L x L), so the fit needs only sufficient statistics.  Centring
is how constant columns (the sign bit of qw, high exponent bits) are handled: they
are zero in ``Yc``, are never worth selecting, get zero columns in ``Z`` and come
back exactly from ``mu`` at prediction.  The objective is therefore the paper's
Eq. label_embedding on centred labels,

    ||Yc - Yc_C pinv(Yc_C) Yc||_F^2 = tr(G) - tr(G_{:C} pinv(G_CC) G_{C:}).

Two strategies:
  * ``"leverage"``: randomized leverage-score sampling (Bi & Kwok 2013, ML-CSSP):
    with ``V_k`` the top-k eigenvectors of G (k = number of columns to choose),
    column j is drawn with probability ``||V_k[j]||^2 / k``; ``r`` distinct columns
    are drawn without replacement, and of ``n_trials`` seeded draws the one with the
    smallest objective is kept.
  * ``"qr"``: deterministic QR with column pivoting, run on ``A = S^(1/2) V^T`` (any
    A with ``A^T A = G`` has the same column norms and inner products as Yc, hence
    the same pivots).
"""
from __future__ import annotations

import functools
import threading

import numpy as np
import scipy.linalg
from threadpoolctl import ThreadpoolController

__all__ = ["SELECTIONS", "numerical_rank", "subset_objective", "projection", "select_columns", "eig_desc", "columns_kept"]

SELECTIONS = ("leverage", "qr")
#: Seeded draws of the leverage sampler; the best objective wins.
LEVERAGE_TRIALS = 16


_controller = None
_limited = threading.local()


def _one_blas_thread(fn):
    """Run ``fn`` with one BLAS thread.  The matrices here are L x L and r x r (L <= 448):
    threads only add synchronisation, and on a busy machine they cost 10-50x
    (``subset_objective`` at r = 20, L = 224: 0.8 ms on one thread, 40 ms with the
    default two, under load).  One ``ThreadpoolController`` (threadpoolctl scans the
    loaded libraries when it is made: 6 ms); nested calls do not limit again."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        global _controller
        if getattr(_limited, "on", False):
            return fn(*args, **kwargs)
        if _controller is None:
            _controller = ThreadpoolController()
        _limited.on = True
        try:
            with _controller.limit(limits=1, user_api="blas"):
                return fn(*args, **kwargs)
        finally:
            _limited.on = False
    return wrapper


def _eig_desc(G: np.ndarray):
    w, V = np.linalg.eigh((G + G.T) / 2.0)
    order = np.argsort(w)[::-1]
    return np.maximum(w[order], 0.0), V[:, order]


def _rank_tol(w: np.ndarray, L: int) -> float:
    # Eigenvalues of G are squared singular values of Yc; this relative threshold on them
    # keeps singular values above about sigma_max * sqrt(10 L eps), the floor a Gram
    # matrix can resolve (a stricter matrix_rank-style threshold would count noise).
    top = w[0] if w.size else 0.0
    return top * L * np.finfo(np.float64).eps * 10.0


@_one_blas_thread
def numerical_rank(G: np.ndarray, eig=None) -> int:
    """Rank of ``Yc`` from its Gram matrix ``G`` (``eig``: :func:`eig_desc` of G if known)."""
    w, _ = _eig_desc(G) if eig is None else eig
    if w.size == 0 or w[0] <= 0:
        return 0
    return int(np.sum(w > _rank_tol(w, G.shape[0])))


def columns_kept(G: np.ndarray, r: int, eig=None) -> int:
    """How many columns :func:`select_columns` keeps for ``r``: ``min(r, rank)``, at least 1."""
    return max(1, min(int(r), numerical_rank(G, eig)))


def _pinv_psd(M: np.ndarray) -> np.ndarray:
    w, V = _eig_desc(M)
    if w.size == 0 or w[0] <= 0:
        return np.zeros_like(M)
    keep = w > _rank_tol(w, M.shape[0])
    return (V[:, keep] / w[keep]) @ V[:, keep].T


@_one_blas_thread
def projection(G: np.ndarray, cols) -> np.ndarray:
    """``Z = pinv(Yc_C) Yc = pinv(G_CC) G_{C:}`` (r x L), from the Gram matrix alone."""
    cols = np.asarray(cols, dtype=np.intp)
    return _pinv_psd(G[np.ix_(cols, cols)]) @ G[cols, :]


@_one_blas_thread
def subset_objective(G: np.ndarray, cols) -> float:
    """``||Yc - Yc_C pinv(Yc_C) Yc||_F`` computed from ``G``."""
    cols = np.asarray(cols, dtype=np.intp)
    GC = G[cols, :]
    explained = float(np.sum(_pinv_psd(G[np.ix_(cols, cols)]) * (GC @ GC.T)))   # tr(pinv(G_CC) G_C: G_C:^T)
    return float(np.sqrt(max(np.trace(G) - explained, 0.0)))


@_one_blas_thread
def eig_desc(G: np.ndarray):
    """``(w, V)``: eigenvalues of the Gram matrix in descending order (clipped at 0) and
    their eigenvectors, what :func:`select_columns` starts from (computed once per part
    by a model search, whatever r)."""
    return _eig_desc(np.asarray(G, dtype=np.float64))


@_one_blas_thread
def select_columns(G: np.ndarray, r: int, method: str = "leverage", random_state=None, eig=None):
    """Choose up to ``r`` label columns; returns ``(sorted column indices, objective)``.
    ``eig``: :func:`eig_desc` of ``G`` if already computed.

    At most ``rank(Yc)`` columns are chosen: more cannot lower the objective (they
    would be linear combinations of the chosen ones), so ``r`` larger than the
    number of informative columns is safe and simply uses all of them.  A part
    whose labels are all constant (rank 0) keeps one column, whose Z row is zero.
    """
    if method not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {method!r}")
    G = np.asarray(G, dtype=np.float64)
    L = G.shape[0]
    w, V = _eig_desc(G) if eig is None else eig
    rank = numerical_rank(G, (w, V))
    k = min(int(r), rank)
    if k == 0:
        col = np.array([int(np.argmax(np.diag(G)))], dtype=np.intp)
        return col, subset_objective(G, col)
    if method == "qr":
        A = np.sqrt(w[:rank])[:, None] * V[:, :rank].T
        _, _, piv = scipy.linalg.qr(A, mode="economic", pivoting=True)
        cols = np.sort(piv[:k]).astype(np.intp)
        return cols, subset_objective(G, cols)
    lev = np.sum(V[:, :k] ** 2, axis=1)
    lev[np.diag(G) <= 0] = 0.0          # constant columns carry no information
    p = lev / lev.sum()
    rng = np.random.default_rng(random_state)
    nonzero = int(np.count_nonzero(p))
    best, best_obj = None, np.inf
    for _ in range(LEVERAGE_TRIALS):
        if nonzero >= k:
            cols = np.sort(rng.choice(L, size=k, replace=False, p=p))
        else:  # degenerate probabilities: take every column with positive leverage
            cols = np.flatnonzero(p)
        obj = subset_objective(G, cols)
        if obj < best_obj:
            best, best_obj = cols, obj
    return best, best_obj
