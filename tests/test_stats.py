import numpy as np
import pytest
from sklearn.linear_model import Ridge

from sasse.stats import PartStats, ridge_from_stats


def test_chunked_statistics_equal_one_shot(rng):
    X = rng.standard_normal((1000, 20)) * 3 + 7
    Y = np.sign(rng.standard_normal((1000, 9)))
    one = PartStats.from_chunk(X, Y)
    chunked = PartStats(20, 9)
    bounds = [0, 1, 8, 308, 309, 959, 1000]
    for a, b in zip(bounds[:-1], bounds[1:]):
        chunked.update(X[a:b], Y[a:b])
    assert chunked.n == one.n
    for name in ("mean_x", "mean_y", "Sxx", "Sxy", "Syy"):
        np.testing.assert_allclose(getattr(chunked, name), getattr(one, name), rtol=1e-11, atol=1e-9)
    Xc, Yc = X - X.mean(0), Y - Y.mean(0)
    np.testing.assert_allclose(one.Sxx, Xc.T @ Xc, rtol=1e-12)
    np.testing.assert_allclose(one.Sxy, Xc.T @ Yc, rtol=1e-12, atol=1e-9)


def test_merge_of_independent_parts(rng):
    X = rng.standard_normal((500, 6))
    Y = rng.standard_normal((500, 4))
    a = PartStats.from_chunk(X[:123], Y[:123])
    b = PartStats.from_chunk(X[123:], Y[123:])
    m = PartStats(6, 4).merge(a).merge(b)
    one = PartStats.from_chunk(X, Y)
    np.testing.assert_allclose(m.Syy, one.Syy, rtol=1e-12)
    np.testing.assert_allclose(m.mean_x, one.mean_x, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("alpha", [0.1, 3.0])
def test_ridge_matches_sklearn_with_unpenalized_intercept(rng, alpha):
    X = rng.standard_normal((400, 30)) + 2.0
    Y = np.sign(X[:, :5] @ rng.standard_normal((5, 12)) + 0.3 * rng.standard_normal((400, 12)))
    cols = np.array([0, 3, 4, 8, 11])
    st = PartStats.from_chunk(X, Y)
    W, c = ridge_from_stats(st, cols, alpha)
    ref = Ridge(alpha=alpha, fit_intercept=True, solver="cholesky").fit(X, Y[:, cols])
    np.testing.assert_allclose(W, ref.coef_.T, rtol=1e-8, atol=1e-10)
    # our c predicts the centred labels; sklearn's intercept predicts the raw ones
    np.testing.assert_allclose(c + st.mean_y[cols], ref.intercept_, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(X @ W + c + st.mean_y[cols], ref.predict(X), atol=1e-8)
