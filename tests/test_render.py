"""The built-in demo scene renderer."""
import numpy as np
import pytest

from sasse.datasets import load_7scenes
from sasse.datasets import render as rd
from sasse.pose import quat_to_rotmat, rotation_error_deg


def _square_room(center, size=0.2, normal_axis="y"):
    tex = np.full((8, 8, 3), 255, np.uint8)
    c = np.asarray(center, float)
    U, V = np.array([size, 0, 0.0]), np.array([0, 0, size])
    return rd.Room([rd.Plane(c - U / 2 - V / 2, U, V, tex)], ((0, 0, 0), (1, 1, 1)))


def test_known_point_lands_where_the_pinhole_model_says():
    # Camera at the origin looking along world +y (yaw 90 deg), tilted and rolled a little.
    R = rd.camera_rotation(np.radians(90) + 0.1, pitch=0.05, roll=0.03)
    C = np.zeros(3)
    center = np.array([0.3, 3.0, 0.2])
    img = rd.render(_square_room(center), R, C)
    ys, xs = np.nonzero(img[..., 0] > 128)
    assert xs.size > 50
    # independent pinhole: x = K R^T (P - C)
    pc = R.T @ (center - C)
    u = rd.DEFAULT_K @ (pc / pc[2])
    assert abs(xs.mean() - u[0]) < 0.6 and abs(ys.mean() - u[1]) < 0.6
    np.testing.assert_allclose(rd.project(center[None], R, C)[0][0], u[:2], atol=1e-9)


def test_camera_axes_are_opencv():
    R = rd.camera_rotation(0.0)           # looking along world +x
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)   # z forward
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)  # y down = -world z
    np.testing.assert_allclose(np.linalg.det(R), 1.0)


def test_occlusion_and_near_plane():
    tex_w = np.full((4, 4, 3), 255, np.uint8)
    tex_g = np.full((4, 4, 3), 100, np.uint8)
    U, V = np.array([2.0, 0, 0]), np.array([0, 0, 2.0])
    far = rd.Plane(np.array([-1.0, 5.0, -1.0]), U, V, tex_w)
    near = rd.Plane(np.array([-0.1, 2.0, -0.1]), U / 10, V / 10, tex_g)   # drawn first, nearer
    R, C = rd.camera_rotation(np.radians(90)), np.zeros(3)
    img = rd.render(rd.Room([near, far], ((0, 0, 0), (1, 1, 1))), R, C)
    assert img[240, 320, 0] == 100           # the nearer plane wins although drawn first
    assert img[240, 400, 0] == 255           # beside it, the far plane
    # a plane crossing the camera (one end behind it) is clipped, not mirrored
    cross = rd.Plane(np.array([-0.5, -1.0, -0.2]), np.array([0, 3.0, 0]), np.array([0, 0, 0.4]), tex_w)
    img = rd.render(rd.Room([cross], ((0, 0, 0), (1, 1, 1))), rd.camera_rotation(np.radians(90)), np.zeros(3))
    assert img[:, 320:].max() == 0            # the plane lies left of the camera only
    # a plane entirely behind leaves the frame black
    behind = rd.Plane(np.array([-1.0, -5.0, -1.0]), U, V, tex_w)
    assert rd.render(rd.Room([behind], ((0, 0, 0), (1, 1, 1))), R, C).max() == 0


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("render")
    rd.render_dataset(out / "a", n_sequences=2, frames_per_sequence=6, seed=3, size=(160, 120))
    rd.render_dataset(out / "b", n_sequences=2, frames_per_sequence=6, seed=3, size=(160, 120))
    return out


def test_render_is_deterministic_and_reads_as_7scenes(tiny):
    a, b = tiny / "a", tiny / "b"
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    # colour, depth and pose per frame, vo.txt per sequence, the two split files and intrinsics.txt
    assert len(files) == 2 * (6 * 3 + 1) + 3
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    ds = load_7scenes(a)
    assert len(ds.split("train")) == 6 and len(ds.split("test")) == 6
    assert (a / "TestSplit.txt").read_bytes() == b"sequence2\r\n"
    assert (ds.intrinsics["cx"], ds.intrinsics["cy"]) == (rd.DEFAULT_K[0, 2], rd.DEFAULT_K[1, 2])


