"""Absolute pose: Lambda Twist P3P, LO-RANSAC and LM refinement in C++,
checked against the known pose of synthetic correspondences, numpy projections and
OpenCV (solveP3P, solvePnPRansac, solvePnPRefineLM) on the same matches."""
import cv2
import numpy as np
import pytest

from sasse._core import pose as ap
from sasse.pose import quat_to_rotmat, rotation_error_deg, rotmat_to_quat

K = np.array([[520.0, 0.0, 320.0], [0.0, 515.0, 240.0], [0.0, 0.0, 1.0]])


def random_rotation(rng):
    q = rng.normal(size=4)
    return quat_to_rotmat(q / np.linalg.norm(q))


def random_scene(rng, n, *, noise=0.0, outliers=0.0):
    """World-to-camera (R, t), n world points in front at 1-6 m, their pixels (with
    Gaussian noise, sigma px) and a boolean mask of the true inliers; outliers get a
    uniformly random pixel."""
    R = random_rotation(rng)
    c = rng.uniform(-2, 2, size=3)
    t = -R @ c
    uv = rng.uniform([0, 0], [640, 480], size=(n, 2))
    z = rng.uniform(1.0, 6.0, size=n)
    Xc = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z])
    X = (Xc - t) @ R  # R^T (Xc - t)
    kp = uv + noise * rng.normal(size=uv.shape)
    inl = rng.uniform(size=n) >= outliers
    kp[~inl] = rng.uniform([0, 0], [640, 480], size=(int((~inl).sum()), 2))
    return R, t, X, kp, inl


def project(R, t, X):
    Xc = X @ R.T + t
    return np.column_stack([K[0, 0] * Xc[:, 0] / Xc[:, 2] + K[0, 2], K[1, 1] * Xc[:, 1] / Xc[:, 2] + K[1, 2]])


def rot_angle_deg(Ra, Rb):
    """Angle of Ra^T Rb (degrees), accurate near 0 (arccos of the trace is not)."""
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues(Ra.T @ Rb)[0])))


def test_p3p_recovers_the_true_pose_of_noise_free_minimal_samples():
    rng = np.random.default_rng(0)
    found, trials = 0, 300
    for _ in range(trials):
        R, t, X, kp, _ = random_scene(rng, 3)
        bearings = np.column_stack([(kp - K[[0, 1], [2, 2]]) / K[[0, 1], [0, 1]], np.ones(3)])
        sols = ap.p3p(bearings, X)
        assert 1 <= len(sols) <= 4
        for Rs, ts in sols:
            # Every solution is a rotation that reprojects the three points exactly.
            np.testing.assert_allclose(Rs.T @ Rs, np.eye(3), atol=1e-9)
            assert np.linalg.det(Rs) == pytest.approx(1.0, abs=1e-9)
            np.testing.assert_allclose(project(Rs, ts, X), kp, atol=1e-6)
            assert np.all((X @ Rs.T + ts)[:, 2] > 0)
        err = min(np.abs(Rs - R).max() + np.abs(ts - t).max() for Rs, ts in sols)
        found += err < 1e-7
    assert found == trials


def test_p3p_finds_every_opencv_solution():
    """cv2.solveP3P (Gao et al.) is an independent P3P: each of its poses is among ours."""
    rng = np.random.default_rng(1)
    for _ in range(100):
        R, t, X, kp, _ = random_scene(rng, 3)
        bearings = np.column_stack([(kp - K[[0, 1], [2, 2]]) / K[[0, 1], [0, 1]], np.ones(3)])
        ours = ap.p3p(bearings, X)
        n, rvecs, tvecs = cv2.solveP3P(X, kp, K, None, flags=cv2.SOLVEPNP_P3P)
        for rv, tv in zip(rvecs[:n], tvecs[:n]):
            Rc = cv2.Rodrigues(rv)[0]
            tc = tv.ravel()
            if np.abs(project(Rc, tc, X) - kp).max() > 1e-4 or np.any((X @ Rc.T + tc)[:, 2] <= 0):
                continue  # OpenCV's own inaccurate or behind-camera roots
            assert min(rot_angle_deg(Rc, Rs) + np.abs(tc - ts).max() for Rs, ts in ours) < 1e-5


