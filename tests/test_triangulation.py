"""Triangulation from known poses against independent references: synthetic scenes
with known 3-D points projected by cv2.projectPoints, two-view points against
cv2.triangulatePoints, guided matching and the pair choice against brute-force numpy,
and outlier observations rejected."""
import cv2
import numpy as np
import pytest

from sasse.landmarks.build import (_match, fundamental_matrix, join_tracks, landmarks_from_triangulation,
                                   triangulate_views, triangulation_pairs, triangulation_tracks)
from sasse.pose import quat_to_rotmat, rotmat_to_quat

K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
W, H = 640, 480


def _look_at(C, target):
    """Camera-to-world rotation (OpenCV axes) of a camera at C looking at target."""
    z = target - C
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _project(X, pose):
    """Pixels (n, 2) and camera depth (n,) of world points through cv2.projectPoints."""
    R = quat_to_rotmat(pose[:4])
    rvec = cv2.Rodrigues(R.T)[0]
    tvec = -R.T @ pose[4:]
    uv = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, tvec, K, None)[0].reshape(-1, 2)
    return uv, (X - pose[4:]) @ R[:, 2]


def _scene(rng, n_points=400, n_frames=16, n_sequences=2, noise=0.3, dim=32):
    """Points on a 4 x 3 m wall region at y in [3, 4]; each sequence a camera sliding
    along x at y = 0 looking at the wall (sequences offset by 5 cm in z).  Features
    are each visible point's projection + noise and its descriptor + small noise,
    shuffled per frame; returns (X, poses, sequences, features, point ids per frame)."""
    X = rng.uniform([-2, 3, -1], [2, 4, 1], size=(n_points, 3))
    D = rng.normal(size=(n_points, dim)).astype(np.float32)
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    poses, seqs, feats, ids = [], [], [], []
    for s in range(n_sequences):
        for f in range(n_frames):
            C = np.array([-0.8 + 0.1 * f + 0.03 * s, 0.0, 0.05 * s + 0.03 * np.sin(f)])
            pose = np.r_[rotmat_to_quat(_look_at(C, np.array([0.1 * f - 0.4, 3.5, 0.0]))), C]
            uv, z = _project(X, pose)
            vis = np.flatnonzero((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H))
            vis = rng.permutation(vis)
            poses.append(pose)
            seqs.append(f"seq-{s}")
            feats.append((uv[vis] + noise * rng.normal(size=(len(vis), 2)),
                          D[vis] + 0.01 * rng.normal(size=(len(vis), dim)).astype(np.float32)))
            ids.append(vis)
    return X, np.array(poses), np.array(seqs), feats, ids


def _projection(pose):
    R = quat_to_rotmat(pose[:4])
    return K @ np.column_stack([R.T, -R.T @ pose[4:]])


def test_two_view_points_match_cv2_triangulate_points():
    rng = np.random.default_rng(0)
    X, poses, _, _, _ = _scene(rng, n_points=50, n_frames=8, n_sequences=1)
    P1, P2 = _projection(poses[0]), _projection(poses[7])
    uv1, uv2 = _project(X, poses[0])[0], _project(X, poses[7])[0]
    # noise-free: both give the truth
    ref = cv2.triangulatePoints(P1, P2, uv1.T, uv2.T)
    ref = (ref[:3] / ref[3]).T
    ours = np.array([triangulate_views(np.stack([P1, P2]), np.stack([a, b])) for a, b in zip(uv1, uv2)])
    np.testing.assert_allclose(ours, X, atol=1e-6)
    np.testing.assert_allclose(ref, X, atol=1e-6)
    # 0.5 px noise: within millimetres of OpenCV's DLT, and Gauss-Newton never
    # reprojects worse than the linear solution
    n1, n2 = uv1 + 0.5 * rng.normal(size=uv1.shape), uv2 + 0.5 * rng.normal(size=uv2.shape)
    ref = cv2.triangulatePoints(P1, P2, n1.T, n2.T)
    ref = (ref[:3] / ref[3]).T
    ours = np.array([triangulate_views(np.stack([P1, P2]), np.stack([a, b])) for a, b in zip(n1, n2)])
    assert np.median(np.linalg.norm(ours - ref, axis=1)) < 0.01

    def reproj(Y):
        e1 = np.linalg.norm(_project(Y, poses[0])[0] - n1, axis=1)
        e2 = np.linalg.norm(_project(Y, poses[7])[0] - n2, axis=1)
        return e1 ** 2 + e2 ** 2

    assert (reproj(ours) <= reproj(ref) + 1e-9).all()


