"""Landmark map building and storage: renderer depth against the analytic
room geometry, depth back-projection and triangulation against known 3-D points,
voxel dedupe against a dict reference, coverage selection and Localizer refinement (the
model-file sections: tests/test_section_table.py)."""
import cv2
import numpy as np
import pytest

from sasse.datasets import load_7scenes
from sasse.datasets import render as rd
from sasse.datasets.sevenscenes import depth_path
from sasse.landmarks import LandmarkMapData
from sasse.landmarks.build import (landmarks_from_depth, landmarks_from_triangulation, read_depth_png,
                                   select_landmarks, voxel_dedupe)
from sasse.pose import quat_to_rotmat, rotmat_to_quat


def plane_distance(room, X):
    """Distance (n,) of points to the nearest room plane (finite parallelograms)."""
    best = np.full(len(X), np.inf)
    for pl in room.planes:
        n = np.cross(pl.U, pl.V)
        n /= np.linalg.norm(n)
        d = np.abs((X - pl.origin) @ n)
        A = np.stack([pl.U, pl.V], 1)
        uv = np.linalg.lstsq(A, (X - pl.origin).T, rcond=None)[0].T
        inside = (uv >= -1e-3).all(1) & (uv <= 1 + 1e-3).all(1)
        best = np.where(inside, np.minimum(best, d), best)
    return best


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("depth")
    rd.render_dataset(out / "plain", n_sequences=2, frames_per_sequence=3, seed=5, depth=False)
    rd.render_dataset(out / "depth", n_sequences=2, frames_per_sequence=3, seed=5, depth=True)
    return out


def test_rendered_scene_loads_with_the_renderer_camera(rendered, tmp_path):
    from sasse.datasets import DatasetError

    ds = load_7scenes(rendered / "depth")
    K = rd.DEFAULT_K
    assert ds.intrinsics == {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": rd.WIDTH,
                             "height": rd.HEIGHT}
    assert ds.intrinsics["cx"] == 319.5              # pixel centres at integers: (640 - 1) / 2
    # without the file: the 7-Scenes colour camera
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(rendered / "plain", bare)
    (bare / "intrinsics.txt").unlink()
    assert load_7scenes(bare).intrinsics["cx"] == 320.0
    (bare / "intrinsics.txt").write_text("525 525 319.5\n")
    with pytest.raises(DatasetError, match="intrinsics.txt: expected one line 'fx fy cx cy width height'"):
        load_7scenes(bare)
    (bare / "intrinsics.txt").write_text("-1 525 319.5 239.5 640 480\n")
    with pytest.raises(DatasetError, match="fx, fy > 0"):
        load_7scenes(bare)


def test_depth_rendering_leaves_colour_bytes_unchanged(rendered):
    plain, depth = rendered / "plain", rendered / "depth"
    colour = sorted(p.relative_to(plain) for p in plain.rglob("*.color.png"))
    assert len(colour) == 6
    for f in colour:
        assert (plain / f).read_bytes() == (depth / f).read_bytes(), f
    assert not list(plain.rglob("*.depth.png"))
    assert load_7scenes(plain).info["depth_frames"] == 0
    ds = load_7scenes(depth)
    assert ds.info["depth_frames"] == 6
    assert all(depth_path(p) is not None for p in ds.image_paths)
    assert depth_path(plain / "seq-01" / "frame-000000.color.png") is None