def test_p3p_degenerate_input_gives_no_solution_not_nan():
    X = np.array([[0.0, 0, 4], [1, 0, 4], [2, 0, 4]])  # collinear
    bearings = X / np.linalg.norm(X, axis=1, keepdims=True)
    assert ap.p3p(bearings, X) == []
    X2 = np.array([[0.0, 0, 4], [0, 0, 4], [1, 1, 4]])  # repeated point
    assert ap.p3p(X2, X2) == []


@pytest.mark.parametrize("outliers", [0.0, 0.3, 0.6])
def test_ransac_recovers_the_pose_with_noise_and_outliers(outliers):
    rng = np.random.default_rng(2)
    R, t, X, kp, inl = random_scene(rng, 300, noise=1.0, outliers=outliers)
    r = ap.estimate_absolute_pose(kp, X, K, threshold=4.0, seed=3)
    assert r["success"]
    assert rot_angle_deg(r["R"], R) < 0.1
    c_true, c = -R.T @ t, -r["R"].T @ r["t"]
    assert np.linalg.norm(c - c_true) < 0.02
    # Gaussian inliers beyond 4 px (sigma 1, 2-D: P = exp(-8) ~ 3e-4) and outliers that
    # land within 4 px by chance are the only disagreements.
    assert np.sum(r["inliers"] != inl) <= 3
    assert r["num_inliers"] == int(r["inliers"].sum())
    assert 0.5 < r["rms_error"] < 2.0


def test_ransac_agrees_with_opencv_solvepnpransac():
    rng = np.random.default_rng(4)
    for trial in range(5):
        R, t, X, kp, inl = random_scene(rng, 400, noise=0.7, outliers=0.4)
        ok, rv, tv, cv_inl = cv2.solvePnPRansac(
            X, kp, K, None, reprojectionError=3.0, iterationsCount=2000, confidence=0.9999,
            flags=cv2.SOLVEPNP_AP3P)
        assert ok
        cv_mask = np.zeros(len(X), bool)
        cv_mask[cv_inl.ravel()] = True
        # OpenCV's pose is its minimal/EPnP fit on the inliers; refine it like ours.
        rv, tv = cv2.solvePnPRefineLM(X[cv_mask], kp[cv_mask], K, None, rv, tv)
        Rc = cv2.Rodrigues(rv)[0]
        r = ap.estimate_absolute_pose(kp, X, K, threshold=3.0, seed=trial)
        assert rot_angle_deg(r["R"], Rc) < 0.1
        np.testing.assert_allclose(r["t"], tv.ravel(), atol=0.02)
        # Same inliers within RANSAC noise: points near the threshold may flip.
        assert np.sum(r["inliers"] != cv_mask) <= 0.02 * len(X)


def test_refine_matches_opencv_levenberg_marquardt():
    rng = np.random.default_rng(5)
    R, t, X, kp, _ = random_scene(rng, 80, noise=1.5)
    R0 = cv2.Rodrigues(cv2.Rodrigues(R)[0] + 0.02)[0]
    t0 = t + 0.05
    Rr, tr, cost = ap.refine_absolute_pose(kp, X, K, R0, t0, iterations=50)
    rv, tv = cv2.solvePnPRefineLM(X, kp, K, None, cv2.Rodrigues(R0)[0], t0.reshape(3, 1).copy(),
                                  criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-12))
    assert rot_angle_deg(Rr, cv2.Rodrigues(rv)[0]) < 1e-4
    np.testing.assert_allclose(tr, tv.ravel(), atol=1e-5)
    assert cost == pytest.approx(float(np.sum((project(Rr, tr, X) - kp) ** 2)), rel=1e-9)
    # Noise-free: converges to the true pose.
    kp0 = project(R, t, X)
    Rr, tr, cost = ap.refine_absolute_pose(kp0, X, K, R0, t0)
    assert rot_angle_deg(Rr, R) < 1e-7 and np.abs(tr - t).max() < 1e-7 and cost < 1e-12


def test_library_pose_is_camera_to_world():
    rng = np.random.default_rng(6)
    R = random_rotation(rng)
    t = rng.normal(size=3)
    p = ap.to_pose(R, t)
    q_ref = rotmat_to_quat(R.T)
    assert rotation_error_deg(p[:4][None], q_ref[None])[0] < 1e-6
    assert p[0] >= 0
    np.testing.assert_allclose(p[4:], -R.T @ t, atol=1e-12)
    R2, t2 = ap.from_pose(p)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-12)


