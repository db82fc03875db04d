"""Product quantization of landmark descriptors (Jegou, Douze & Schmid, TPAMI 2011).

A descriptor ``x`` (d,) is cut into ``m`` consecutive sub-vectors of ``dsub = d / m``
dimensions; sub-space ``j`` has ``ks = 2**nbits`` centroids from k-means over the
training sub-vectors (Lloyd's iterations from distinct training rows drawn at random,
faiss's initialization; scikit-learn's k-means++ seeding cost more than twice its
iterations), and ``x`` is stored as the ``m`` indices of the nearest centroids (one
byte each).  The codebook is stored in float16 (``m * ks * dsub * 2`` bytes): training
rounds it to float16 before encoding, so the codes are those of the stored codebook.
Search (asymmetric distance, the query left unquantized) runs in C++
(``sasse._core.landmarks.pq_search_2nn``).
"""
from __future__ import annotations

import numpy as np

from sasse import _core

__all__ = ["train_pq", "encode_pq", "lloyd"]


def lloyd(X, centroids, max_iter: int = 25) -> np.ndarray:
    """Centroids ``(k, d)`` float32 after at most ``max_iter`` Lloyd iterations on rows
    ``X (n, d)`` from ``centroids``, stopping when no row changes its centroid.  A
    centroid left empty moves to the row farthest from its own centroid (the farthest
    first, one row per empty centroid; faiss splits a large cluster instead: either way
    no centroid stays empty)."""
    X = np.ascontiguousarray(X, dtype=np.float32)
    C = np.array(centroids, dtype=np.float32)
    k, d = C.shape
    x2 = np.einsum("ij,ij->i", X, X)
    labels = None
    for _ in range(int(max_iter)):
        dist = x2[:, None] - 2.0 * (X @ C.T) + np.einsum("ij,ij->i", C, C)[None, :]
        new = dist.argmin(1)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        count = np.bincount(labels, minlength=k)
        sums = np.stack([np.bincount(labels, weights=X[:, j], minlength=k) for j in range(d)], 1)
        full = count > 0
        C[full] = (sums[full] / count[full, None]).astype(np.float32)
        if not full.all():
            far = np.argsort(-dist[np.arange(len(X)), labels], kind="stable")[:int((~full).sum())]
            C[~full] = X[far]
    return C


def train_pq(X, m: int, nbits: int = 8, *, seed: int = 0, max_iter: int = 25) -> np.ndarray:
    """Codebook ``(m, 2**nbits, d / m)`` float16 from training descriptors ``X (n, d)``:
    per sub-space, :func:`lloyd` from ``2**nbits`` distinct training rows drawn at random
    (seeded by ``seed`` and the sub-space), faiss's initialization.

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
    # One BLAS thread: sub-spaces of a few dimensions are too small to share (a busy
    # 2-core machine made scikit-learn's threaded k-means 8x slower), and the codebook
    # is the same whatever the machine's core count.
    with threadpool_limits(limits=1):
        for j in range(m):
            sub = np.ascontiguousarray(X[:, j * dsub:(j + 1) * dsub])
            start = np.random.default_rng([seed, j]).choice(n, ks, replace=False)
            C[j] = lloyd(sub, sub[np.sort(start)], max_iter)
    return C.astype(np.float16)


def encode_pq(codebook, X) -> np.ndarray:
    """Codes ``(n, m)`` uint8 of descriptors ``X (n, d)`` under a codebook ``(m, ks, dsub)``."""
    cb = _core.landmarks.PqCodebook(np.asarray(codebook, np.float32))
    return np.asarray(cb.encode(np.asarray(X, np.float32)), np.uint8)