def test_n_view_gauss_newton_reaches_the_reprojection_minimum():
    """Against scipy-free brute force: no point on a fine grid around the estimate
    reprojects better than it (the Gauss-Newton fixed point is the local minimum)."""
    rng = np.random.default_rng(1)
    X, poses, _, _, _ = _scene(rng, n_points=5, n_frames=6, n_sequences=1)
    Ps = np.stack([_projection(p) for p in poses])
    for x in X:
        uv = np.stack([_project(x[None], p)[0][0] for p in poses]) + rng.normal(size=(len(poses), 2))
        est = triangulate_views(Ps, uv, iterations=10)

        def cost(Y):
            p = np.einsum("vij,nj->nvi", Ps[:, :, :3], Y) + Ps[:, :, 3]
            return ((p[..., :2] / p[..., 2:] - uv) ** 2).sum((1, 2))

        g = np.linspace(-0.01, 0.01, 9)
        grid = est + np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3)
        assert cost(est[None])[0] <= cost(grid).min() + 1e-9


def test_fundamental_matrix_satisfies_the_epipolar_constraint_of_projected_points():
    rng = np.random.default_rng(2)
    X, poses, _, _, _ = _scene(rng, n_points=100, n_frames=10, n_sequences=1)
    F = fundamental_matrix(poses[1], poses[8], K)
    uv1, uv2 = _project(X, poses[1])[0], _project(X, poses[8])[0]
    lines = np.column_stack([uv1, np.ones(len(uv1))]) @ F.T
    dist = np.abs((lines * np.column_stack([uv2, np.ones(len(uv2))])).sum(1)) / np.hypot(lines[:, 0], lines[:, 1])
    assert dist.max() < 1e-6
    # OpenCV's F from the same correspondences is the same matrix up to scale
    Fcv = cv2.findFundamentalMat(uv1, uv2, cv2.FM_8POINT)[0]
    np.testing.assert_allclose(F / np.linalg.norm(F) * np.sign(F[2, 2]), Fcv / np.linalg.norm(Fcv) * np.sign(Fcv[2, 2]),
                               atol=1e-4)


def _guided_reference(d1, d2, kp1, kp2, F, ratio, band):
    """Brute-force loops: per keypoint of image 1, the candidates of image 2 within
    ``band`` px of its epipolar line, 2-NN ratio test among them, then mutual."""
    def cands(i):
        line = F @ np.r_[kp1[i], 1.0]
        return [j for j in range(len(kp2)) if abs(line @ np.r_[kp2[j], 1.0]) / np.hypot(*line[:2]) <= band]

    dist = lambda i, j: float(np.sum((d1[i].astype(np.float64) - d2[j]) ** 2))
    out = []
    cand = [cands(i) for i in range(len(kp1))]
    for i, c in enumerate(cand):
        if not c:
            continue
        ds = sorted((dist(i, j), j) for j in c)
        second = ds[1][0] if len(ds) > 1 else np.inf
        if not ds[0][0] < ratio ** 2 * second:
            continue
        j = ds[0][1]
        rival = min((dist(k, j), k) for k in range(len(kp1)) if j in cand[k])
        if rival[1] == i:
            out.append((i, j))
    return sorted(out)