def test_too_few_matches_is_a_failure_not_an_error():
    rng = np.random.default_rng(7)
    _, _, X, kp, _ = random_scene(rng, 3)
    r = ap.estimate_absolute_pose(kp, X, K)
    assert not r["success"] and r["num_inliers"] == 0 and r["inliers"].shape == (3,)


def test_bad_input_raises_value_error():
    rng = np.random.default_rng(8)
    _, _, X, kp, _ = random_scene(rng, 10)
    with pytest.raises(ValueError, match=r"keypoints must have shape \(n, 2\), got \(10, 3\)"):
        ap.estimate_absolute_pose(X, X, K)
    with pytest.raises(ValueError, match=r"same n, got 10 and 9"):
        ap.estimate_absolute_pose(kp, X[:9], K)
    with pytest.raises(ValueError, match=r"K must have shape \(3, 3\) or \(4,\)"):
        ap.estimate_absolute_pose(kp, X, np.eye(2))
    with pytest.raises(ValueError, match=r"no skew"):
        ap.estimate_absolute_pose(kp, X, K + np.array([[0, 1.0, 0], [0, 0, 0], [0, 0, 0]]))
    with pytest.raises(ValueError, match=r"fx, fy > 0"):
        ap.estimate_absolute_pose(kp, X, [0.0, 500.0, 320.0, 240.0])
    with pytest.raises(ValueError, match=r"max_reprojection_error must be a finite value > 0"):
        ap.estimate_absolute_pose(kp, X, K, threshold=0.0)
    with pytest.raises(ValueError, match=r"confidence must be in \(0, 1\)"):
        ap.estimate_absolute_pose(kp, X, K, confidence=1.0)
    with pytest.raises(ValueError, match=r"min_iterations <= max_iterations"):
        ap.estimate_absolute_pose(kp, X, K, min_iterations=10, max_iterations=5)
    bad = kp.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"keypoints must be finite"):
        ap.estimate_absolute_pose(bad, X, K)
    with pytest.raises(ValueError, match=r"R must be a rotation matrix"):
        ap.refine_absolute_pose(kp, X, K, 2 * np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"iterations must be >= 0"):
        ap.refine_absolute_pose(kp, X, K, np.eye(3), np.zeros(3), iterations=-1)
    with pytest.raises(ValueError, match=r"pose must have shape \(7,\)"):
        ap.from_pose(np.zeros(6))
    with pytest.raises(ValueError, match=r"keypoints must be numeric"):
        ap.estimate_absolute_pose(np.array([["a", "b"]] * 10), X, K)


def test_ransac_agrees_with_opencv_on_real_sift_matches():
    """Matches of a rendered frame against depth landmarks of a neighbouring one (RootSIFT,
    Lowe's ratio by OpenCV's brute force): both solvers on the same matches, each against
    the renderer's true pose and against each other."""
    from sasse.datasets import render as rd
    from sasse.landmarks.build import landmarks_from_depth, rootsift

    room = rd.make_room(seed=0)
    P = rd.trajectory(room, 12, seed=0)
    Kr = rd.DEFAULT_K
    (img_a, z_a), img_b = (rd.render(room, quat_to_rotmat(P[0, :4]), P[0, 4:], return_depth=True),
                           rd.render(room, quat_to_rotmat(P[8, :4]), P[8, 4:]))
    fa, fb = rootsift(img_a), rootsift(img_b)
    X, D, _ = landmarks_from_depth([fa], [z_a], P[:1], Kr)
    m = cv2.BFMatcher(cv2.NORM_L2).knnMatch(fb[1], D, k=2)
    pairs = np.array([(a.queryIdx, a.trainIdx) for a, b in m if a.distance < 0.8 * b.distance])
    kp, Xm = fb[0][pairs[:, 0]], X[pairs[:, 1]]
    assert len(pairs) > 50
    R_true = quat_to_rotmat(P[8, :4]).T
    r = ap.estimate_absolute_pose(kp, Xm, Kr, threshold=3.0, seed=0)
    ok, rv, tv, cv_inl = cv2.solvePnPRansac(Xm, kp, Kr, None, reprojectionError=3.0, iterationsCount=5000,
                                            confidence=0.9999, flags=cv2.SOLVEPNP_AP3P)
    assert ok and r["success"]
    cv_mask = np.zeros(len(kp), bool)
    cv_mask[cv_inl.ravel()] = True
    rv, tv = cv2.solvePnPRefineLM(Xm[cv_mask], kp[cv_mask], Kr, None, rv, tv)
    Rc = cv2.Rodrigues(rv)[0]
    assert rot_angle_deg(r["R"], Rc) < 0.1
    assert rot_angle_deg(r["R"], R_true) < 0.5
    assert np.linalg.norm(-r["R"].T @ r["t"] - P[8, 4:]) < 0.02
    assert np.sum(r["inliers"] != cv_mask) <= max(3, 0.03 * len(kp))


