"""Landmark matching: PQ encode / ADC 2-NN search against brute-force
numpy, PQ training against faiss' product quantizer, visibility against a numpy
projection, and the query API on synthetic scenes with a known pose."""
import cv2
import numpy as np
import pytest

from sasse._core import landmarks as lmk
from sasse._core import pose as ap
from sasse.landmarks.pq import encode_pq, train_pq
from sasse.pose import quat_to_rotmat

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
W, H = 640, 480


def adc_numpy(C, codes, Q):
    """Brute-force asymmetric distances (q, n): sum_j ||Q_j - C[j, codes[:, j]]||^2."""
    m, ks, dsub = C.shape
    C = C.astype(np.float64)
    D = np.zeros((len(Q), len(codes)))
    for j in range(m):
        q = Q[:, j * dsub:(j + 1) * dsub].astype(np.float64)
        D += ((q[:, None, :] - C[j][codes[:, j]][None, :, :]) ** 2).sum(-1)
    return D


def test_encode_matches_numpy_nearest_centroid():
    rng = np.random.default_rng(0)
    C = rng.normal(size=(4, 16, 8)).astype(np.float32)
    X = rng.normal(size=(200, 32)).astype(np.float32)
    codes = encode_pq(C, X)
    ref = np.stack([((X[:, None, j * 8:(j + 1) * 8] - C[j][None]) ** 2).sum(-1).argmin(1)
                    for j in range(4)], 1)
    np.testing.assert_array_equal(codes, ref)
    assert codes.dtype == np.uint8 and codes.shape == (200, 4)


@pytest.mark.parametrize("restricted", [False, True])
def test_adc_2nn_matches_brute_force(restricted):
    rng = np.random.default_rng(1)
    C = rng.normal(size=(8, 32, 4)).astype(np.float32)
    codes = rng.integers(0, 32, size=(500, 8)).astype(np.uint8)
    Q = rng.normal(size=(60, 32)).astype(np.float32)
    cand = np.sort(rng.choice(500, size=120, replace=False)) if restricted else None
    idx, d2 = lmk.pq_search_2nn(lmk.PqCodebook(C), codes, Q, cand)
    D = adc_numpy(C, codes, Q)
    pool = cand if restricted else np.arange(500)
    order = np.argsort(D[:, pool], axis=1, kind="stable")[:, :2]
    np.testing.assert_array_equal(idx, pool[order])
    np.testing.assert_allclose(d2, np.take_along_axis(D[:, pool], order, 1), rtol=1e-5)



def _distinct_second_reference(D, pool, P, sep, K=8):
    """Brute force: rank the pool by (distance, index); the second is the first of the K
    nearest farther than sep from the first, else the K-th (when there are K), else none."""
    idx = np.full((len(D), 2), -1)
    d2 = np.full((len(D), 2), np.inf, np.float32)
    for q in range(len(D)):
        order = pool[np.lexsort((pool, D[q, pool]))][:K]
        idx[q, 0], d2[q, 0] = order[0], D[q, order[0]]
        far = [j for j in order[1:] if np.linalg.norm(P[j] - P[order[0]]) > sep]
        pick = far[0] if far else (order[-1] if len(order) == K else None)
        if pick is not None:
            idx[q, 1], d2[q, 1] = pick, D[q, pick]
    return idx, d2


