"""Product quantization of landmark descriptors (Jegou, Douze & Schmid, TPAMI 2011).

A descriptor ``x`` (d,) is cut into ``m`` consecutive sub-vectors of ``dsub = d / m``
dimensions; sub-space ``j`` has ``ks = 2**nbits`` centroids from k-means over the
training sub-vectors, and ``x`` is stored as the ``m`` indices of the nearest
centroids (one byte each).  The codebook is stored in float16 (``m * ks * dsub * 2``
bytes): training rounds it to float16 before encoding, so the codes are those of the
stored codebook.  Search (asymmetric distance, the query left unquantized) runs in C++
(``sasse._core.landmarks.pq_search_2nn``).
"""
from __future__ import annotations

import numpy as np
from sklearn.cluster import KMeans

from sasse import _core

__all__ = ["train_pq", "encode_pq"]


def train_pq(X, m: int, nbits: int = 8, *, seed: int = 0, max_iter: int = 25) -> np.ndarray:
    """Codebook ``(m, 2**nbits, d / m)`` float16 from training descriptors ``X (n, d)``.

    Raises ValueError unless X is finite with shape (n, d), d divisible by m, 1 <= nbits
    <= 8 and n >= 2**nbits.
    """
    X = np.asarray(X, dtype=np.float32)
    if X.ndim != 2:
        raise ValueError(f"X must have shape (n, d), got {X.shape}")
    n, d = X.shape
    if not (isinstance(m, (int, np.integer)) and m >= 1 and d % m == 0):
        raise ValueError(f"m must be a positive divisor of d = {d}, got {m!r}")
    if not (isinstance(nbits, (int, np.integer)) and 1 <= nbits <= 8):
        raise ValueError(f"nbits must be an integer in [1, 8], got {nbits!r}")
    ks = 1 << int(nbits)
    if n < ks:
        raise ValueError(f"X needs at least 2**nbits = {ks} rows, got {n}")
    if not np.isfinite(X).all():
        raise ValueError("X must be finite")
    from threadpoolctl import threadpool_limits

    dsub = d // m
    C = np.empty((m, ks, dsub), np.float32)
    # One OpenMP thread: sub-spaces of a few dimensions are too small to share, and
    # scikit-learn's spinning threads made a codebook 8x slower on a busy 2-core
    # machine (2.4 s against 19.8 s for 2,000 x 128, PQ 16 x 6); the codebook is then
    # the same whatever the machine's core count.
    with threadpool_limits(limits=1, user_api="openmp"):
        for j in range(m):
            sub = X[:, j * dsub:(j + 1) * dsub]
            km = KMeans(n_clusters=ks, n_init=1, max_iter=max_iter, random_state=seed + j).fit(sub)
            C[j] = km.cluster_centers_
    return C.astype(np.float16)


def encode_pq(codebook, X) -> np.ndarray:
    """Codes ``(n, m)`` uint8 of descriptors ``X (n, d)`` under a codebook ``(m, ks, dsub)``."""
    cb = _core.landmarks.PqCodebook(np.asarray(codebook, np.float32))
    return np.asarray(cb.encode(np.asarray(X, np.float32)), np.uint8)
