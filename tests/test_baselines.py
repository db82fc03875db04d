"""Peers of SASSE against independent references (brute force, scikit-learn, closed forms)."""
import numpy as np
import pytest
from sklearn.linear_model import Ridge

from sasse import baselines as B
from sasse.evaluation import summarize


def _data(n=600, d=32, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, d)).astype(np.float32)
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    P = np.c_[q, rng.uniform(-2, 2, (n, 3))]
    return X, P


def test_retrieval_is_brute_force_cosine_nearest():
    X, P = _data()
    Q = X[:50] + 0.3 * np.random.default_rng(1).standard_normal((50, 32)).astype(np.float32)
    r = B.Retrieval(dtype="float32").fit(X, P)
    Xn = X / np.linalg.norm(X, axis=1, keepdims=True)
    Qn = Q / np.linalg.norm(Q, axis=1, keepdims=True)
    brute = [int(np.argmax([Qn[i] @ Xn[j] for j in range(len(X))])) for i in range(len(Q))]
    assert r.neighbours(Q).tolist() == brute
    np.testing.assert_allclose(r.predict(Q), P[brute], atol=1e-12)
    assert r.storage_bytes() == 600 * 32 * 4 + 600 * 28
    assert B.Retrieval().fit(X, P).storage_bytes() == 600 * 32 * 2 + 600 * 28


def test_subsampled_retrieval_keeps_every_mth():
    X, P = _data()
    r = B.Retrieval(subsample=4).fit(X, P)
    assert len(r.poses_) == 150 and r.storage_bytes() == 150 * (32 * 2 + 28)
    # A training descriptor finds itself when it is in the database.
    np.testing.assert_allclose(r.predict(X[::4]), P[::4], atol=1e-12)
    assert "every 4th" in r.name
    assert [B.Retrieval(subsample=m).name.rsplit(" ", 1)[1] for m in (2, 3, 11, 21, 112)] == \
        ["2nd", "3rd", "11th", "21st", "112th"]


def test_direct_ridge_matches_sklearn_then_normalizes():
    X, P = _data()
    ref = Ridge(alpha=0.1).fit(X.astype(float), P).predict(X[:20].astype(float))
    out = B.DirectRidge().fit(X, P).predict(X[:20])
    n = np.linalg.norm(ref[:, :4], axis=1, keepdims=True)
    q = ref[:, :4] / n
    q[q[:, 0] < 0] *= -1
    np.testing.assert_allclose(out[:, :4], q, atol=1e-9)
    np.testing.assert_allclose(out[:, 4:], ref[:, 4:], atol=1e-9)
    assert B.DirectRidge().fit(X, P).storage_bytes() == 33 * 7 * 2


def test_mean_and_random_pose():
    X, P = _data()
    m = B.MeanPose().fit(X, P).predict(X[:3])
    np.testing.assert_allclose(m[:, 4:], np.tile(P[:, 4:].mean(0), (3, 1)))
    R = B.RandomPose(random_state=0).fit(X, P).predict(X)
    np.testing.assert_allclose(np.linalg.norm(R[:, :4], axis=1), 1.0)
    assert (R[:, 4:] >= P[:, 4:].min(0)).all() and (R[:, 4:] <= P[:, 4:].max(0)).all()
    # Chance level: median rotation error of uniform rotations is about 126 degrees.
    assert 110 < summarize(R, P)["median_r_deg"] < 140


@pytest.mark.parametrize("backend", ["numpy", pytest.param("faiss", marks=pytest.mark.skipif(
    not B.faiss_available(), reason="faiss-cpu is not installed (pip install 'sasse[bench]')"))])
def test_compressed_retrieval_adc_matches_brute_force(backend):
    X, P = _data(n=700, d=48)
    c = B.CompressedRetrieval(n_components=16, n_subquantizers=4, nbits=6, backend=backend).fit(X, P)
    assert c.codes_.shape == (700, 4) and c.codes_.max() < 64
    # Independent reference: reconstruct every database vector from its codes and take the
    # Euclidean nearest neighbour of the PCA-projected queries.
    Q = X[:40] / np.linalg.norm(X[:40], axis=1, keepdims=True)
    Yq = (Q - c.pca_mean_) @ c.pca_components_.T
    recon = np.concatenate([c.codebooks_[j][c.codes_[:, j]] for j in range(4)], axis=1)
    d2 = ((Yq[:, None, :] - recon[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(c.neighbours(X[:40]), np.argmin(d2, axis=1))
    # Codes are the nearest centroids of the projected database (what PQ means).
    Xn = X / np.linalg.norm(X, axis=1, keepdims=True)
    Y = (Xn - c.pca_mean_) @ c.pca_components_.T
    for j in range(4):
        sub = Y[:, 4 * j:4 * j + 4]
        near = np.argmin(((sub[:, None] - c.codebooks_[j][None]) ** 2).sum(-1), axis=1)
        assert np.mean(near == c.codes_[:, j]) > 0.98
    expect = -(-700 * 4 * 6 // 8) + 4 * 64 * 4 * 4 + 16 * 48 * 4 + 48 * 4 + 700 * 28
    assert c.storage_bytes() == expect


def test_bad_input_errors():
    X, P = _data(n=100)
    with pytest.raises(ValueError, match="X has 100 rows but poses has 99"):
        B.Retrieval().fit(X, P[:99])
    with pytest.raises(ValueError, match="non-empty 2-D"):
        B.DirectRidge().fit(X[0], P)
    with pytest.raises(ValueError, match="NaN"):
        B.Retrieval().fit(np.full((100, 32), np.nan), P)
    with pytest.raises(ValueError, match=r"queries must have shape \(m, 32\), got \(3, 5\)"):
        B.Retrieval().fit(X, P).predict(np.zeros((3, 5)))
    with pytest.raises(RuntimeError, match="not fitted"):
        B.DirectRidge().predict(X)
    with pytest.raises(ValueError, match="subsample must be a positive integer"):
        B.Retrieval(subsample=0).fit(X, P)
    with pytest.raises(ValueError, match="multiple of n_subquantizers"):
        B.CompressedRetrieval(n_components=10, n_subquantizers=4, backend="numpy").fit(X, P)
    with pytest.raises(ValueError, match="fewer than the 2\\*\\*nbits"):
        B.CompressedRetrieval(n_components=8, n_subquantizers=4, nbits=8, backend="numpy").fit(X, P)
    with pytest.raises(ValueError, match="backend must be"):
        B.CompressedRetrieval(n_components=8, n_subquantizers=4, nbits=4, backend="gpu").fit(X, P)