def test_guided_matching_matches_a_brute_force_reference():
    rng = np.random.default_rng(3)
    _, poses, seqs, feats, ids = _scene(rng, n_points=120, n_frames=6, n_sequences=1)
    (kp1, d1), (kp2, d2) = feats[0], feats[4]
    # distractors: descriptors of other points copied onto random pixels
    kp2 = np.concatenate([kp2, rng.uniform([0, 0], [W, H], size=(40, 2))])
    d2 = np.concatenate([d2, d1[rng.integers(0, len(d1), 40)] + 0.05 * rng.normal(size=(40, d1.shape[1]))]).astype(np.float32)
    F = fundamental_matrix(poses[0], poses[4], K)
    got = sorted(map(tuple, _match(d1, d2, 0.8, kp1, kp2, F, 2.0).tolist()))
    assert got == _guided_reference(d1, d2, kp1, kp2, F, 0.8, 2.0)
    # and the guided matches are right: the same point in both frames
    ids2 = np.r_[ids[4], np.full(40, -1)]
    assert len(got) > 0.8 * len(np.intersect1d(ids[0], ids[4]))
    assert all(ids[0][a] == ids2[b] for a, b in got)
    # without F: OpenCV's brute-force 2-NN ratio test (unchanged)
    assert len(_match(d1, d2, 0.8)) > 0
    assert _match(d1[:1], d2, 0.8, kp1[:1], kp2, F).shape == (0, 2)


def test_triangulation_pairs_match_a_brute_force_reference():
    rng = np.random.default_rng(4)
    _, poses, seqs, _, _ = _scene(rng, n_points=10, n_frames=12, n_sequences=3)
    axis = np.stack([quat_to_rotmat(p[:4])[:, 2] for p in poses])

    def reference(max_distance):
        ref = set()
        for i in range(len(poses)):
            for o in (1, 3):
                if i + o < len(poses) and seqs[i + o] == seqs[i]:
                    ref.add((i, i + o))
        if max_distance is None:          # the 90th percentile of the same-sequence baselines
            max_distance = np.percentile([np.linalg.norm(poses[j, 4:] - poses[i, 4:]) for i, j in ref], 90)
        for i in range(len(poses)):
            other = [j for j in range(len(poses)) if seqs[j] != seqs[i]
                     and np.degrees(np.arccos(np.clip(axis[i] @ axis[j], -1, 1))) <= 10.0
                     and np.linalg.norm(poses[j, 4:] - poses[i, 4:]) <= max_distance]
            other.sort(key=lambda j: (np.linalg.norm(poses[j, 4:] - poses[i, 4:]), j))
            ref.update((min(i, j), max(i, j)) for j in other[:2])
        return ref

    for dist in (np.inf, None, 0.07):
        got = triangulation_pairs(poses, seqs, offsets=(1, 3), cross=2, max_view_angle_deg=10.0,
                                  max_cross_distance=dist)
        assert sorted(map(tuple, got.tolist())) == sorted(reference(dist))
        assert len(got) == len(reference(dist))                         # no pair twice
    assert len(reference(0.07)) < len(reference(np.inf))
    with pytest.raises(ValueError, match=r"max_cross_distance must be > 0 metres or None, got 0"):
        triangulation_pairs(poses, seqs, max_cross_distance=0)
    with pytest.raises(ValueError, match=r"offsets must be >= 1 frames, got 0"):
        triangulation_pairs(poses, seqs, offsets=(0,))