def test_trajectory_is_handheld_like():
    room = rd.make_room()
    P = rd.trajectory(room, 900, seed=5)
    (x0, y0, _), (x1, y1, _) = room.bounds
    assert np.all((P[:, 4] > x0 + 0.5) & (P[:, 4] < x1 - 0.5) & (P[:, 5] > y0 + 0.5) & (P[:, 5] < y1 - 0.5))
    speed = np.linalg.norm(np.diff(P[:, 4:], axis=0), axis=1) * 30
    assert speed.max() < 1.2 and np.median(speed) > 0.1  # m/s, a slow walk
    turn = rotation_error_deg(P[1:, :4], P[:-1, :4]) * 30
    assert turn.max() < 120                               # deg/s
    assert np.ptp(np.unwrap(np.arctan2(*quat_to_rotmat(P[:, :4])[:, :2, 2].T[::-1]))) > np.radians(60)


def test_vo_relative_poses_consistent_with_absolute_within_noise():
    room = rd.make_room()
    P = rd.trajectory(room, 400, seed=2)
    vo = rd.relative_poses(P, np.random.default_rng(0), sigma_t=0.005, sigma_r_deg=0.1)
    R = quat_to_rotmat(P[:, :4])
    pred = np.einsum("nij,nj->ni", R[:-1], vo[1:, 4:])
    err = pred - np.diff(P[:, 4:], axis=0)
    assert 0.004 < np.sqrt(np.mean(err ** 2)) < 0.006           # sigma_t = 5 mm per axis
    Rrel = np.einsum("nji,njk->nik", R[:-1], R[1:])
    from sasse.pose import rotmat_to_quat
    rerr = rotation_error_deg(vo[1:, :4], rotmat_to_quat(Rrel))
    assert 0.05 < np.median(rerr) < 0.25 and rerr.max() < 0.6   # 0.1 deg per axis-angle draw


def test_two_processes_write_the_same_bytes_as_one(tmp_path, monkeypatch):
    import concurrent.futures

    used = []

    class Spy(concurrent.futures.ProcessPoolExecutor):
        def __init__(self, max_workers=None, **kw):
            used.append(max_workers)
            super().__init__(max_workers=max_workers, **kw)

    kw = dict(n_sequences=2, frames_per_sequence=7, seed=4, size=(160, 120), chunk_size=3)
    rd.render_dataset(tmp_path / "one", n_jobs=1, **kw)
    assert used == []
    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", Spy)
    monkeypatch.setattr(rd, "MIN_FRAMES_PER_PROCESS", 4)      # so that 14 frames use both processes
    rd.render_dataset(tmp_path / "two", n_jobs=2, **kw)
    assert used == [2]
    one = sorted(p.relative_to(tmp_path / "one") for p in (tmp_path / "one").rglob("*") if p.is_file())
    two = sorted(p.relative_to(tmp_path / "two") for p in (tmp_path / "two").rglob("*") if p.is_file())
    assert one == two and len(one) == 2 * (3 * 7 + 1) + 3        # depth too; splits and intrinsics.txt
    for f in one:
        assert (tmp_path / "one" / f).read_bytes() == (tmp_path / "two" / f).read_bytes(), f


def test_render_dataset_rejects_bad_counts(tmp_path):
    for bad in (dict(n_jobs=0), dict(n_sequences=0), dict(frames_per_sequence=1.5), dict(chunk_size=True)):
        with pytest.raises(ValueError, match=r"must be an integer >= 1, got"):
            rd.render_dataset(tmp_path, **{"n_sequences": 1, "frames_per_sequence": 2, **bad})


def test_photometric_variation_is_within_its_stated_ranges():
    flat = np.full((120, 160, 3), 128, np.uint8)
    gains, noise = [], []
    for i in range(40):
        out = rd._photometric(flat, rd._frame_rng(0, 1, i)).astype(float)
        gains.append(out.mean() / 128)
        noise.append(out.std())
        assert np.array_equal(out[..., 0], out[..., 2])      # one noise draw per pixel for all channels
    assert 0.74 < min(gains) and max(gains) < 1.26 and np.ptp(gains) > 0.2   # exposure in [0.75, 1.25]
    assert max(noise) < 2.8 and np.median(noise) > 0.3                      # sigma 2 before blur and gain


