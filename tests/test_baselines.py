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
    np.testing.assert_allclose(r.predict(Q), P[brute], atol=1e-6)
    # poses: 7 values per image at the storage dtype plus one float32 centre
    assert r.storage_bytes() == 600 * 32 * 4 + 600 * 7 * 4 + 12
    assert B.Retrieval().fit(X, P).storage_bytes() == 600 * 32 * 2 + 600 * 7 * 2 + 12


def test_float16_retrieval_uses_what_it_counts():
    """A float16 database is searched and answered with the float16-rounded values."""
    X, P = _data()
    P[:, 4:] += 50.0                                    # far from the origin: centring matters
    Q = X[:50] + 0.3 * np.random.default_rng(1).standard_normal((50, 32)).astype(np.float32)
    r = B.Retrieval().fit(X, P)
    Xn = (X / np.linalg.norm(X, axis=1, keepdims=True)).astype(np.float16).astype(np.float64)
    Qn = Q / np.linalg.norm(Q, axis=1, keepdims=True)
    brute = np.argmax(Qn @ Xn.T, axis=1)
    np.testing.assert_array_equal(r.neighbours(Q), brute)
    c = P[:, 4:].mean(0).astype(np.float32).astype(np.float64)
    t16 = c + (P[:, 4:] - c).astype(np.float16).astype(np.float64)
    np.testing.assert_allclose(r.predict(Q)[:, 4:], t16[brute], atol=1e-12)
    # the offsets keep float16's relative precision: error well under a millimetre here
    assert np.abs(r.predict(Q)[:, 4:] - P[brute, 4:]).max() < 2e-3
    q = r.predict(Q)[:, :4]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert (q[:, 0] >= 0).all() and np.abs(q - P[brute, :4]).max() < 2e-3


def test_interpolated_retrieval_against_scipy_weighted_chordal_mean():
    from scipy.spatial.transform import Rotation

    X, P = _data()
    Q = X[:30] + 0.5 * np.random.default_rng(2).standard_normal((30, 32)).astype(np.float32)
    k = 4
    r = B.InterpolatedRetrieval(k=k, dtype="float32").fit(X, P)
    Xn = X / np.linalg.norm(X, axis=1, keepdims=True)
    Qn = Q / np.linalg.norm(Q, axis=1, keepdims=True)
    out = r.predict(Q)
    for i in range(len(Q)):
        s = Qn[i] @ Xn.T
        order = np.argsort(-s)
        w = s[order[:k]] - s[order[k]]
        w = w / w.sum()
        Pk = r.poses_[order[:k]]
        np.testing.assert_allclose(out[i, 4:], w @ Pk[:, 4:], atol=1e-5)
        ref = Rotation.from_quat(Pk[:, [1, 2, 3, 0]]).mean(weights=w).as_quat()[[3, 0, 1, 2]]
        ref *= np.sign(ref[0])
        np.testing.assert_allclose(out[i, :4], ref, atol=1e-5)
    # k = 1 is top-1 retrieval; the database and storage are those of top-1
    one = B.InterpolatedRetrieval(k=1).fit(X, P)
    np.testing.assert_allclose(one.predict(Q), B.Retrieval().fit(X, P).predict(Q), atol=1e-12)
    assert one.storage_bytes() == B.Retrieval().fit(X, P).storage_bytes()
    assert B.InterpolatedRetrieval(k=3).name == "top-3 interpolated retrieval (fp16 db)"
    with pytest.raises(ValueError, match="k must be a positive integer"):
        B.InterpolatedRetrieval(k=0).fit(X, P)


def test_weighted_mean_rotation_matches_scipy():
    from scipy.spatial.transform import Rotation

    from sasse.pose import mean_rotation

    rng = np.random.default_rng(3)
    q = Rotation.from_rotvec(0.4 * rng.standard_normal((9, 3))).as_quat()[:, [3, 0, 1, 2]]
    q[::2] *= -1                                         # either sign of a rotation
    w = rng.uniform(0, 2, 9)
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).mean(weights=w).as_quat()[[3, 0, 1, 2]]
    np.testing.assert_allclose(mean_rotation(q, weights=w), ref * np.sign(ref[0]), atol=1e-10)
    with pytest.raises(ValueError, match="weights must be 9 finite non-negative"):
        mean_rotation(q, weights=-w)


def test_subsampled_retrieval_keeps_every_mth():
    X, P = _data()
    r = B.Retrieval(subsample=4).fit(X, P)
    assert len(r.poses_) == 150 and r.storage_bytes() == 150 * (32 * 2 + 14) + 12
    # A training descriptor finds itself when it is in the database.
    np.testing.assert_allclose(r.predict(X[::4]), P[::4], atol=2e-3)
    assert "every 4th" in r.name
    assert [B.Retrieval(subsample=m).name.rsplit(" ", 1)[1] for m in (2, 3, 11, 21, 112)] == \
        ["2nd", "3rd", "11th", "21st", "112th"]


def _normalized(q):
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q