@pytest.mark.parametrize("restricted", [False, True])
@pytest.mark.parametrize("sep", [0.05, 0.3, 100.0])
def test_adc_2nn_with_separation_matches_brute_force(restricted, sep):
    """The ratio test's second neighbour at least `sep` from the first: near-duplicate
    landmarks (clusters of 4 within 2 cm, with almost the same codes) do not count."""
    rng = np.random.default_rng(4)
    C = rng.normal(size=(8, 32, 4)).astype(np.float32)
    base = rng.integers(0, 32, size=(125, 8))
    codes = np.repeat(base, 4, axis=0)
    flip = rng.random(codes.shape) < 0.1
    codes[flip] = rng.integers(0, 32, size=int(flip.sum()))
    codes = codes.astype(np.uint8)
    P = (np.repeat(rng.uniform(-3, 3, size=(125, 3)), 4, axis=0)
         + rng.uniform(-0.01, 0.01, size=(500, 3))).astype(np.float32)
    Q = rng.normal(size=(40, 32)).astype(np.float32)
    cand = np.sort(rng.choice(500, size=200, replace=False)) if restricted else None
    pool = cand if restricted else np.arange(500)
    idx, d2 = lmk.pq_search_2nn(lmk.PqCodebook(C), codes, Q, cand, positions=P, separation=sep)
    ref_idx, ref_d2 = _distinct_second_reference(adc_numpy(C, codes, Q), pool, P.astype(float), sep)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_allclose(d2, ref_d2, rtol=1e-5)
    if sep == 0.05:         # the plain 2-NN's second is often a twin within 2 cm: here never
        plain, _ = lmk.pq_search_2nn(lmk.PqCodebook(C), codes, Q, cand)
        twin = np.linalg.norm(P[plain[:, 1]] - P[plain[:, 0]], axis=1) < 0.05
        assert twin.any()
        assert (np.linalg.norm(P[idx[:, 1]] - P[idx[:, 0]], axis=1) > 0.05).all()
    if sep == 100.0:        # nothing is 100 m away: the 8th nearest stands in
        assert (idx[:, 1] >= 0).all()


def test_adc_separation_counts_a_repeated_candidate_once():
    rng = np.random.default_rng(10)
    C = rng.normal(size=(2, 4, 2)).astype(np.float32)
    codes = rng.integers(0, 4, size=(6, 2)).astype(np.uint8)
    P = rng.uniform(-5, 5, size=(6, 3)).astype(np.float32)
    idx, _ = lmk.pq_search_2nn(lmk.PqCodebook(C), codes, rng.normal(size=(4, 4)), np.array([3] * 9 + [1]),
                               positions=P, separation=0.01)
    assert (idx[:, 0] != idx[:, 1]).all() and set(idx.ravel()) <= {1, 3}


def test_localize_keeps_an_unambiguous_match_and_passes_separation_through():
    """Landmarks in twins 1 cm apart with near-equal codes: the plain second neighbour
    (separation 0, the default) is the twin and vetoes almost every match; at a
    separation of 5 cm the twins do not count.  With every landmark at one point there is no second
    neighbour at all and the match is kept (fewer than 8 candidates)."""
    rng = np.random.default_rng(11)
    P, D, C, codes = synthetic_map(rng, n=1500)
    P2 = np.repeat(P, 2, axis=0) + np.tile([[0, 0, 0], [0.01, 0, 0]], (len(P), 1))
    lm = lmk.LandmarkMap(P2, np.repeat(codes, 2, axis=0), lmk.PqCodebook(C))
    R, t = look_at(rng, np.array([0.0, 0.0, 1.5]), np.array([3.0, 0.5, 1.5]))
    kp, desc, vis = query(rng, P, D, R, t)
    prior = ap.to_pose(R, t)
    plain = lm.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(restrict_to_prior=False, separation=0.0))
    distinct = lm.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(restrict_to_prior=False, separation=0.05))
    assert plain.num_matches < 0.1 * vis.sum() and not plain.refined
    assert distinct.num_matches >= 0.8 * vis.sum() and distinct.refined
    one = lmk.LandmarkMap(np.zeros((5, 3)), codes[:5], lmk.PqCodebook(C))
    r = one.localize(kp[:20], desc[:20], K, prior, lmk.LandmarkQueryOptions(
        restrict_to_prior=False, min_inliers=4, separation=0.05))
    assert r.num_matches == 20


def test_adc_separation_with_few_candidates_all_close():
    """Fewer than 8 candidates, all within the separation: no second neighbour."""
    rng = np.random.default_rng(5)
    C = rng.normal(size=(2, 4, 2)).astype(np.float32)
    codes = rng.integers(0, 4, size=(6, 2)).astype(np.uint8)
    P = np.zeros((6, 3), np.float32)
    idx, d2 = lmk.pq_search_2nn(lmk.PqCodebook(C), codes, rng.normal(size=(3, 4)), np.array([0, 2, 4]),
                                positions=P, separation=0.1)
    assert np.isin(idx[:, 0], [0, 2, 4]).all() and (idx[:, 1] == -1).all() and np.isinf(d2[:, 1]).all()