def test_hall_is_another_kind_of_scene():
    hall, room = rd.make_hall(), rd.make_room()
    (x0, y0, z0), (x1, y1, z1) = hall.bounds
    assert (x1 - x0, y1 - y0) == (24.0, 12.0)           # at least 20 x 10 m
    # a different texture set: no hall texture is one of the room's
    room_tex = {t.tobytes() for t in (p.texture for p in room.planes)}
    assert not any(p.texture.tobytes() in room_tex for p in hall.planes)
    assert len({p.texture.tobytes() for p in hall.planes}) >= 25
    # every surface lies inside the hall
    pts = np.concatenate([p.corners() for p in hall.planes])
    assert pts.min(0).tolist() == [0, 0, 0] and np.all(pts.max(0) <= [24, 12, 4])
    assert rd.scene_spec("hall") is rd.SCENES["hall"]
    with pytest.raises(ValueError, match=r"scene must be one of \('room', 'hall'\), got 'cave'"):
        rd.scene_spec("cave")


def test_hall_trajectory_turns_over_the_whole_yaw_circle_inside_the_hall():
    hall = rd.make_hall()
    P = rd.hall_trajectory(hall, 600, seed=2)
    assert np.all((P[:, 4] > 1.5) & (P[:, 4] < 22.5) & (P[:, 5] > 1.5) & (P[:, 5] < 10.5))
    assert np.all((P[:, 6] > 1.3) & (P[:, 6] < 1.9))
    # the pillars (0.6 m squares) are never entered
    for x in np.linspace(24 / 5, 4 * 24 / 5, 4):
        for y in (6 - 1.6, 6 + 1.6):
            assert np.all(np.maximum(np.abs(P[:, 4] - x), np.abs(P[:, 5] - y)) > 0.3 + 0.2)
    speed = np.linalg.norm(np.diff(P[:, 4:], axis=0), axis=1) * 10
    assert 0.5 < np.median(speed) < 1.6                 # m/s at 10 Hz, a walk
    fwd = quat_to_rotmat(P[:, :4])[:, :, 2]
    yaw = np.degrees(np.arctan2(fwd[:, 1], fwd[:, 0]))
    hist = np.histogram(yaw, bins=12, range=(-180, 180))[0]
    assert (hist > 0).all()                             # every 30° sector of yaw is seen
    covered = np.ptp(np.unwrap(np.radians(yaw)))
    assert covered > 2 * np.pi                          # at least one whole turn in 60 s


def test_hall_renders_deterministically_in_the_7scenes_layout(tmp_path):
    a = rd.render_dataset(tmp_path / "a", n_sequences=2, frames_per_sequence=3, seed=4, scene="hall",
                          size=(160, 120))
    b = rd.render_dataset(tmp_path / "b", n_sequences=2, frames_per_sequence=3, seed=4, scene="hall",
                          size=(160, 120))
    for f in sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file()):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    ds = load_7scenes(a)
    assert len(ds.split("train")) == 3 and ds.poses[:, 4].max() > 3
    room = rd.render_dataset(tmp_path / "r", n_sequences=2, frames_per_sequence=3, seed=4, size=(160, 120))
    assert (room / "seq-01" / "frame-000000.color.png").read_bytes() != \
        (a / "seq-01" / "frame-000000.color.png").read_bytes()


# ------------------------------------------------------------------ other cameras
CAMERAS = ["OPENCV 640 480 525 525 319.5 239.5 -0.25 0.05 0 0",
           "OPENCV 800 600 700 690 402 297 -0.12 0.01 0.002 -0.001",
           "RADIAL 640 480 500 320 240 0.1 -0.02",
           "PINHOLE 640 480 630 525 319.5 239.5",
           "SIMPLE_PINHOLE 800 600 820.3125 399.5 299.5"]


def _cv_project(camera, point_cam):
    """OpenCV's projection of a camera-frame point (the reference, not sasse's)."""
    import cv2

    p = camera.params
    K = np.array(camera.K, float)
    dist = {"OPENCV": lambda: p[4:8], "RADIAL": lambda: [p[3], p[4], 0, 0],
            "SIMPLE_RADIAL": lambda: [p[3], 0, 0, 0]}.get(camera.model, lambda: [0, 0, 0, 0])()
    uv, _ = cv2.projectPoints(np.asarray(point_cam, float).reshape(1, 1, 3), np.zeros(3), np.zeros(3), K,
                              np.asarray(dist, float))
    return uv.reshape(2)