def test_tracks_recover_known_points_across_sequences():
    rng = np.random.default_rng(5)
    X, poses, seqs, feats, ids = _scene(rng)
    P, tracks = triangulation_tracks(feats, poses, seqs, K, min_parallax_deg=1.0)
    assert len(P) > 0.7 * len(X)
    # every kept view is one observation of the same true point: tracks are consistent
    truth = np.array([ids[fr[0]][k[0]] for fr, k in tracks])
    for (fr, k), t in zip(tracks, truth):
        assert len(fr) >= 3 and len(np.unique(fr)) == len(fr)
        assert all(ids[f][i] == t for f, i in zip(fr, k))
    err = np.linalg.norm(P - X[truth], axis=1)
    # 0.3 px noise: millimetres, a few centimetres for points seen by a few frames at the image edge
    assert np.median(err) < 0.005 and np.quantile(err, 0.95) < 0.015 and err.max() < 0.05
    # tracks span both sequences (cross-sequence pairs join them)
    assert np.mean([len(np.unique(seqs[fr])) == 2 for fr, _ in tracks]) > 0.5
    # the public wrapper: the same points, medoid descriptors, frames per point
    P2, D2, F2 = landmarks_from_triangulation(feats, poses, seqs, K, min_parallax_deg=1.0)
    np.testing.assert_array_equal(P2, P)
    assert D2.shape == (len(P), 32) and [f.tolist() for f in F2] == [sorted(fr.tolist()) for fr, _ in tracks]
    # unguided (a plain ratio test over all keypoints): the same truth holds
    P3, t3 = triangulation_tracks(feats, poses, seqs, K, min_parallax_deg=1.0, guided=False, ratio=0.7,
                                  offsets=(3, 6), max_dropped=0.0, drop_conflicted=True)
    truth3 = np.array([ids[fr[0]][k[0]] for fr, k in t3])
    assert len(P3) > 0.5 * len(X) and all(all(ids[f][i] == t for f, i in zip(fr, k)) for (fr, k), t in zip(t3, truth3))
    assert np.median(np.linalg.norm(P3 - X[truth3], axis=1)) < 0.005