@pytest.mark.parametrize("kw,match", [
    (dict(separation=0.1), r"separation > 0 needs the positions \(n, 3\) of the 5 landmarks, got none"),
    (dict(separation=0.1, positions=np.zeros((4, 3))), r"positions must have one row per landmark \(n = 5\), got 4 rows"),
    (dict(positions=np.zeros((4, 3))), r"positions must have one row per landmark \(n = 5\), got 4 rows"),
    (dict(separation=0.1, positions=np.full((5, 3), np.nan)), r"PQ search: positions must be finite"),
    (dict(separation=0.1, positions=np.array([[0, 0, 0]] * 4 + [[np.inf, 0, 0]])), r"positions must be finite"),
    (dict(separation=-1.0, positions=np.zeros((5, 3))), r"separation must be finite and >= 0, got -1$"),
    (dict(separation=-1e-9, positions=np.zeros((5, 3))), r"separation must be finite and >= 0, got -1e-09$"),
    (dict(separation=float("nan"), positions=np.zeros((5, 3))), r"separation must be finite and >= 0"),
])
def test_adc_separation_bad_arguments(kw, match):
    rng = np.random.default_rng(6)
    C = rng.normal(size=(2, 4, 2)).astype(np.float32)
    codes = rng.integers(0, 4, size=(5, 2)).astype(np.uint8)
    with pytest.raises(ValueError, match=match):
        lmk.pq_search_2nn(lmk.PqCodebook(C), codes, rng.normal(size=(3, 4)), **kw)


def test_adc_with_one_candidate_reports_no_second_neighbour():
    rng = np.random.default_rng(2)
    C = rng.normal(size=(2, 4, 2)).astype(np.float32)
    codes = rng.integers(0, 4, size=(5, 2)).astype(np.uint8)
    idx, d2 = lmk.pq_search_2nn(lmk.PqCodebook(C), codes, rng.normal(size=(3, 4)), np.array([3]))
    assert (idx[:, 0] == 3).all() and (idx[:, 1] == -1).all() and np.isinf(d2[:, 1]).all()


def test_train_pq_distortion_close_to_faiss():
    faiss = pytest.importorskip("faiss")
    rng = np.random.default_rng(3)
    # Clustered data, so that k-means has structure to find.
    centres = rng.normal(size=(40, 32)).astype(np.float32)
    X = (centres[rng.integers(0, 40, 3000)] + 0.3 * rng.normal(size=(3000, 32))).astype(np.float32)
    C = train_pq(X, 8, 4, seed=0)
    assert C.dtype == np.float16 and C.shape == (8, 16, 4)
    codes = encode_pq(C, X)
    rec = np.concatenate([C[j].astype(np.float32)[codes[:, j]] for j in range(8)], 1)
    ours = float(((X - rec) ** 2).sum(1).mean())
    pq = faiss.ProductQuantizer(32, 8, 4)
    pq.train(X)
    ref = float(((X - pq.decode(pq.compute_codes(X))) ** 2).sum(1).mean())
    assert ours < 1.05 * ref
    assert ours < 0.5 * float(((X - X.mean(0)) ** 2).sum(1).mean())


def test_lloyd_is_scikit_learns_lloyd_from_the_same_start():
    from sklearn.cluster import KMeans

    from sasse.landmarks.pq import lloyd

    rng = np.random.default_rng(5)
    centres = rng.normal(size=(12, 4))
    X = (centres[rng.integers(0, 12, 2000)] + 0.2 * rng.normal(size=(2000, 4))).astype(np.float32)
    C0 = X[rng.choice(2000, 16, replace=False)]
    ours = lloyd(X, C0, max_iter=300)
    ref = KMeans(16, init=C0, n_init=1, max_iter=300, tol=0, algorithm="lloyd").fit(X).cluster_centers_
    np.testing.assert_allclose(ours, ref, atol=1e-4)
    # one iteration: the means of the rows nearest each start, by brute force
    one = lloyd(X, C0, max_iter=1)
    near = ((X[:, None, :] - C0[None]) ** 2).sum(2).argmin(1)
    np.testing.assert_allclose(one, np.stack([X[near == c].mean(0) for c in range(16)]), atol=1e-5)