@pytest.mark.parametrize("line", CAMERAS)
def test_a_marker_lands_where_opencv_projects_it_through_the_camera(line):
    """A small white square seen through each camera, at the centre and towards the
    corners (where the distortion moves it by tens of pixels): the centroid of its
    pixels is cv2.projectPoints of its centre, within the pinhole renderer's 0.6 px."""
    from sasse._core.camera import Camera

    camera = Camera.parse(line)
    R, C = rd.camera_rotation(np.radians(90)), np.zeros(3)       # camera x = world x, y = -world z, z = world y
    moved = 0.0
    for x, z in ((0.0, 0.0), (1.55, 1.1), (-1.6, -1.15), (1.6, -1.1), (-1.2, 0.9)):
        center = np.array([x, 3.0, z])
        img = rd.render_camera(_square_room(center, size=0.035), R, C, camera)
        assert img.shape == (camera.height, camera.width, 3)
        ys, xs = np.nonzero(img[..., 0] > 128)
        pc = R.T @ (center - C)
        want = _cv_project(camera, pc)
        if not (8 < want[0] < camera.width - 8 and 8 < want[1] < camera.height - 8):
            assert xs.size == 0 or not (8 < xs.mean() < camera.width - 8)
            continue
        w = img[ys, xs, 0].astype(float)
        got = np.array([(xs * w).sum() / w.sum(), (ys * w).sum() / w.sum()])
        # 0.6 px: the pinhole renderer's own rasterization of a few-pixel square (its
        # pinhole test's bound); the remap through the distortion adds < 0.05 px to it
        assert xs.size > 12 and np.abs(got - want).max() < 0.6, (center, got, want)
        np.testing.assert_allclose(camera.project(pc[None])[0], want, atol=1e-6)
        moved = max(moved, float(np.abs(want - np.array(camera.K)[:2] @ np.r_[pc / pc[2]]).max()))
    if camera.has_distortion:
        assert moved > 5                                          # the distortion really moved the markers


def test_depth_through_a_distorted_camera_is_the_camera_z():
    """A fronto-parallel wall 3 m away: camera-z is 3 m at every pixel it covers, distorted or not."""
    from sasse._core.camera import Camera

    camera = Camera.parse(CAMERAS[0])
    tex = np.full((8, 8, 3), 200, np.uint8)
    wall = rd.Room([rd.Plane(np.array([-20.0, 3.0, -20.0]), np.array([40.0, 0, 0]), np.array([0, 0, 40.0]), tex)],
                   ((0, 0, 0), (1, 1, 1)))
    img, z = rd.render_camera(wall, rd.camera_rotation(np.radians(90)), np.zeros(3), camera, return_depth=True)
    assert z.shape == (480, 640) and np.abs(z - 3.0).max() < 1e-5
    assert img[2:-2, 2:-2, 0].min() == 200 and img[2:-2, 2:-2, 0].max() == 200    # the canvas covers the border


def test_render_dataset_through_a_camera_writes_it_for_the_loader(tmp_path):
    from sasse._core.camera import Camera

    base = rd.render_dataset(tmp_path / "native", n_sequences=2, frames_per_sequence=3, seed=4)
    out = rd.render_dataset(tmp_path / "opencv", n_sequences=2, frames_per_sequence=3, seed=4, camera=CAMERAS[1],
                            depth=True)
    ds, ref = load_7scenes(out), load_7scenes(base)
    want = Camera.parse(CAMERAS[1])
    assert (out / "camera.txt").read_text().splitlines()[1] == want.to_string()
    assert ds.intrinsics["model"] == "OPENCV" and ds.intrinsics["params"] == list(want.params)
    assert (ds.intrinsics["width"], ds.intrinsics["height"], ds.intrinsics["fx"]) == (800, 600, 700.0)
    np.testing.assert_array_equal(ds.poses, ref.poses)              # the same trajectory and frames
    import cv2

    assert cv2.imread(str(ds.image_paths[0])).shape == (600, 800, 3)
    assert cv2.imread(str(ds.image_paths[0]).replace(".color.", ".depth."), cv2.IMREAD_UNCHANGED).shape == (600, 800)
    assert not (base / "camera.txt").exists()                       # the built-in camera: as before
    # the test trajectory alone: the same test frames, byte for byte
    only = rd.render_dataset(tmp_path / "test-only", n_sequences=2, frames_per_sequence=3, seed=4,
                             camera=CAMERAS[1], splits=("test",))
    t = load_7scenes(only)
    assert (t.splits == "test").all() and len(t) == 3
    assert [p.read_bytes() for p in t.image_paths] == [p.read_bytes() for p in ds.split("test").image_paths]


