"""Column-subset selection against brute force and direct numpy residuals."""
import itertools

import numpy as np
import pytest

from sasse import embedding


def _centred_gram(Y):
    Yc = Y - Y.mean(axis=0)
    return Yc, Yc.T @ Yc


def _direct_objective(Yc, cols):
    A = Yc[:, cols]
    return np.linalg.norm(Yc - A @ np.linalg.pinv(A) @ Yc)


def _pose_like_bits(rng, n, L):
    # Correlated +-1 columns: thresholds of a few smooth latent variables, like the
    # exponent/mantissa bits of a handful of pose components.
    z = rng.standard_normal((n, 3))
    cols = []
    for j in range(L):
        w = rng.standard_normal(3)
        cols.append(np.sign(np.sin(z @ w * (1 + j % 4)) + 0.1 * rng.standard_normal(n)))
    return np.array(cols).T


def test_gram_objective_equals_direct_residual(rng):
    Y = _pose_like_bits(rng, 300, 16)
    Yc, G = _centred_gram(Y)
    for cols in ([0, 3, 7], [1, 2, 5, 8, 13], list(range(16))):
        # From the Gram matrix the residual is sqrt(tr G - explained): a residual near 0
        # keeps only about half the digits of ||Yc||_F, hence the absolute tolerance.
        scale = np.linalg.norm(Yc)
        assert embedding.subset_objective(G, cols) == pytest.approx(_direct_objective(Yc, cols), rel=1e-8, abs=1e-7 * scale)
    Z = embedding.projection(G, [2, 4, 9])
    np.testing.assert_allclose(Z, np.linalg.pinv(Yc[:, [2, 4, 9]]) @ Yc, atol=1e-10)


@pytest.mark.parametrize("method", ["leverage", "qr"])
@pytest.mark.parametrize("L,r,seed", [(12, 3, 0), (16, 5, 1), (20, 3, 2), (18, 5, 3)])
@pytest.mark.slow
def test_selection_close_to_brute_force_optimum(method, L, r, seed):
    rng = np.random.default_rng(seed)
    Y = _pose_like_bits(rng, 400, L)
    _, G = _centred_gram(Y)
    best = min(embedding.subset_objective(G, c) for c in itertools.combinations(range(L), r))
    cols, obj = embedding.select_columns(G, r, method, random_state=seed)
    assert len(cols) == r
    ratio = obj / best
    # Measured on these four cases (2026-12-13): leverage 1.002-1.009, qr 1.010-1.019
    # times the optimum.  The bound leaves room for BLAS differences, not for a regression.
    assert ratio <= 1.05, f"{method}: objective {obj:.4f} vs optimum {best:.4f} (ratio {ratio:.3f})"


def test_constant_columns_are_never_selected_and_r_above_rank_is_safe(rng):
    Y = _pose_like_bits(rng, 200, 10)
    Y = np.concatenate([np.ones((200, 3)), Y, -np.ones((200, 2)), Y[:, :2]], axis=1)  # 17 cols, rank 10
    Yc, G = _centred_gram(Y)
    assert embedding.numerical_rank(G) == 10
    for method in ("leverage", "qr"):
        cols, obj = embedding.select_columns(G, 50, method, random_state=0)
        assert len(cols) == 10
        assert not set(cols.tolist()) & {0, 1, 2, 13, 14}
        # Exactly 0 in exact arithmetic; relative to ||Yc||_F (about 45 here), since the
        # rounding of the Gram's Cholesky grows with it (1.8e-6 absolute on numpy 2.4 /
        # scipy 1.17, 4e-8 relative).  A wrong selection leaves a residual of order 1.
        assert obj <= 1e-6 * np.linalg.norm(Yc)


def test_all_constant_labels_keep_one_zero_column():
    _, G = _centred_gram(np.ones((50, 8)))
    cols, obj = embedding.select_columns(G, 5, "leverage", random_state=0)
    assert len(cols) == 1 and obj == 0.0
    np.testing.assert_array_equal(embedding.projection(G, cols), 0.0)


def test_leverage_is_seeded(rng):
    _, G = _centred_gram(_pose_like_bits(rng, 300, 20))
    a = embedding.select_columns(G, 6, "leverage", random_state=7)[0]
    b = embedding.select_columns(G, 6, "leverage", random_state=7)[0]
    np.testing.assert_array_equal(a, b)


def test_unknown_selection_is_an_error():
    with pytest.raises(ValueError, match="selection must be one of"):
        embedding.select_columns(np.eye(3), 2, "greedy")