def test_lloyd_moves_an_empty_centroid_to_the_farthest_row():
    from sasse.landmarks.pq import lloyd

    X = np.array([[0.0, 0.0], [0.1, 0.0], [5.0, 5.0], [9.0, 0.0]], np.float32)
    # two identical starts: the second owns no row and moves to the row farthest from its centroid
    # (ties go to the first); (9, 0) is the row farthest (sqrt 41) from the start it was nearest
    C = lloyd(X, X[[0, 0, 2]], max_iter=1)
    np.testing.assert_allclose(C, [[0.05, 0.0], [9.0, 0.0], [7.0, 2.5]], rtol=1e-6)


def test_train_pq_rejects_bad_input():
    X = np.zeros((100, 30), np.float32)
    with pytest.raises(ValueError, match=r"m must be a positive divisor of d = 30, got 4"):
        train_pq(X, 4)
    with pytest.raises(ValueError, match=r"nbits must be an integer in \[1, 8\], got 9"):
        train_pq(X, 5, 9)
    with pytest.raises(ValueError, match=r"at least 2\*\*nbits = 256 rows, got 100"):
        train_pq(X, 5, 8)
    with pytest.raises(ValueError, match=r"X must have shape \(n, d\)"):
        train_pq(X[0], 5, 2)


def test_codebook_and_map_reject_bad_shapes():
    C = np.zeros((2, 4, 3), np.float32)
    with pytest.raises(ValueError, match=r"centroids must have shape \(m, ks, dsub\), got \(8, 3\)"):
        lmk.PqCodebook(C.reshape(8, 3))
    with pytest.raises(ValueError, match=r"ks must be in \[1, 256\], got 300"):
        lmk.PqCodebook(np.zeros((1, 300, 2)))
    cb = lmk.PqCodebook(C)
    with pytest.raises(ValueError, match=r"descriptors must have shape \(n, 6\), got \(5, 5\)"):
        cb.encode(np.zeros((5, 5)))
    with pytest.raises(ValueError, match=r"codes must be a uint8 array"):
        lmk.LandmarkMap(np.zeros((3, 3)), np.zeros((3, 2), np.int64), cb)
    with pytest.raises(ValueError, match=r"same n, got 3 and 2"):
        lmk.LandmarkMap(np.zeros((3, 3)), np.zeros((2, 2), np.uint8), cb)
    with pytest.raises(ValueError, match=r"code 7 at flat index 1 >= ks = 4"):
        lmk.LandmarkMap(np.zeros((1, 3)), np.array([[0, 7]], np.uint8), cb)
    with pytest.raises(ValueError, match=r"candidate 9 out of range \[0, 3\)"):
        lmk.pq_search_2nn(cb, np.zeros((3, 2), np.uint8), np.zeros((1, 6)), np.array([9]))


def look_at(rng, centre, target):
    """World-to-camera (R, t) of a camera at `centre` looking at `target` (y down)."""
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, 0.0, -1.0]) + 0.1 * rng.normal(size=3), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ centre


def synthetic_map(rng, n=3000, d=32, m=8, nbits=6):
    """Landmarks on the walls of a 6 x 6 x 3 m room with distinctive descriptors."""
    P = rng.uniform([-3, -3, 0], [3, 3, 3], size=(n, 3))
    wall = rng.integers(0, 4, n)
    P[wall == 0, 0], P[wall == 1, 0], P[wall == 2, 1], P[wall == 3, 1] = -3, 3, -3, 3
    D = rng.normal(size=(n, d)).astype(np.float32)
    C = train_pq(D, m, nbits, seed=0)
    return P, D, C, encode_pq(C, D)