def test_render_dataset_refuses_a_bad_camera_before_writing(tmp_path):
    with pytest.raises(ValueError, match=r"camera: camera model 'PINHOL' is not a COLMAP camera model"):
        rd.render_dataset(tmp_path / "a", n_sequences=1, frames_per_sequence=1, camera="PINHOL 640 480 5 5 3 3")
    with pytest.raises(ValueError, match=r"camera: PINHOLE principal point cy = 900 lies outside the 640 x 480 image"):
        rd.render_dataset(tmp_path / "a", n_sequences=1, frames_per_sequence=1,
                          camera="PINHOLE 640 480 500 500 320 900")
    with pytest.raises(ValueError, match=r"size \(640, 480\) contradicts the camera's 800 x 600"):
        rd.render_dataset(tmp_path / "a", n_sequences=1, frames_per_sequence=1, camera=CAMERAS[1], size=(640, 480))
    with pytest.raises(ValueError, match=r"splits must be a non-empty subset of \('train', 'test'\), got \('val',\)"):
        rd.render_dataset(tmp_path / "a", n_sequences=1, frames_per_sequence=1, splits=("val",))
    assert not (tmp_path / "a").exists()


def test_the_loader_refuses_a_camera_file_that_contradicts_the_intrinsics(tmp_path):
    from sasse.datasets.base import DatasetError

    out = rd.render_dataset(tmp_path / "s", n_sequences=2, frames_per_sequence=1, seed=1, camera=CAMERAS[3])
    assert load_7scenes(out).intrinsics["fx"] == 630.0
    (out / "intrinsics.txt").write_text("525 525 319.5 239.5 640 480\n")
    with pytest.raises(DatasetError, match=r"camera.txt: fx = 630 contradicts intrinsics.txt's 525"):
        load_7scenes(out)
    (out / "camera.txt").write_text("PINHOLE 640 480 525 525 319.5 239.5 7\n")
    with pytest.raises(DatasetError, match=r"camera.txt: PINHOLE needs 4 parameters \(fx, fy, cx, cy\), got 5"):
        load_7scenes(out)
    (out / "camera.txt").write_text("# nothing\n")
    with pytest.raises(DatasetError, match=r"camera.txt: expected one line 'MODEL WIDTH HEIGHT PARAMS...', found 0"):
        load_7scenes(out)