@pytest.mark.slow
def test_outlier_observations_are_dropped_from_their_tracks():
    """Keypoints moved 4-15 px off their point in a quarter of the frames (as a wrong
    match on the epipolar line would be): no kept view is one of them, and the
    points are as accurate as without them."""
    rng = np.random.default_rng(6)
    X, poses, seqs, feats, ids = _scene(rng, n_frames=12)
    moved = []
    for f in range(0, len(feats), 4):
        kp, d = feats[f]
        kp = kp.copy()
        idx = rng.choice(len(kp), len(kp) // 5, replace=False)
        ang = rng.uniform(0, 2 * np.pi, len(idx))
        kp[idx] += rng.uniform(4, 15, len(idx))[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        feats[f] = (kp, d)
        moved.append({(f, int(i)) for i in idx})
    moved = set().union(*moved)
    P, tracks = triangulation_tracks(feats, poses, seqs, K, min_parallax_deg=1.0, max_epipolar=20.0)
    assert len(P) > 0.5 * len(X)
    kept = {(int(f), int(i)) for fr, k in tracks for f, i in zip(fr, k)}
    assert not kept & moved
    truth = np.array([ids[fr[0]][k[0]] for fr, k in tracks])
    err = np.linalg.norm(P - X[truth], axis=1)
    assert np.quantile(err, 0.95) < 0.015 and err.max() < 0.05


def _groups(labels):
    out = {}
    for i, r in enumerate(labels):
        out.setdefault(int(r), []).append(i)
    return sorted(out.values())


def test_join_tracks_refuses_two_observations_of_one_frame():
    # observations 0, 1 in frame 0; 2 in frame 1; 3 in frame 2; 4, 5 in frame 3
    frame_of = np.array([0, 0, 1, 2, 3, 3])
    labels = join_tracks(frame_of, [np.array([[0, 2], [2, 3]]), np.array([[1, 3], [4, 3], [5, 1]])])
    # (1, 3) would join 0 and 1 (frame 0), (4, 3) joins frame 3, (5, 1) then starts a second track
    assert _groups(labels) == [[0, 2, 3, 4], [1, 5]]
    # a brute-force check on random matches: no track holds a frame twice, and every
    # refused match would have put one frame twice in the track it joins
    rng = np.random.default_rng(9)
    frame_of = rng.integers(0, 8, 60)
    m = rng.integers(0, 60, size=(200, 2))
    labels = join_tracks(frame_of, [m])
    for g in _groups(labels):
        assert len(set(frame_of[g])) == len(g)
    for a, b in m:
        if labels[a] != labels[b]:
            ga, gb = np.flatnonzero(labels == labels[a]), np.flatnonzero(labels == labels[b])
            assert set(frame_of[ga]) & set(frame_of[gb])
    # conflicts: a track is flagged when one of its observations had a join refused
    labels2, bad = join_tracks(frame_of, [m], return_conflicts=True)
    np.testing.assert_array_equal(labels2, labels)
    refused = {int(x) for a, b in m if labels[a] != labels[b] for x in (a, b)}   # brute force over the matches
    want = np.array([any(j in refused for j in np.flatnonzero(labels == labels[i])) for i in range(len(labels))])
    np.testing.assert_array_equal(bad, want)
    assert not join_tracks(np.arange(3), [np.array([[0, 1], [1, 2]])], return_conflicts=True)[1].any()


def test_min_parallax_and_min_views_reject_short_baselines():
    rng = np.random.default_rng(7)
    X, poses, seqs, feats, _ = _scene(rng, n_frames=6, n_sequences=1)
    # every ray pair of these 6 frames spans < 15 degrees
    assert len(triangulation_tracks(feats, poses, seqs, K, min_parallax_deg=20.0)[0]) == 0
    P, tracks = triangulation_tracks(feats, poses, seqs, K, min_views=6, min_parallax_deg=1.0)
    assert len(P) > 0 and all(len(fr) == 6 for fr, _ in tracks)


def test_bad_input_is_refused_with_a_message_naming_it():
    rng = np.random.default_rng(8)
    _, poses, seqs, feats, _ = _scene(rng, n_points=30, n_frames=4, n_sequences=1)
    with pytest.raises(ValueError, match=r"pairs must be \(m, 2\) indices of two different frames in \[0, 4\), got \[1, 4\]"):
        triangulation_tracks(feats, poses, seqs, K, pairs=[(0, 1), (1, 4)])
    with pytest.raises(ValueError, match=r"pairs must be .* got \[2, 2\]"):
        triangulation_tracks(feats, poses, seqs, K, pairs=[(2, 2)])
    with pytest.raises(ValueError, match=r"min_views must be >= 2, got 1"):
        triangulation_tracks(feats, poses, seqs, K, min_views=1)
    with pytest.raises(ValueError, match=r"features, poses and sequences must have the same length, got 4, 3, 4"):
        triangulation_tracks(feats, poses[:3], seqs, K)
    with pytest.raises(ValueError, match=r"K must have shape \(3, 3\), got \(2, 2\)"):
        triangulation_tracks(feats, poses, seqs, np.eye(2))
    with pytest.raises(ValueError, match=r"max_dropped must be a fraction in \[0, 1\], got 1.5"):
        triangulation_tracks(feats, poses, seqs, K, max_dropped=1.5)


@pytest.mark.slow
def test_max_dropped_and_drop_conflicted_keep_only_clean_tracks():
    """A track that needs more than ``max_dropped`` of its views dropped is dropped whole;
    ``drop_conflicted`` drops the tracks that had a join refused.  Reference: the truth
    of the synthetic scene (which keypoint is which point, which one was moved)."""
    rng = np.random.default_rng(11)
    X, poses, seqs, feats, ids = _scene(rng, n_points=200, n_frames=10, n_sequences=1)
    moved = set()
    for f in range(0, 10, 3):                     # keypoints moved 4-15 px in every third frame
        kp = feats[f][0].copy()
        idx = rng.choice(len(kp), len(kp) // 4, replace=False)
        ang = rng.uniform(0, 2 * np.pi, len(idx))
        kp[idx] += rng.uniform(4, 15, len(idx))[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        feats[f] = (kp, feats[f][1])
        moved |= {(f, int(i)) for i in idx}

    def obs(tracks):
        return [{(int(f), int(i)) for f, i in zip(fr, k)} for fr, k in tracks]

    kw = dict(min_parallax_deg=1.0, max_epipolar=20.0)
    _, t1 = triangulation_tracks(feats, poses, seqs, K, **kw)
    _, t0 = triangulation_tracks(feats, poses, seqs, K, max_dropped=0.0, **kw)
    # the default drops the moved views and keeps the track; max_dropped = 0 drops such a
    # track whole, so its tracks are those of the default that lost no view
    o1, o0 = obs(t1), obs(t0)
    assert o0 and all(not o & moved for o in o0) and len(o0) < len(o1)
    assert {frozenset(o) for o in o0} <= {frozenset(o) for o in o1}
    # drop_conflicted: a repeated texture (points 100-199 take the descriptors of points
    # 0-99) and a loose band make keypoints match into two tracks; the tracks left are a
    # subset of the default's, and no less pure
    rep = []
    for f, (kp, d) in enumerate(feats):
        d = d.copy()
        where = {int(p): i for i, p in enumerate(ids[f])}
        for i, p in enumerate(ids[f]):
            if p >= 100 and int(p) - 100 in where:
                d[i] = d[where[int(p) - 100]] + 0.01 * rng.normal(size=d.shape[1]).astype(np.float32)
        rep.append((kp, d))
    loose = dict(min_parallax_deg=1.0, max_epipolar=1000.0, ratio=0.99)
    _, ta = triangulation_tracks(rep, poses, seqs, K, **loose)
    _, tb = triangulation_tracks(rep, poses, seqs, K, drop_conflicted=True, **loose)
    oa, ob = obs(ta), obs(tb)
    assert ob and len(ob) < len(oa) and {frozenset(o) for o in ob} <= {frozenset(o) for o in oa}

    def impure(o):
        return len({int(ids[f][i]) for f, i in o}) > 1

    assert np.mean([impure(o) for o in ob]) <= np.mean([impure(o) for o in oa])


def test_uncertainty_matches_a_finite_difference_jacobian_and_filters_the_worst_points():
    from sasse.landmarks.build import _uncertainty

    rng = np.random.default_rng(10)
    X, poses, seqs, feats, ids = _scene(rng, n_frames=8, n_sequences=1)
    Ps = np.stack([_projection(p) for p in poses])
    for x in X[:5]:
        # reference: central differences of cv2.projectPoints in every view
        J = np.concatenate([np.stack([(_project((x + h)[None], p)[0][0] - _project((x - h)[None], p)[0][0]) / 2e-6
                                      for h in 1e-6 * np.eye(3)], 1) for p in poses])
        ref = np.sqrt(np.linalg.eigvalsh(np.linalg.inv(J.T @ J)).max())
        got = _uncertainty(Ps[None], x[None], np.ones((1, len(poses))))[0]
        assert got == pytest.approx(ref, rel=1e-4)
    P0, t0 = triangulation_tracks(feats, poses, seqs, K, min_parallax_deg=1.0)
    P1, t1 = triangulation_tracks(feats, poses, seqs, K, min_parallax_deg=1.0, max_uncertainty=0.05)
    e0 = np.linalg.norm(P0 - X[[ids[fr[0]][k[0]] for fr, k in t0]], axis=1)
    e1 = np.linalg.norm(P1 - X[[ids[fr[0]][k[0]] for fr, k in t1]], axis=1)
    assert 0.5 * len(P0) < len(P1) < len(P0) and e1.max() < e0.max() and np.quantile(e1, 0.95) < np.quantile(e0, 0.95)


# ------------------------------------------------- `sasse train --landmarks auto`, end to end
@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    from sasse.datasets import render as rd

    import shutil

    out = tmp_path_factory.mktemp("auto")
    rd.render_dataset(out / "depth", n_sequences=2, frames_per_sequence=16, seed=2, depth=True)
    # the same scene without its depth images: what triangulation gets
    shutil.copytree(out / "depth", out / "plain", ignore=shutil.ignore_patterns("*.depth.png"))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("scene, source, reason", [
    ("plain", "triangulate", "no depth images and no points3D: triangulated from the 16 training poses"),
    ("depth", "depth", "16 depth images beside the colour")])
def test_train_landmarks_auto_logs_its_source_and_info_shows_it(rendered, tmp_path, capsys, scene, source,
                                                                 reason):
    import json as _json

    from sasse import Localizer
    from sasse.cli import main
    from sasse.datasets import load_7scenes
    from sasse.pose import translation_error

    model = tmp_path / "m.sasse"
    # auto is the default: the depth scene is trained without --landmarks
    flag = [] if scene == "depth" else ["--landmarks", "auto"]
    assert main(["train", str(rendered / scene), "-o", str(model), *flag, "--r", "8", "--clusters", "1",
                 "--jobs", "1"]) == 0
    err = capsys.readouterr().err
    assert f"landmarks: {source} ({reason})\n" in err
    assert main(["info", str(model)]) == 0
    out = capsys.readouterr().out
    assert f"  landmark source: {source} ({reason})\n" in out
    loc = Localizer.load(model)
    assert loc.landmarks is not None and len(loc.landmarks) >= 64
    meta = loc.core.metadata
    assert meta["landmark_source"] == {"source": source, "reason": reason}
    assert _json.loads(_json.dumps(meta))["landmark_source"]["source"] == source
    ds = load_7scenes(rendered / scene).split("train")
    r = loc.localize(ds.image_paths[::4])
    te = translation_error(np.array([x.pose[4:] for x in r]), ds.poses[::4, 4:])
    assert np.mean([x.refined for x in r]) >= 0.75 and np.median(te) < 0.02
    if scene == "plain":
        # a map attached in Python, saved without a recorded source (as files written
        # before the source was stored)
        from sasse.estimator import SASSE

        py = Localizer.fit(ds.image_paths, ds.poses, estimator=SASSE(r=8, n_clusters=1), n_jobs=1)
        py.set_landmarks(loc.landmarks)
        py.save(tmp_path / "py.sasse")
        assert main(["info", str(tmp_path / "py.sasse")]) == 0
        assert "  landmark source: not recorded in this file\n" in capsys.readouterr().out


@pytest.mark.slow
def test_train_without_a_landmark_source_proceeds_without_a_map(rendered, tmp_path, monkeypatch):
    """'auto' with no source: one log line, a model without a map, nothing about the
    landmark source in its metadata."""
    import sasse.landmarks.build as build
    from sasse import Localizer
    from sasse.workflow import train

    calls = []
    monkeypatch.setattr(build, "choose_source", lambda tr, source="auto": calls.append(source) or
                        (None, "no training images (external global descriptors): no local features to map"))
    lines = []
    # the defaults: landmarks 'auto', and no descriptor named, so without a map the plain
    # RootSIFT VLAD (not the map's own RootSIFT)
    res = train(rendered / "plain", tmp_path / "m.sasse", r=8, clusters=1, n_jobs=1, log=lines.append)
    assert calls == ["auto"]
    said = [m for m in lines if m.startswith("landmarks")]
    assert said == ["landmarks: none (no training images (external global descriptors): no local features to "
                    "map); training without a map"]
    loc = Localizer.load(res["model"])
    assert loc.landmarks is None and "landmark_source" not in loc.core.metadata
    assert loc.core.metadata["descriptor_name"] == "vlad-rootsift" and loc.descriptor.local.kind == "rootsift"


def _brute_force_extension(X, tracks, feats, poses, seqs, window, radius):
    """The views :func:`extend_tracks` should add, by loops: per track and frame within
    ``window`` of one of its views in that view's sequence, the nearest keypoint within
    ``radius`` px of the point's cv2 projection, no track holding it, its descriptor no
    farther from the track's medoid than the track's own farthest view; a keypoint
    wanted twice goes to the nearer projection."""
    held = {(int(f), int(k)) for fr, kp in tracks for f, k in zip(fr, kp)}
    want = {}
    for t, (fr, kp) in enumerate(tracks):
        d = np.stack([feats[f][1][k] for f, k in zip(fr, kp)])
        med = d[np.argmin(((d - d.mean(0)) ** 2).sum(1))]
        reach = np.sqrt(((d - med) ** 2).sum(1)).max()
        frames = {g for f in fr for g in range(f - window, f + window + 1)
                  if 0 <= g < len(feats) and seqs[g] == seqs[f]} - set(fr.tolist())
        for g in sorted(frames):
            uv, z = _project(X[t][None], poses[g])
            if z[0] <= 0:
                continue
            dist = np.linalg.norm(feats[g][0] - uv[0], axis=1)
            j = int(np.argmin(dist))
            if dist[j] > radius or (g, j) in held:
                continue
            if np.linalg.norm(feats[g][1][j] - med) > reach + 1e-6:
                continue
            if (g, j) not in want or dist[j] < want[g, j][1]:
                want[g, j] = (t, dist[j])
    out = [set() for _ in tracks]
    for (g, j), (t, _) in want.items():
        out[t].add((g, j))
    return out


def test_extend_tracks_adds_the_views_a_brute_force_reference_finds_and_improves_the_points():
    from sasse.landmarks.build import extend_tracks

    rng = np.random.default_rng(8)
    X, poses, seqs, feats, ids = _scene(rng, n_points=300, n_frames=16, n_sequences=1, noise=0.3)
    # short tracks: each point seen in frames 0, 1, 2 (10 cm baseline), triangulated there
    where = [{int(p): i for i, p in enumerate(v)} for v in ids]
    pts = [p for p in range(len(X)) if all(p in where[f] for f in (0, 1, 2))][:120]
    tracks = [np.array([[0, 1, 2], [where[f][p] for f in (0, 1, 2)]]) for p in pts]
    P0 = np.array([triangulate_views(np.stack([_projection(poses[f]) for f in fr]),
                                     np.stack([feats[f][0][k] for f, k in zip(fr, kp)])) for fr, kp in tracks])
    # a decoy in frame 9: the true keypoint of the first point moved 2.5 px (within the
    # radius, beyond 1.5 px of the point the other views agree on): it must be dropped
    decoy = where[9][pts[0]]
    feats[9][0][decoy] += [2.5, 0.0]
    expected = _brute_force_extension(P0, tracks, feats, poses, seqs, window=12, radius=3.0)
    assert (9, decoy) in expected[0]                           # the reference offers it
    P1, t1 = extend_tracks(P0, tracks, feats, poses, seqs, K, window=12, radius=3.0, max_reprojection=1.5)
    assert len(P1) == len(P0) and len(t1) == len(tracks)
    n_added = 0
    for k, ((fr0, kp0), (fr1, kp1)) in enumerate(zip(tracks, t1)):
        added = set(zip(fr1.tolist(), kp1.tolist())) - set(zip(fr0.tolist(), kp0.tolist()))
        assert set(zip(fr0.tolist(), kp0.tolist())) <= set(zip(fr1.tolist(), kp1.tolist()))   # own views kept
        assert added <= expected[k]                             # nothing the reference would not add
        if k == 0:
            assert (9, decoy) not in added and added == expected[0] - {(9, decoy)}
        else:
            assert added == expected[k]                         # every true view reprojects within 1.5 px
        assert all(ids[f][i] == pts[k] for f, i in zip(fr1, kp1))  # each view the same true point
        n_added += len(added)
    assert n_added > 2 * len(tracks)
    e0 = np.linalg.norm(P0 - X[pts], axis=1)
    e1 = np.linalg.norm(P1 - X[pts], axis=1)
    # a 10 cm baseline at 3-4 m against up to 1.5 m: the error falls several fold
    assert np.median(e1) < 0.3 * np.median(e0)
    # window 0: unchanged
    P2, t2 = extend_tracks(P0, tracks, feats, poses, seqs, K, window=0)
    assert P2 is P0 and t2 is tracks