# ------------------------------------------- the RANSAC template with a second estimator
def line_points(rng, n, *, a=0.7, b=0.3, noise=0.01, outliers=0.4):
    """n points near y = a x + b (Gaussian noise in y), a fraction uniform in the box."""
    x = rng.uniform(-5, 5, n)
    y = a * x + b + noise * rng.normal(size=n)
    out = rng.uniform(size=n) < outliers
    y[out] = rng.uniform(-6, 6, out.sum())
    return np.column_stack([x, y]), out


def numpy_line_fixed_point(P, start, thr):
    """Least squares on the points within thr of the line (vertical residual), repeated
    from `start` until the inlier set is stable: the refinement's fixed point."""
    line = np.asarray(start, float)
    for _ in range(50):
        inl = np.abs(P[:, 1] - (line[0] * P[:, 0] + line[1])) < thr
        line = np.linalg.lstsq(np.column_stack([P[inl, 0], np.ones(inl.sum())]), P[inl, 1], rcond=None)[0]
        if np.array_equal(np.abs(P[:, 1] - (line[0] * P[:, 0] + line[1])) < thr, inl):
            return line, inl
    raise AssertionError("no fixed point")


@pytest.mark.parametrize("outliers", [0.0, 0.4, 0.7])
@pytest.mark.parametrize("local_optimization", [True, False])
def test_ransac_template_fits_a_line_as_numpy_least_squares(outliers, local_optimization):
    rng = np.random.default_rng(int(outliers * 10) + 2 * local_optimization)
    P, out = line_points(rng, 300, outliers=outliers)
    thr = 0.05
    r = ap.fit_line_ransac(P, threshold=thr, local_optimization=local_optimization, seed=1)
    want, inl = numpy_line_fixed_point(P, [0.7, 0.3], thr)
    assert r["found"]
    np.testing.assert_allclose(r["line"], want, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(r["inliers"], inl)
    assert r["num_inliers"] == inl.sum()
    e2 = (P[:, 1] - (want[0] * P[:, 0] + want[1])) ** 2
    assert r["cost"] == pytest.approx(np.minimum(e2, thr * thr).sum(), rel=1e-9)   # MSAC
    assert (inl & out).sum() <= 0.05 * out.sum() + 2 and inl[~out].mean() > 0.95


def test_ransac_template_stopping_rule_and_determinism():
    # Every point on the line: the first sample has inlier ratio 1, so no more samples
    # are needed and the loop stops at min_iterations.
    x = np.linspace(-1, 1, 50)
    exact = np.column_stack([x, 2 * x - 1])
    r = ap.fit_line_ransac(exact, threshold=1e-6, min_iterations=7)
    assert r["iterations"] == 7 and r["num_inliers"] == 50
    np.testing.assert_allclose(r["line"], [2.0, -1.0], atol=1e-12)
    # Pure noise: the inlier ratio stays low, log(1 - 0.9999) / log(1 - w^2) exceeds
    # the cap, and every allowed sample is drawn.
    noise = np.random.default_rng(0).uniform(-1, 1, (200, 2))
    r = ap.fit_line_ransac(noise, threshold=1e-3, max_iterations=300)
    w = r["num_inliers"] / 200
    assert np.log(1e-4) / np.log(1 - w * w) > 300 and r["iterations"] == 300
    P, _ = line_points(np.random.default_rng(5), 100)
    a, b = (ap.fit_line_ransac(P, threshold=0.05, seed=s) for s in (3, 3))
    assert a["iterations"] == b["iterations"] and np.array_equal(a["line"], b["line"])


def test_ransac_template_draws_from_the_sampler_policy_it_is_given():
    rng = np.random.default_rng(9)
    P, out = line_points(rng, 120, outliers=0.5)
    thr = 0.05
    bad = np.flatnonzero(out)[:2]                  # two outliers: a wrong line
    good = np.flatnonzero(~out)[[0, -1]]           # two inliers far apart
    kw = dict(threshold=thr, min_iterations=2, max_iterations=2, local_optimization=False)
    r = ap.fit_line_ransac(P, samples=[bad, good], **kw)
    want, inl = numpy_line_fixed_point(P, np.polyfit(P[good, 0], P[good, 1], 1), thr)
    assert r["iterations"] == 2
    np.testing.assert_allclose(r["line"], want, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(r["inliers"], inl)
    # Only the outlier pair: the winner is what refining that pair's line gives.
    r = ap.fit_line_ransac(P, samples=[bad], **kw)
    want, inl = numpy_line_fixed_point(P, np.polyfit(P[bad, 0], P[bad, 1], 1), thr)
    np.testing.assert_allclose(r["line"], want, rtol=0, atol=1e-10)
    assert r["num_inliers"] == inl.sum() < 0.5 * (~out).sum()


@pytest.mark.parametrize("kwargs,msg", [
    (dict(points=np.zeros((4, 2)), threshold=0.1, samples=[[0, 4]]),
     r"samples row 0 must hold two distinct rows of points, got \(0, 4\)"),
    (dict(points=np.zeros((4, 2)), threshold=0.1, samples=[[0, 1], [2, 2]]),
     r"samples row 1 must hold two distinct rows of points, got \(2, 2\)"),
    (dict(points=np.zeros((4, 2)), threshold=0.1, samples=[0, 1]), r"samples must have shape \(m, 2\) with m >= 1, got \(2,\)"),
    (dict(points=np.zeros((5, 3)), threshold=0.1), r"points must have shape \(n, 2\), got \(5, 3\)"),
    (dict(points=np.zeros((1, 2)), threshold=0.1), r"points must have at least 2 rows, got \(1, 2\)"),
    (dict(points=np.full((4, 2), np.nan), threshold=0.1), "points must be finite"),
    (dict(points=np.zeros((4, 2)), threshold=0.0), "threshold must be a finite value > 0"),
    (dict(points=np.zeros((4, 2)), threshold=1.0, min_iterations=5, max_iterations=2),
     "need 0 <= min_iterations <= max_iterations"),
    (dict(points=np.zeros((4, 2)), threshold=1.0, confidence=1.0), r"confidence must be in \(0, 1\)"),
])
def test_line_fit_bad_input_raises_value_error(kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        ap.fit_line_ransac(**kwargs)


def test_vertical_samples_give_no_line_not_nan():
    r = ap.fit_line_ransac(np.array([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0]]), threshold=0.1, max_iterations=50)
    assert not r["found"] and r["num_inliers"] == 0 and not r["inliers"].any()
    assert np.isnan(r["line"]).all() and r["iterations"] == 50


# ------------------------------------------------------------ installed headers
def _reached(include_dir, header):
    """Every sasse header that `header` includes, transitively (quoted or angled)."""
    import re
    seen, todo = set(), [header]
    while todo:
        name = todo.pop()
        for inc in re.findall(r'^\s*#\s*include\s*[<"]sasse/([\w.]+)[>"]', (include_dir / name).read_text(), re.M):
            if inc not in seen:
                seen.add(inc)
                todo.append(inc)
    return seen


@pytest.mark.parametrize("header", ["pose.hpp", "p3p.hpp", "ransac.hpp", "absolute_pose.hpp", "pgo.hpp"])
def test_pose_headers_are_installed_and_do_not_include_the_regressor(header):
    from sasse import cmake as sasse_cmake
    include_dir = sasse_cmake.prefix() / "include" / "sasse"
    assert (include_dir / header).is_file()
    reached = _reached(include_dir, header)
    assert "model.hpp" not in reached, sorted(reached)
    assert all((include_dir / h).is_file() for h in reached)   # nothing private leaks in
    assert "pose.hpp" in reached | {header} or header == "ransac.hpp"


def ordered_scene(rng, n, outliers):
    """A random_scene whose rows come best match first: a quality score that ranks the
    true inliers ahead of most outliers (inliers U(0, 1), outliers U(0.5, 1.5)),
    as the ratio test's d1 / d2 does on real matches."""
    R, t, X, kp, inl = random_scene(rng, n, noise=0.7, outliers=outliers)
    score = np.where(inl, rng.uniform(0, 1, n), rng.uniform(0.5, 1.5, n))
    o = np.argsort(score, kind="stable")
    return R, t, X[o], kp[o], inl[o]


@pytest.mark.parametrize("outliers", [0.5, 0.7])
def test_ordered_sampling_reaches_the_uniform_pose_in_fewer_iterations(outliers):
    """PROSAC with its early exit: the same pose as uniform sampling (and as the true
    one), in fewer minimal samples, on every seed."""
    rng = np.random.default_rng(11)
    for seed in range(5):
        R, t, X, kp, inl = ordered_scene(rng, 400, outliers)
        u = ap.estimate_absolute_pose(kp, X, K, threshold=3.0, seed=seed)
        o = ap.estimate_absolute_pose(kp, X, K, threshold=3.0, seed=seed, ordered_sampling=True)
        assert u["success"] and o["success"]
        assert o["iterations"] < u["iterations"], (o["iterations"], u["iterations"])
        assert rot_angle_deg(o["R"], u["R"]) < 0.05 and rot_angle_deg(o["R"], R) < 0.1
        assert np.linalg.norm(-o["R"].T @ o["t"] + u["R"].T @ u["t"]) < 0.005
        assert np.sum(o["inliers"] != u["inliers"]) <= 0.01 * len(X)
        assert np.sum(o["inliers"] != inl) <= 0.02 * len(X)


def test_ordered_sampling_stops_at_min_iterations_on_clean_top_matches():
    """The 60 best rows all inliers, three quarters of the other 240 outliers: the whole
    set's inlier ratio (about 0.4) asks uniform sampling for log(1e-4) / log(1 - 0.4^3),
    about 140 samples; the clean prefix asks for none, so the ordered loop stops at
    min_iterations."""
    rng = np.random.default_rng(12)
    R, t, X, kp, inl = random_scene(rng, 300, noise=0.5, outliers=0.0)
    bad = np.zeros(300, bool)
    bad[60:] = rng.uniform(size=240) < 0.75
    kp = kp.copy()
    kp[bad] = rng.uniform([0, 0], [640, 480], size=(int(bad.sum()), 2))
    o = ap.estimate_absolute_pose(kp, X, K, threshold=3.0, seed=0, ordered_sampling=True, min_iterations=20)
    u = ap.estimate_absolute_pose(kp, X, K, threshold=3.0, seed=0, min_iterations=20)
    assert o["success"] and rot_angle_deg(o["R"], R) < 0.1
    assert u["iterations"] > 100
    assert o["iterations"] == 20


def test_ordered_sampling_agrees_with_poselib():
    """The same matches through poselib's estimate_absolute_pose (its LO-RANSAC, P3P,
    Cauchy-free truncated refinement): the same pose within a few millimetres."""
    poselib = pytest.importorskip("poselib")
    rng = np.random.default_rng(13)
    for trial in range(4):
        R, t, X, kp, inl = ordered_scene(rng, 400, 0.6)
        o = ap.estimate_absolute_pose(kp, X, K, threshold=3.0, seed=trial, ordered_sampling=True)
        cam = {"model": "PINHOLE", "width": 640, "height": 480,
               "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
        pose, info = poselib.estimate_absolute_pose(kp, X, cam, {"max_reproj_error": 3.0, "seed": trial}, {})
        assert rot_angle_deg(o["R"], pose.R) < 0.05
        np.testing.assert_allclose(-o["R"].T @ o["t"], -pose.R.T @ pose.t, atol=0.005)
        assert np.sum(o["inliers"] != np.asarray(info["inliers"], bool)) <= 0.02 * len(X)


@pytest.mark.parametrize("kwargs,msg", [
    (dict(min_iterations=-1), r"need 0 <= min_iterations <= max_iterations.*got -1, 10000"),
    (dict(max_iterations=0, min_iterations=0), r"max_iterations >= 1; got 0, 0"),
    (dict(confidence=0.0), r"confidence must be in \(0, 1\), got 0"),
    (dict(confidence=1.5), r"confidence must be in \(0, 1\), got 1.5"),
    (dict(confidence=float("nan")), r"confidence must be in \(0, 1\), got nan"),
    (dict(refine_iterations=-3), r"refine_iterations must be >= 0, got -3"),
])
@pytest.mark.parametrize("ordered", [False, True])
def test_ransac_options_that_cannot_be_honoured_raise_value_error(kwargs, msg, ordered):
    rng = np.random.default_rng(14)
    _, _, X, kp, _ = random_scene(rng, 20)
    with pytest.raises(ValueError, match=msg):
        ap.estimate_absolute_pose(kp, X, K, ordered_sampling=ordered, **kwargs)