def test_sasse_render_camera_that_does_not_parse_is_one_line_and_exit_2(tmp_path, capsys):
    from sasse.cli import main

    out = tmp_path / "scene"
    assert main(["render", str(out), "--frames", "1", "--sequences", "1", "--camera", "OPENCV 640 480 525"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--camera: OPENCV needs 8 parameters (fx, fy, cx, cy, k1, k2, p1, p2), got 1" in err[0]
    assert "Traceback" not in err[0] and not out.exists()
    assert main(["render", str(out), "--frames", "1", "--sequences", "1", "--camera", "PINHOLE 64 48 50 50 32"]) == 2
    assert "--camera: PINHOLE needs 4 parameters" in capsys.readouterr().err


def test_the_crop_camera_of_the_cameras_study_is_a_crop_resized():
    """The study's 'crop' camera images what cropping the central 0.8 of a native frame
    and resizing it to 800 x 600 (cv2.resize) shows: a marker lands at the same pixel."""
    import cv2

    from sasse._core.camera import Camera
    from sasse.experiments.cameras import query_cameras

    native = Camera("PINHOLE", 640, 480, [525.0, 525.0, 319.5, 239.5])
    cams = query_cameras(native)
    assert set(cams) == {"native", "crop", "fx-ne-fy", "opencv"}
    assert cams["fx-ne-fy"] == "PINHOLE 640 480 630 525 319.5 239.5"
    assert Camera.parse(cams["opencv"]).params[4:] == [-0.25, 0.05, 0.0, 0.0]
    crop = Camera.parse(cams["crop"])
    assert (crop.width, crop.height, crop.fx) == (800, 600, 525.0 * 1.5625)
    R, C = rd.camera_rotation(np.radians(90)), np.zeros(3)
    for x, z in ((0.3, 0.2), (-0.9, -0.6)):
        room = _square_room(np.array([x, 3.0, z]), size=0.05)
        big = cv2.resize(rd.render_camera(room, R, C, native)[48:432, 64:576], (800, 600),
                         interpolation=cv2.INTER_LINEAR)
        own = rd.render_camera(room, R, C, crop)
        cent = [np.array([(np.nonzero(im[..., 0] > 128)[k]).mean() for k in (1, 0)]) for im in (big, own)]
        assert np.abs(cent[0] - cent[1]).max() < 0.8          # both within the renderer's rasterization


def test_the_cameras_study_needs_a_built_in_scene(tmp_path):
    from sasse.experiments.cameras import built_in_scene

    out = rd.render_dataset(tmp_path / "s", n_sequences=2, frames_per_sequence=2, seed=0, size=(64, 48))
    assert built_in_scene(load_7scenes(out)) == ("room", 2, 2)
    with pytest.raises(ValueError, match=r"not a built-in scene rendered with seed 3"):
        built_in_scene(load_7scenes(out), seed=3)


def test_the_cameras_experiment_says_not_run_without_a_built_in_scene(tmp_path):
    from sasse.experiments import Context, run_context
    from sasse.synthetic import make_scene

    s = make_scene(120, 40, d=16, seed=3)
    ctx = Context.from_descriptors(s.X_train, s.poses_train, s.X_test, s.poses_test, seeds=1, quick=True,
                                   log=lambda m: None)
    sec = run_context("cameras", ctx, tmp_path)["sections"]["cameras"]
    assert sec.data["rows"] == [] and "Not run: " in sec.markdown(tmp_path)


def test_sasse_render_writes_depth_beside_every_colour_frame_by_default(tmp_path, capsys):
    """As 7-Scenes has them: a uint16 millimetre depth PNG beside each colour image, the
    camera-z of the analytic renderer (render(..., return_depth=True)) at each pixel."""
    import cv2

    from sasse.cli import main

    out = tmp_path / "scene"
    assert main(["render", str(out), "--frames", "2", "--sequences", "2", "--jobs", "1", "-q"]) == 0
    assert "colour and depth" in capsys.readouterr().out
    colour = sorted(out.rglob("*.color.png"))
    assert len(colour) == 4
    for c in colour:
        d = c.with_name(c.name.replace(".color.png", ".depth.png"))
        z = cv2.imread(str(d), cv2.IMREAD_UNCHANGED)
        assert z is not None and z.dtype == np.uint16 and z.shape == (rd.HEIGHT, rd.WIDTH), d
    # the first frame's depth is the renderer's z-buffer in millimetres (an independent render)
    ds = load_7scenes(out)
    assert ds.info["depth_frames"] == 4
    i = next(k for k, p in enumerate(ds.image_paths) if str(p).endswith("seq-01/frame-000000.color.png"))
    pose = ds.poses[i]
    _, zbuf = rd.render(rd.make_room(seed=0), quat_to_rotmat(pose[:4]), pose[4:], return_depth=True)
    want = np.where(np.isfinite(zbuf) & (zbuf > 0), np.round(zbuf.astype(np.float64) * 1000), rd.DEPTH_INVALID)
    got = cv2.imread(str(out / "seq-01" / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float64)
    # the pose file is read back at 1e-6 precision: a few edge pixels may switch surface
    assert np.mean(np.abs(got - want) <= 1) > 0.99


def test_sasse_render_no_depth_leaves_them_out_and_keeps_the_colour_bytes(tmp_path, capsys):
    from sasse.cli import main

    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["render", str(a), "--frames", "2", "--sequences", "2", "--jobs", "1", "-q", "--no-depth"]) == 0
    assert "(colour)" in capsys.readouterr().out
    assert main(["render", str(b), "--frames", "2", "--sequences", "2", "--jobs", "1", "-q"]) == 0
    assert not list(a.rglob("*.depth.png")) and len(list(b.rglob("*.depth.png"))) == 4
    assert load_7scenes(a).info["depth_frames"] == 0
    for c in sorted(a.rglob("*.color.png")):
        assert c.read_bytes() == (b / c.relative_to(a)).read_bytes(), c


def test_render_dataset_writes_depth_by_default(tmp_path):
    out = rd.render_dataset(tmp_path / "s", n_sequences=2, frames_per_sequence=1, seed=0, size=(64, 48))
    assert len(list(out.rglob("*.depth.png"))) == 2
    out = rd.render_dataset(tmp_path / "n", n_sequences=2, frames_per_sequence=1, seed=0, size=(64, 48), depth=False)
    assert not list(out.rglob("*.depth.png"))