def query(rng, P, D, R, t, *, noise=0.5, desc_noise=0.1, extra=100):
    Xc = P @ R.T + t
    uv = np.column_stack([K[0, 0] * Xc[:, 0] / Xc[:, 2] + K[0, 2], K[1, 1] * Xc[:, 1] / Xc[:, 2] + K[1, 2]])
    vis = (Xc[:, 2] > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    kp = uv[vis] + noise * rng.normal(size=(int(vis.sum()), 2))
    desc = D[vis] + desc_noise * rng.normal(size=D[vis].shape).astype(np.float32)
    kp = np.vstack([kp, rng.uniform([0, 0], [W, H], size=(extra, 2))])
    desc = np.vstack([desc, rng.normal(size=(extra, D.shape[1])).astype(np.float32)])
    return kp, desc, vis


def wall_query(rng):
    """The synthetic map, a camera at 1.5 m looking at a wall, its true pose and its
    query (keypoints, descriptors, which landmarks it sees)."""
    P, D, C, codes = synthetic_map(rng)
    lm = lmk.LandmarkMap(P, codes, lmk.PqCodebook(C))
    R, t = look_at(rng, np.array([0.0, 0.0, 1.5]), np.array([3.0, 0.5, 1.5]))
    kp, desc, vis = query(rng, P, D, R, t)
    return lm, P, R, t, ap.to_pose(R, t), kp, desc, vis


def perturb(rng, pose, metres, degrees):
    R_wc = quat_to_rotmat(pose[:4])
    axis = rng.normal(size=3)
    axis *= np.radians(degrees) / np.linalg.norm(axis)
    R2 = cv2.Rodrigues(axis)[0] @ R_wc
    d = rng.normal(size=3)
    return ap.to_pose(R2.T, -R2.T @ (pose[4:] + metres * d / np.linalg.norm(d)))


def test_visible_matches_numpy_projection():
    rng = np.random.default_rng(4)
    P, D, C, codes = synthetic_map(rng, n=800)
    lm = lmk.LandmarkMap(P, codes, lmk.PqCodebook(C))
    R, t = look_at(rng, np.array([0.5, -0.5, 1.5]), np.array([3.0, 1.0, 1.2]))
    Xc = P.astype(np.float32).astype(np.float64) @ R.T + t
    u = K[0, 0] * Xc[:, 0] / Xc[:, 2] + K[0, 2]
    v = K[1, 1] * Xc[:, 1] / Xc[:, 2] + K[1, 2]
    ref = np.flatnonzero((Xc[:, 2] > 0) & (Xc[:, 2] <= 4.0) & (u >= -0.25 * W) & (u <= 1.25 * W)
                         & (v >= -0.25 * H) & (v <= 1.25 * H))
    got = lm.visible(ap.to_pose(R, t), K, W, H, margin=0.25, max_depth=4.0)
    # float32 landmark arithmetic in C++: only points within rounding of a border may differ.
    assert len(np.setxor1d(got, ref)) <= 2 and len(ref) > 50


@pytest.mark.parametrize("restrict", [True, False])
def test_localize_refines_a_decimetre_prior_to_centimetres(restrict):
    rng = np.random.default_rng(5)
    lm, P, R, t, truth, kp, desc, vis = wall_query(rng)
    prior = perturb(rng, truth, 0.3, 5.0)
    r = lm.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(
        restrict_to_prior=restrict, image_width=W, image_height=H, visibility_margin=0.3, ratio=0.8))
    assert r.refined
    assert np.linalg.norm(r.pose[4:] - truth[4:]) < 0.01
    R_est = ap.from_pose(r.pose)[0]
    assert np.degrees(np.linalg.norm(cv2.Rodrigues(R_est.T @ R)[0])) < 0.1
    assert r.num_inliers >= 0.8 * vis.sum()
    assert r.num_matches >= r.num_inliers
    assert r.num_candidates == (len(lm.visible(prior, K, W, H, 0.3)) if restrict else len(P))
    assert 0.5 < r.confidence < 1


def test_localize_falls_back_to_the_prior_when_nothing_matches():
    rng = np.random.default_rng(6)
    P, D, C, codes = synthetic_map(rng, n=500)
    lm = lmk.LandmarkMap(P, codes, lmk.PqCodebook(C))
    prior = np.array([1.0, 0, 0, 0, 0, 0, 1.5])
    kp = rng.uniform([0, 0], [W, H], size=(200, 2))
    desc = rng.normal(size=(200, 32)).astype(np.float32)
    r = lm.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(restrict_to_prior=False, ratio=0.6))
    assert not r.refined and r.confidence == 0.0
    np.testing.assert_array_equal(r.pose, prior)