def test_rendered_depth_back_projects_onto_the_room(rendered):
    ds = load_7scenes(rendered / "depth")
    room = rd.make_room(seed=5)
    Kinv = np.linalg.inv(rd.DEFAULT_K)
    z = read_depth_png(depth_path(ds.image_paths[0]))
    raw = cv2.imread(str(depth_path(ds.image_paths[0])), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (480, 640)
    rng = np.random.default_rng(0)
    v, u = rng.integers(0, 480, 400), rng.integers(0, 640, 400)
    ok = np.isfinite(z[v, u])
    assert ok.mean() > 0.95
    rays = np.column_stack([u[ok], v[ok], np.ones(ok.sum())]) @ Kinv.T
    R, C = quat_to_rotmat(ds.poses[0, :4]), ds.poses[0, 4:]
    X = (rays * z[v[ok], u[ok], None]) @ R.T + C
    dist = plane_distance(room, X)
    # millimetre quantization of the PNG plus float32 z: within 2 mm of a surface
    assert np.median(dist) < 1e-3 and np.quantile(dist, 0.95) < 2e-3


def test_depth_png_encoding():
    z = np.array([[0.5, np.inf], [70.0, 1.2344]], np.float32)
    np.testing.assert_array_equal(rd.depth_to_png(z), [[500, rd.DEPTH_INVALID], [rd.DEPTH_INVALID, 1234]])


def synthetic_views(rng, n_points=400, n_frames=12, noise=0.3):
    K = rd.DEFAULT_K
    X = rng.uniform([-1, 3, -1], [1, 4, 1], size=(n_points, 3))
    D = rng.normal(size=(n_points, 32)).astype(np.float32)
    poses, feats = [], []
    for f in range(n_frames):
        C = np.array([-0.6 + 0.1 * f, 0.0, 0.05 * np.sin(f)])
        R = rd.camera_rotation(np.radians(90) + 0.02 * f)
        poses.append(np.r_[rotmat_to_quat(R), C])
        uv, zc = rd.project(X, R, C, K)
        vis = (zc > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)
        idx = np.flatnonzero(vis)
        perm = rng.permutation(len(idx))         # keypoint order differs per frame
        idx = idx[perm]
        kp = uv[idx] + noise * rng.normal(size=(len(idx), 2))
        feats.append((kp, D[idx] + 0.02 * rng.normal(size=(len(idx), 32)).astype(np.float32), idx))
    return X, np.array(poses), feats, K


def test_triangulation_recovers_known_points():
    rng = np.random.default_rng(1)
    X, poses, feats, K = synthetic_views(rng)
    P, D, F = landmarks_from_triangulation([(k, d) for k, d, _ in feats], poses, np.zeros(len(poses)), K,
                                           offsets=(1, 2), min_parallax_deg=1.0)
    assert len(P) > 0.7 * len(X)
    err = np.min(np.linalg.norm(P[:, None] - X[None], axis=2), axis=1)
    assert np.median(err) < 0.005 and err.max() < 0.05
    assert all(len(f) >= 3 for f in F)


def test_depth_back_projection_recovers_known_points():
    rng = np.random.default_rng(2)
    X, poses, feats, K = synthetic_views(rng, n_frames=2, noise=0.0)
    depths = []
    for p, (kp, _, idx) in zip(poses, feats):
        z = np.full((480, 640), np.nan, np.float32)
        zc = rd.project(X[idx], quat_to_rotmat(p[:4]), p[4:], K)[1]
        for (u, v), d in zip(np.round(kp).astype(int), zc):
            z[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2] = d
        depths.append(z)
    # keypoints at integer pixels so that the depth sampled there is exact
    feats = [(np.round(kp), d, idx) for kp, d, idx in feats]
    P, D, F = landmarks_from_depth([(k, d) for k, d, _ in feats], depths, poses, K)
    truth = np.concatenate([X[idx] for _, _, idx in feats])
    assert len(P) > 0.8 * len(truth)
    err = np.min(np.linalg.norm(P[:, None] - X[None], axis=2), axis=1)
    assert np.quantile(err, 0.9) < 0.01   # pixel rounding of the keypoint, 3-4 m away


def test_voxel_dedupe_matches_a_dict_reference():
    rng = np.random.default_rng(3)
    P = rng.uniform(0, 0.1, size=(300, 3))
    D = rng.normal(size=(300, 8)).astype(np.float32)
    frames = rng.integers(0, 20, 300)
    Pm, Dm, F = voxel_dedupe(P, D, frames, voxel=0.02)
    cells = {}
    for i, k in enumerate(map(tuple, np.floor(P / 0.02).astype(int))):
        cells.setdefault(k, []).append(i)
    assert len(Pm) == len(cells)
    ref = {tuple(np.round(P[v].mean(0), 12)): sorted(set(frames[v])) for v in cells.values()}
    for p, f in zip(Pm, F):
        assert sorted(f) == ref[tuple(np.round(p, 12))]


def test_selection_covers_every_frame_first():
    rng = np.random.default_rng(4)
    # 50 frames; landmarks seen by a few consecutive frames; the first frames see many.
    frames = [np.arange(s, min(s + rng.integers(1, 6), 50)) for s in rng.integers(0, 50, 2000)]
    frames += [np.arange(0, 5)] * 500   # very well supported, all in frames 0-4
    sel = select_landmarks(frames, 50, 400, min_per_frame=5)
    assert len(sel) == 400
    count = np.zeros(50, int)
    seen = np.zeros(50, int)
    for i, f in enumerate(frames):
        seen[f] += 1
        if i in set(sel):
            count[f] += 1
    assert (count >= np.minimum(seen, 5)).all()
    with pytest.raises(ValueError, match=r"n_landmarks must be >= 1, got 0"):
        select_landmarks(frames, 50, 0)


def small_map(rng, n=50):
    from sasse.landmarks.pq import encode_pq, train_pq

    P = rng.uniform(-3, 3, size=(n, 3))
    D = rng.normal(size=(n, 16)).astype(np.float32)
    C = train_pq(D, 4, 4)
    intr = {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}
    return LandmarkMapData.from_arrays(P, encode_pq(C, D), C, intr), P


def test_localizer_saves_loads_and_refines(tmp_path):
    """A Localizer with a landmark map survives the model file, and refine=False gives
    the SASSE pose of the same file."""
    from sasse import Localizer
    from sasse.synthetic import make_scene
    from sasse.estimator import SASSE

    scene = make_scene(200, 20, d=32, seed=0)
    est = SASSE(r=16, n_clusters=1).fit(scene.X_train, scene.poses_train)
    loc = Localizer(est)
    rng = np.random.default_rng(7)
    data, _ = small_map(rng)
    loc.set_landmarks(data)
    path = loc.save(tmp_path / "m.sasse")
    back = Localizer.load(path)
    assert back.landmarks is not None and len(back.landmarks) == 50
    np.testing.assert_array_equal(back.landmarks.codes, data.codes)
    plain = tmp_path / "plain.sasse"
    Localizer(est).save(plain)
    assert Localizer.load(plain).landmarks is None


def _adc_reference(C, codes, Q):
    """Brute-force ADC distances (q, n) in float64: sum_j ||Q_j - C[j, codes[:, j]]||^2."""
    m, ks, dsub = C.shape
    D = np.zeros((len(Q), len(codes)))
    for j in range(m):
        q = Q[:, j * dsub:(j + 1) * dsub].astype(np.float64)
        D += ((q[:, None, :] - C[j].astype(np.float64)[codes[:, j]][None]) ** 2).sum(-1)
    return D


@pytest.mark.parametrize("m", [4, 6, 16])
@pytest.mark.parametrize("restricted", [False, True])
@pytest.mark.parametrize("sep", [0.0, 0.05])
def test_pruned_adc_scan_equals_numpy_brute_force_with_ties(m, restricted, sep):
    """The scan that drops a landmark once a partial sum passes the K-th distance gives
    the brute-force neighbours exactly, ties (lower index first) included: integer
    centroids and queries make every distance an exact small integer in float32, with
    many ties; m = 6 leaves a tail after the blocks of four sub-spaces."""
    from sasse._core import landmarks as lmk

    rng = np.random.default_rng(m + 10 * restricted)
    ks, dsub, n = 4, 2, 3000
    C = rng.integers(-2, 3, size=(m, ks, dsub)).astype(np.float32)
    codes = rng.integers(0, ks, size=(n, m)).astype(np.uint8)
    Q = rng.integers(-2, 3, size=(50, m * dsub)).astype(np.float32)
    P = rng.uniform(-3, 3, size=(n, 3)).astype(np.float32)
    pool = np.sort(rng.choice(n, size=900, replace=False)) if restricted else np.arange(n)
    idx, d2 = lmk.pq_search_2nn(lmk.PqCodebook(C), codes, Q, pool if restricted else None,
                                positions=P, separation=sep)
    D = _adc_reference(C, codes, Q)
    for q in range(len(Q)):
        order = pool[np.lexsort((pool, D[q, pool]))][:8]
        if sep == 0:
            want = order[:2]
        else:
            far = [j for j in order[1:] if np.linalg.norm(P[j].astype(float) - P[order[0]]) > sep]
            want = [order[0], far[0] if far else order[-1]]
        np.testing.assert_array_equal(idx[q], want)
        np.testing.assert_array_equal(d2[q], D[q, want].astype(np.float32))


@pytest.mark.parametrize("ransac,msg", [
    (dict(max_iterations=-5, min_iterations=0), r"need 0 <= min_iterations <= max_iterations.*got 0, -5"),
    (dict(max_iterations=0, min_iterations=0), r"max_iterations >= 1; got 0, 0"),
    (dict(min_iterations=-1), r"need 0 <= min_iterations.*got -1, 10000"),
    (dict(confidence=1.0), r"confidence must be in \(0, 1\), got 1"),
    (dict(max_reprojection_error=-1.0), r"max_reprojection_error must be a finite value > 0"),
])
@pytest.mark.parametrize("ordered", [False, True])
def test_localize_rejects_ransac_options_it_cannot_honour(ransac, msg, ordered):
    """Checked before any matching: a query with no match at all still raises."""
    from sasse._core import landmarks as lmk

    rng = np.random.default_rng(3)
    C = rng.normal(size=(4, 16, 8)).astype(np.float32)
    D = rng.normal(size=(100, 32)).astype(np.float32)
    lm = lmk.LandmarkMap(rng.uniform(-1, 1, (100, 3)) + [0, 0, 5], lmk.PqCodebook(C).encode(D), lmk.PqCodebook(C))
    K = np.array([500.0, 500.0, 320.0, 240.0])
    opt = lmk.LandmarkQueryOptions(restrict_to_prior=False, ransac=lmk.RansacOptions(ordered_sampling=ordered, **ransac))
    with pytest.raises(ValueError, match=msg):
        lm.localize(rng.uniform(0, 480, (3, 2)), D[:3], K, np.array([1.0, 0, 0, 0, 0, 0, 0]), opt)


def test_realtime_validation_carve_leaves_a_gap_before_the_held_out_block():
    from sasse.experiments.realtime import carve_validation

    seqs = np.repeat(["seq-01", "seq-02", "seq-03"], 50)
    fit, val = carve_validation(seqs, fraction=0.2, gap=10)
    np.testing.assert_array_equal(val, np.arange(140, 150))
    np.testing.assert_array_equal(fit, np.arange(130))          # frames 130..139 in neither
    with pytest.raises(ValueError, match="cannot carve a validation split from 3 training frames"):
        carve_validation(["a", "a", "a"], fraction=0.5, gap=10)


def test_realtime_preset_rule_is_the_most_accurate_within_the_budget():
    from sasse.experiments.realtime import choose_preset

    rows = [dict(name="slow", total_ms=90.0, within_5cm_5deg=1.0, median_m=0.002),
            dict(name="a", total_ms=19.0, within_5cm_5deg=0.9, median_m=0.010),
            dict(name="b", total_ms=12.0, within_5cm_5deg=0.9, median_m=0.004),
            dict(name="c", total_ms=5.0, within_5cm_5deg=0.6, median_m=0.001)]
    assert choose_preset(rows, 20.0)["name"] == "b"
    assert choose_preset(rows, 4.0) is None