def test_direct_ridge_matches_sklearn_then_normalizes():
    X, P = _data()
    ref = Ridge(alpha=0.1).fit(X.astype(float), P).predict(X[:20].astype(float))
    out = B.DirectRidge(clamp=False, dtype="float32").fit(X, P).predict(X[:20])
    np.testing.assert_allclose(out[:, :4], _normalized(ref[:, :4]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out[:, 4:], ref[:, 4:], rtol=1e-5, atol=1e-6)
    # weights + intercepts (33 x 7) and the 2 x 7 clamp bounds, float16
    assert B.DirectRidge().fit(X, P).storage_bytes() == (33 * 7 + 14) * 2
    assert B.DirectRidge(clamp=False).fit(X, P).storage_bytes() == 33 * 7 * 2


def test_direct_ridge_clamps_into_the_training_range_like_sasse():
    X, P = _data()
    Q = 50 * np.random.default_rng(4).standard_normal((40, 32)).astype(np.float32)   # far off
    ref = Ridge(alpha=0.1).fit(X.astype(float), P).predict(Q.astype(float))
    ref = np.clip(ref, P.min(0), P.max(0))
    out = B.DirectRidge(dtype="float32").fit(X, P).predict(Q)
    np.testing.assert_allclose(out[:, 4:], ref[:, 4:], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out[:, :4], _normalized(ref[:, :4]), rtol=1e-4, atol=1e-5)
    assert (out[:, 4:] >= P[:, 4:].min(0) - 1e-6).all() and (out[:, 4:] <= P[:, 4:].max(0) + 1e-6).all()
    unclamped = B.DirectRidge(clamp=False, dtype="float32").fit(X, P).predict(Q)
    assert np.abs(unclamped[:, 4:]).max() > 2.5            # it would leave the [-2, 2] box


def _bar_itzhack(M):
    """[w x y z] of the rotation maximizing trace(R^T M): top eigenvector of Bar-Itzhack's K."""
    K = np.array([
        [M[0, 0] - M[1, 1] - M[2, 2], M[1, 0] + M[0, 1], M[2, 0] + M[0, 2], M[2, 1] - M[1, 2]],
        [M[1, 0] + M[0, 1], M[1, 1] - M[0, 0] - M[2, 2], M[2, 1] + M[1, 2], M[0, 2] - M[2, 0]],
        [M[2, 0] + M[0, 2], M[2, 1] + M[1, 2], M[2, 2] - M[0, 0] - M[1, 1], M[1, 0] - M[0, 1]],
        [M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1], M[0, 0] + M[1, 1] + M[2, 2]]]) / 3
    w, v = np.linalg.eigh(K)
    x, y, z, qw = v[:, np.argmax(w)]
    return np.array([qw, x, y, z])


def test_direct_ridge_rotation_representations():
    from sasse.pose import mean_rotation, quat_to_rotmat

    X, P = _data()
    Q = X[:25] + 0.2 * np.random.default_rng(5).standard_normal((25, 32)).astype(np.float32)
    # matrix: ridge on the 9 entries + centre, clamp, nearest rotation: the rotation that
    # maximizes trace(R^T M), here by Bar-Itzhack's quaternion eigenproblem (no SVD)
    T = np.c_[quat_to_rotmat(P[:, :4]).reshape(-1, 9), P[:, 4:]]
    ref = np.clip(Ridge(alpha=0.1).fit(X.astype(float), T).predict(Q.astype(float)), T.min(0), T.max(0))
    out = B.DirectRidge(rotation="matrix", dtype="float32").fit(X, P).predict(Q)
    qref = np.array([_bar_itzhack(M) for M in ref[:, :9].reshape(-1, 3, 3)])
    np.testing.assert_allclose(out[:, :4], _normalized(qref), atol=1e-4)
    np.testing.assert_allclose(out[:, 4:], ref[:, 9:], rtol=1e-5, atol=1e-5)
    assert B.DirectRidge(rotation="matrix").fit(X, P).storage_bytes() == (33 * 12 + 24) * 2
    # hemisphere: quaternions signed towards the mean rotation before the regression
    m = mean_rotation(P[:, :4])
    qa = P[:, :4] * np.where(P[:, :4] @ m < 0, -1, 1)[:, None]
    Ta = np.c_[qa, P[:, 4:]]
    ref = np.clip(Ridge(alpha=0.1).fit(X.astype(float), Ta).predict(Q.astype(float)), Ta.min(0), Ta.max(0))
    out = B.DirectRidge(rotation="hemisphere", dtype="float32").fit(X, P).predict(Q)
    np.testing.assert_allclose(out[:, :4], _normalized(ref[:, :4]), rtol=1e-4, atol=1e-5)
    assert B.DirectRidge(rotation="matrix").name == "direct ridge (rotation matrix)"
    with pytest.raises(ValueError, match="rotation must be one of"):
        B.DirectRidge(rotation="euler").fit(X, P)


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
    # float16 codebooks, PCA matrix and mean, poses; the values used are the rounded ones
    expect = -(-700 * 4 * 6 // 8) + (4 * 64 * 4 + 16 * 48 + 48) * 2 + 700 * 14 + 12
    assert c.storage_bytes() == expect
    for a in (c.codebooks_, c.pca_components_, c.pca_mean_):
        np.testing.assert_array_equal(a, a.astype(np.float16).astype(np.float32))
    c32 = B.CompressedRetrieval(n_components=16, n_subquantizers=4, nbits=6, backend=backend,
                                dtype="float32").fit(X, P)
    assert c32.storage_bytes() == -(-700 * 4 * 6 // 8) + (4 * 64 * 4 + 16 * 48 + 48) * 4 + 700 * 28 + 12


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