def test_localize_rejects_bad_input():
    rng = np.random.default_rng(7)
    P, D, C, codes = synthetic_map(rng, n=300)
    lm = lmk.LandmarkMap(P, codes, lmk.PqCodebook(C))
    prior = np.array([1.0, 0, 0, 0, 0, 0, 0])
    kp, desc = np.zeros((5, 2)), np.zeros((5, 32))
    with pytest.raises(ValueError, match=r"needs image_width and image_height > 0"):
        lm.localize(kp, desc, K, prior)
    with pytest.raises(ValueError, match=r"descriptors must have d = 32 columns, got 16"):
        lm.localize(kp, np.zeros((5, 16)), K, prior, lmk.LandmarkQueryOptions(restrict_to_prior=False))
    with pytest.raises(ValueError, match=r"same q, got 5 and 4"):
        lm.localize(kp, desc[:4], K, prior, lmk.LandmarkQueryOptions(restrict_to_prior=False))
    with pytest.raises(ValueError, match=r"prior must have shape \(7,\)"):
        lm.localize(kp, desc, K, prior[:6], lmk.LandmarkQueryOptions(restrict_to_prior=False))
    with pytest.raises(ValueError, match=r"ratio must be in \(0, 1\]"):
        lm.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(restrict_to_prior=False, ratio=1.5))
    with pytest.raises(ValueError, match=r"min_inliers must be >= 4"):
        lm.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(restrict_to_prior=False, min_inliers=3))
    with pytest.raises(ValueError, match=r"separation must be finite and >= 0 metres, got -0.5"):
        lm.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(restrict_to_prior=False, separation=-0.5))
    with pytest.raises(ValueError, match=r"separation must be finite and >= 0 metres"):
        lm.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(restrict_to_prior=False, separation=float("inf")))


@pytest.mark.parametrize("retry", [True, False])
def test_a_prior_off_by_more_than_the_margin_retries_all_landmarks(retry):
    """The prior looks the other way: no true landmark is visible from it, the
    restricted query falls back, and retry_all (the default) matches all landmarks."""
    rng = np.random.default_rng(8)
    lm, P, R, t, truth, kp, desc, vis = wall_query(rng)
    Rb, tb = look_at(rng, np.array([0.0, 0.0, 1.5]), np.array([-3.0, -0.5, 1.5]))
    prior = ap.to_pose(Rb, tb)
    restricted = lm.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(
        image_width=W, image_height=H, visibility_margin=0.1, retry_all=False))
    assert not restricted.refined and not restricted.retried_all
    kw = {} if retry else dict(retry_all=False)
    r = lm.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(
        image_width=W, image_height=H, visibility_margin=0.1, **kw))
    assert r.retried_all is retry and r.refined is retry
    if retry:
        assert np.linalg.norm(r.pose[4:] - truth[4:]) < 0.01
        assert r.num_candidates == len(P)
        assert r.seconds_matching > restricted.seconds_matching * 0.5
    else:
        np.testing.assert_array_equal(r.pose, prior)


@pytest.mark.parametrize("sep", [0.0, 0.05, 100.0])
def test_uncompressed_peer_applies_the_same_ratio_test(sep):
    """The uncompressed peer of ``sasse experiment refine`` (exact OpenCV k-NN) keeps the
    pairs that the C++ rule keeps (brute-force reference above), separation included."""
    from sasse.experiments.refine import _distinct_pairs

    rng = np.random.default_rng(9)
    base = rng.normal(size=(60, 16)).astype(np.float32)
    D = np.repeat(base, 3, axis=0) + 0.05 * rng.normal(size=(180, 16)).astype(np.float32)
    P = np.repeat(rng.uniform(-3, 3, size=(60, 3)), 3, axis=0) + rng.uniform(-0.01, 0.01, size=(180, 3))
    Q = (base[rng.integers(0, 60, 50)] + 0.9 * rng.normal(size=(50, 16))).astype(np.float32)
    k = 8 if sep > 0 else 2
    got = _distinct_pairs(cv2.BFMatcher(cv2.NORM_L2).knnMatch(Q, D, k=k), P, 0.9, sep, k)
    D2 = ((Q[:, None, :].astype(float) - D[None].astype(float)) ** 2).sum(-1)
    if sep > 0:
        idx, d2 = _distinct_second_reference(D2, np.arange(len(D)), P, sep)
    else:
        order = np.argsort(D2, axis=1, kind="stable")[:, :2]
        idx, d2 = order, np.take_along_axis(D2, order, 1)
    want = [(q, int(idx[q, 0])) for q in range(len(Q)) if not (d2[q, 0] >= 0.81 * d2[q, 1])]
    assert got == want and len(got) < len(Q)
    assert (len(got) > 10) if sep > 0 else not got     # twins within 2 cm veto every plain 2-NN match


def test_a_cast_that_warns_under_warnings_as_errors_raises_not_crashes():
    """float64 positions of 1e300 overflow float32: numpy warns, and with warnings as
    errors the cast fails inside the binding; that is a Python exception, not a crash."""
    import subprocess
    import sys

    code = (
        "import numpy as np, warnings\n"
        "from sasse._core import landmarks as lmk\n"
        "rng = np.random.default_rng(6)\n"
        "C = rng.normal(size=(2, 4, 2)).astype(np.float32)\n"
        "codes = rng.integers(0, 4, size=(5, 2)).astype(np.uint8)\n"
        "P = np.array([[0.0, 0, 0]] * 4 + [[1e300, 0, 0]])\n"
        "warnings.simplefilter('error')\n"
        "try:\n"
        "    lmk.pq_search_2nn(lmk.PqCodebook(C), codes, rng.normal(size=(3, 4)), positions=P, separation=0.1)\n"
        "except RuntimeWarning as e:\n"
        "    print('raised', e)\n"
        "try:\n"
        "    lmk.PqCodebook(np.full((2, 4, 2), 1e300))\n"
        "except RuntimeWarning as e:\n"
        "    print('raised', e)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.count("raised") == 2 and "overflow" in res.stdout


# ----------------------------------------------------------- the landmark source 'auto'
def _fake_split(tmp_path, n=4, depth=0, intrinsics=True, model_dir=None):
    """A training split as choose_source reads it: colour paths (depth PNGs beside the
    first ``depth`` of them), intrinsics and info."""
    from types import SimpleNamespace

    paths = []
    for i in range(n):
        p = tmp_path / f"frame-{i:06d}.color.png"
        p.write_bytes(b"")
        if i < depth:
            (tmp_path / f"frame-{i:06d}.depth.png").write_bytes(b"")
        paths.append(p)
    intr = {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480} if intrinsics else {}
    return SimpleNamespace(name="fake", image_paths=paths, intrinsics=intr,
                           info={} if model_dir is None else {"model_dir": str(model_dir)})


def test_auto_source_prefers_depth_then_sfm_then_triangulation_with_its_reason(tmp_path):
    import struct

    from sasse.landmarks.build import choose_source

    (tmp_path / "all").mkdir()
    assert choose_source(_fake_split(tmp_path / "all", 4, depth=4)) == \
        ("depth", "4 depth images beside the colour")
    (tmp_path / "none").mkdir()
    assert choose_source(_fake_split(tmp_path / "none", 4)) == \
        ("triangulate", "no depth images and no points3D: triangulated from the 4 training poses")
    (tmp_path / "some").mkdir()
    assert choose_source(_fake_split(tmp_path / "some", 4, depth=1)) == \
        ("triangulate", "3 of 4 depth images missing and no points3D: triangulated from the 4 training poses")
    # a COLMAP model: its points3D count read from the file (binary: the leading u64; text: its lines)
    model = tmp_path / "sparse"
    model.mkdir()
    (model / "points3D.bin").write_bytes(struct.pack("<Q", 7) + b"\0" * 43 * 7)
    (tmp_path / "sfm").mkdir()
    assert choose_source(_fake_split(tmp_path / "sfm", 4, model_dir=model)) == \
        ("sfm", "no depth images; the COLMAP model's 7 points3D")
    txt = tmp_path / "sparse_txt"
    txt.mkdir()
    (txt / "points3D.txt").write_text("# header\n# n\n1 0 0 0 255 255 255 0.5 1 0\n2 1 0 0 0 0 0 0.1 1 1\n")
    assert choose_source(_fake_split(tmp_path / "sfm", 4, model_dir=txt))[1] == \
        "no depth images; the COLMAP model's 2 points3D"
    empty = tmp_path / "sparse_empty"
    empty.mkdir()
    (empty / "points3D.bin").write_bytes(struct.pack("<Q", 0))
    assert choose_source(_fake_split(tmp_path / "sfm", 4, model_dir=empty))[0] == "triangulate"
    # depth beside every image wins over the model's points
    assert choose_source(_fake_split(tmp_path / "all", 4, depth=4, model_dir=model))[0] == "depth"
    # a named source is returned as asked
    assert choose_source(_fake_split(tmp_path / "none", 4), "depth") == ("depth", "asked for (landmarks='depth')")


def test_auto_source_without_any_source_says_why(tmp_path):
    from types import SimpleNamespace

    from sasse.landmarks.build import build_for_dataset, choose_source, dataset_sources

    ext = SimpleNamespace(name="ext", image_paths=[], intrinsics={}, info={})
    assert choose_source(ext) == (None, "no training images (external global descriptors): no local features "
                                        "to map")
    assert choose_source(_fake_split(tmp_path, 3, intrinsics=False)) == \
        (None, "no camera intrinsics shared by the training images: landmarks need a camera")
    (tmp_path / "one").mkdir()
    assert choose_source(_fake_split(tmp_path / "one", 1))[0] is None
    with pytest.raises(ValueError, match=r"^ext: no landmark source: no training images \(external global "
                                         r"descriptors\)"):
        dataset_sources(ext, "auto")
    with pytest.raises(ValueError, match=r"^ext: no landmark source"):
        build_for_dataset(ext, "auto", log=lambda *_: None)
    with pytest.raises(ValueError, match=r"landmarks must be one of \('auto', 'depth', 'sfm', 'triangulate'\), "
                                         r"got 'lidar'"):
        choose_source(ext, "lidar")


def test_resolve_source_logs_its_choice_and_falls_back_to_no_map_under_auto(tmp_path):
    from sasse.landmarks.build import resolve_source

    lines = []
    assert resolve_source(_fake_split(tmp_path, 3), "none", lines.append) == ("none", {}) and lines == []
    (tmp_path / "d").mkdir()
    src, meta = resolve_source(_fake_split(tmp_path / "d", 3, depth=3), "auto", lines.append)
    assert (src, meta) == ("depth", {"landmark_source": {"source": "depth",
                                                         "reason": "3 depth images beside the colour"}})
    assert lines == ["landmarks: depth (3 depth images beside the colour)"]
    # a camera without a focal length (kapture's UNKNOWN_CAMERA): auto trains without a
    # map and says why; a named source stops with the camera's error
    (tmp_path / "k").mkdir()
    unknown = _fake_split(tmp_path / "k", 3)
    unknown.intrinsics = {"model": "UNKNOWN_CAMERA", "width": 640, "height": 480, "params": []}
    lines.clear()
    assert resolve_source(unknown, "auto", lines.append) == ("none", {})
    assert len(lines) == 1 and lines[0].startswith("landmarks: none (fake: the dataset's camera: no camera model "
                                                   "with a focal length (model UNKNOWN_CAMERA)")
    assert lines[0].endswith("; training without a map")
    with pytest.raises(ValueError, match=r"fake: the dataset's camera: no camera model with a focal length"):
        resolve_source(unknown, "triangulate", lines.append)


def test_map_budget_without_any_landmark_source_is_refused_in_one_line(tmp_path, capsys):
    from sasse.cli import main

    csv = tmp_path / "frames.csv"          # a generic list: images and poses, no camera
    csv.write_text("image,split,sequence,qw,qx,qy,qz,tx,ty,tz\n"
                   + "".join(f"f{i}.png,train,s{i % 2},1,0,0,0,{i},0,0\n" for i in range(8))
                   + "t.png,test,s0,1,0,0,0,0,0,0\n")
    assert main(["train", str(csv), "-o", str(tmp_path / "m.sasse"), "--paper", "--map-budget", "60KB",
                 "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--map-budget needs a landmark map, and frames has no landmark source: no " \
                                    "camera intrinsics shared by the training images" in err, err
    assert not (tmp_path / "m.sasse").exists()
