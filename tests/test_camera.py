"""The camera table (cpp/include/sasse/camera.hpp, bound as sasse._core.camera) against
pycolmap's table, OpenCV's projection and undistortion, closed forms and round trips;
every validation case with its exception type, field and message."""
import re

import cv2
import numpy as np
import pytest

from sasse._core import camera as cam

MODELS = [row["name"] for row in cam.models()]
#: OpenCV's coefficients (k1, k2, p1, p2) of each COLMAP parameter name (COLMAP's
#: SIMPLE_RADIAL k is OpenCV's k1).
CV_NAMES = {"k": "k1", "k1": "k1", "k2": "k2", "p1": "p1", "p2": "p2"}


def names(model):
    return cam.camera_model(model)["params_info"].replace(" ", "").split(",")


def cv_coefficients(model, params):
    """(K, dist) of OpenCV for a camera of the table, from its parameter names alone."""
    p = dict(zip(names(model), params))
    fx, fy = p.get("fx", p.get("f")), p.get("fy", p.get("f"))
    K = np.array([[fx, 0, p["cx"]], [0, fy, p["cy"]], [0, 0, 1.0]])
    dist = np.zeros(4)
    for name, v in p.items():
        if name in CV_NAMES:
            dist[["k1", "k2", "p1", "p2"].index(CV_NAMES[name])] = v
    return K, dist


def sample_params(model, rng, distortion=0.05):
    out = []
    for name in names(model):
        out.append({"f": 500.0, "fx": 480.0, "fy": 520.0, "cx": 320.5, "cy": 239.5}.get(name)
                   or rng.uniform(-distortion, distortion) * (0.2 if name in ("p1", "p2", "k2") else 1.0))
    return out


def test_table_matches_pycolmap():
    pycolmap = pytest.importorskip("pycolmap")
    ref = {int(m): m.name for m in pycolmap.CameraModelId.__members__.values() if int(m) >= 0}
    rows = cam.models()
    assert [r["id"] for r in rows] == list(range(len(rows)))
    assert {**{r["id"]: r["name"] for r in rows}, **cam.unsupported_models()} == ref
    assert not set(r["id"] for r in rows) & set(cam.unsupported_models())
    for r in rows:
        c = pycolmap.Camera.create_from_model_id(1, getattr(pycolmap.CameraModelId, r["name"]), 100.0, 10, 10)
        assert c.params.size == r["num_params"], r["name"]
        assert c.params_info.replace(" ", "") == r["params_info"].replace(" ", ""), r["name"]
        assert cam.camera_model(r["id"]) == cam.camera_model(r["name"]) == r


@pytest.mark.parametrize("model", MODELS)
def test_projection_matches_opencv_and_the_pinhole_closed_form(model):
    rng = np.random.default_rng(1)
    params = sample_params(model, rng)
    c = cam.Camera(model, 640, 480, params)
    X = np.column_stack([rng.uniform(-1.5, 1.5, (200, 2)), rng.uniform(1.5, 6, 200)])
    K, dist = cv_coefficients(model, params)
    ref, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, dist)
    np.testing.assert_allclose(c.project(X), ref.reshape(-1, 2), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(c.K, K)
    if not c.has_distortion:                        # u = fx X/Z + cx, v = fy Y/Z + cy
        np.testing.assert_allclose(c.project(X), np.column_stack([K[0, 0] * X[:, 0] / X[:, 2] + K[0, 2],
                                                                  K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]]),
                                   rtol=0, atol=1e-10)
    behind = c.project([[0.1, 0.2, 0.0], [0.1, 0.2, -1.0], [0.0, 0.0, 1.0]])
    assert np.isnan(behind[:2]).all() and np.allclose(behind[2], K[:2, 2])


@pytest.mark.parametrize("model", MODELS)
def test_undistortion_matches_opencv_and_inverts_the_projection(model):
    rng = np.random.default_rng(2)
    params = sample_params(model, rng, distortion=0.15)
    c = cam.Camera(model, 640, 480, params)
    px = np.column_stack([rng.uniform(0, 640, 300), rng.uniform(0, 480, 300)])
    K, dist = cv_coefficients(model, params)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-13)   # to convergence (5 steps by default)
    ref = cv2.undistortPoints(px.reshape(-1, 1, 2), K, dist, R=None, P=None, criteria=crit).reshape(-1, 2)
    np.testing.assert_allclose(c.normalized_of_pixels(px), ref, rtol=0, atol=1e-9)
    refK = cv2.undistortPoints(px.reshape(-1, 1, 2), K, dist, R=None, P=K, criteria=crit).reshape(-1, 2)
    np.testing.assert_allclose(c.undistort(px), refK, rtol=0, atol=1e-6)
    # round trips: pixels -> rays -> pixels, and points -> pixels -> rays
    np.testing.assert_allclose(c.pixels_of_normalized(c.normalized_of_pixels(px)), px, rtol=0, atol=1e-8)
    X = np.column_stack([rng.uniform(-1, 1, (100, 2)), rng.uniform(2, 5, 100)])
    np.testing.assert_allclose(c.normalized_of_pixels(c.project(X)), X[:, :2] / X[:, 2:], rtol=0, atol=1e-11)


def test_undistortion_beyond_the_fold_is_nan_not_a_wrong_point():
    # s(r) = 1 - 0.5 r^2: r s(r) peaks at r = sqrt(2/3), distorted radius 0.544; a pixel
    # further out has no undistorted point on this side of the fold (x = -1.65 maps to
    # 0.6 through s < 0: another ray).
    c = cam.Camera("SIMPLE_RADIAL", 640, 480, [100.0, 320.0, 240.0, -0.5])
    out = c.normalized_of_pixels([[320 + 100 * 0.6, 240.0], [320 + 100 * 0.3, 240.0], [np.nan, 1.0]])
    assert np.isnan(out[0]).all() and np.isnan(out[2]).all()
    r = out[1, 0]
    assert abs(r * (1 - 0.5 * r * r) - 0.3) < 1e-12 and out[1, 1] == 0


def test_parse_round_trip_and_hloc_query_lines():
    line = "query/seq1/0001.jpg SIMPLE_RADIAL 1024 768 868.99 512 384 -0.0143"
    c = cam.Camera.parse(line.split(maxsplit=1)[1])
    assert (c.model, c.model_id, c.width, c.height, c.params) == ("SIMPLE_RADIAL", 2, 1024, 768,
                                                                  [868.99, 512.0, 384.0, -0.0143])
    assert (c.fx, c.fy, c.cx, c.cy) == (868.99, 868.99, 512.0, 384.0)
    for model in MODELS:
        p = sample_params(model, np.random.default_rng(3))
        c = cam.Camera(model, 640, 480, [v + 1e-13 for v in p])
        assert cam.Camera.parse(c.to_string()) == c and cam.Camera.parse(str(c)).params == c.params
    assert cam.Camera.parse("  PINHOLE\t640 480 +500 5e2 320 240 ").params == [500.0, 500.0, 320.0, 240.0]
    import pickle

    c = cam.Camera("OPENCV", 641, 479, [500.1, 499.9, 320.3, 240.7, -0.1, 0.01, 1e-3, -2e-3])
    assert pickle.loads(pickle.dumps(c)) == c                     # for process pools
    assert cam.Camera.from_model_id(1, 640, 480, [500, 500, 320, 240]) == cam.Camera.parse("PINHOLE 640 480 500 500 320 240")


SUPPORTED = "supported: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV"
BAD = [
    (("EQUIRECTANGULAR", 640, 480, [640, 480]), "model", "camera model EQUIRECTANGULAR is not supported; " + SUPPORTED),
    (("THIN_PRISM_FISHEYE", 640, 480, [1] * 12), "model", "THIN_PRISM_FISHEYE is not supported"),
    (("FOV", 640, 480, [500, 500, 320, 240, 0.1]), "model", "FOV is not supported"),
    (("BROWN", 640, 480, [500]), "model", "camera model 'BROWN' is not a COLMAP camera model; " + SUPPORTED),
    (("PINHOLE", 640, 480, [500, 500, 320]), "parameters", r"PINHOLE needs 4 parameters \(fx, fy, cx, cy\), got 3"),
    (("PINHOLE", 0, 480, [500, 500, 320, 240]), "width", r"width must be in \[1, 2147483647\] pixels, got 0"),
    (("PINHOLE", 2 ** 31, 480, [500, 500, 320, 240]), "width", r"width must be in \[1, 2147483647\] pixels, got 2147483648"),
    (("PINHOLE", 640, 2 ** 70, [500, 500, 320, 240]), "height", r"height must be in \[1, 2147483647\]"),
    (("PINHOLE", 640, -3, [500, 500, 320, 240]), "height", "got -3"),
    (("SIMPLE_PINHOLE", 640, 480, [-500, 320, 240]), "f", "SIMPLE_PINHOLE focal length f must be > 0, got -500"),
    (("PINHOLE", 640, 480, [500, 0, 320, 240]), "fy", "focal length fy must be > 0, got 0"),
    (("PINHOLE", 640, 480, [np.nan, 500, 320, 240]), "fx", "parameter fx must be finite, got nan"),
    (("PINHOLE", 640, 480, [1e30, 500, 320, 240]), "fx",
     r"focal length fx = 1e\+30 is not plausible for a 640 x 480 image: expected 0.64 to 640000 pixels"),
    (("PINHOLE", 640, 480, [0.1, 500, 320, 240]), "fx", "fx = 0.1 is not plausible"),
    (("OPENCV", 640, 480, [500, 500, np.inf, 240, 0, 0, 0, 0]), "cx", "parameter cx must be finite, got inf"),
    (("RADIAL", 640, 480, [500, 320, 240, 0.1, -np.inf]), "k2", "parameter k2 must be finite, got -inf"),
    (("PINHOLE", 640, 480, [500, 500, 700, 240]), "cx",
     r"PINHOLE principal point cx = 700 lies outside the 640 x 480 image: expected 0 to 640 pixels"),
    (("OPENCV", 640, 480, [500, 500, 320, -0.5, 0, 0, 0, 0]), "cy",
     r"OPENCV principal point cy = -0.5 lies outside the 640 x 480 image: expected 0 to 480 pixels"),
    (("SIMPLE_RADIAL", 64, 48, [50, 64.01, 24, 0.1]), "cx", r"principal point cx = 64.01 lies outside the 64 x 48"),
]


@pytest.mark.parametrize("args, field, msg", BAD, ids=[m for _, _, m in BAD])
def test_invalid_cameras_are_refused_naming_the_field(args, field, msg):
    with pytest.raises(cam.CameraError, match=msg) as e:
        cam.Camera(*args)
    assert e.value.field == field and isinstance(e.value, ValueError)
    # the same through the one-line parser (sizes beyond int64 aside)
    if isinstance(args[2], int) and abs(args[2]) < 2 ** 63:
        line = " ".join([args[0], str(args[1]), str(args[2])] + [repr(float(v)) for v in args[3]])
        with pytest.raises(cam.CameraError, match=msg):
            cam.Camera.parse(line)


def test_model_ids_and_bad_lines():
    with pytest.raises(cam.CameraError, match=re.escape("camera model EQUIRECTANGULAR (COLMAP id 17) is not "
                                                        "supported; " + SUPPORTED)):
        cam.Camera.from_model_id(17, 640, 480, [640, 480])
    with pytest.raises(cam.CameraError, match="camera model id 99 is not a COLMAP camera model"):
        cam.camera_model(99)
    with pytest.raises(cam.CameraError, match="camera model id -1 is not a COLMAP"):
        cam.camera_model(2 ** 40)
    with pytest.raises(cam.CameraError, match=r"expected 'MODEL WIDTH HEIGHT PARAMS...', found 'PINHOLE 640'"):
        cam.Camera.parse("PINHOLE 640")
    with pytest.raises(cam.CameraError, match="width must be an integer, got '640.5'"):
        cam.Camera.parse("PINHOLE 640.5 480 500 500 320 240")
    with pytest.raises(cam.CameraError, match="camera parameter 2 is not a number: 'x'"):
        cam.Camera.parse("PINHOLE 640 480 500 x 320 240")
    with pytest.raises(cam.CameraError, match=r"width must be in \[1, 2147483647\] pixels, got 99999999999999999999"):
        cam.Camera.parse("PINHOLE 99999999999999999999 480 500 500 320 240")
    with pytest.raises(TypeError, match="width must be an int, got float"):
        cam.Camera("PINHOLE", 640.0, 480, [500, 500, 320, 240])
    with pytest.raises(ValueError, match=r"points must have shape \(n, 3\), got \(4, 2\)"):
        cam.Camera("PINHOLE", 640, 480, [500, 500, 320, 240]).project(np.zeros((4, 2)))


def test_a_principal_point_on_the_image_border_is_accepted():
    """[0, width] x [0, height] holds both conventions (OpenCV's pixel centres at integers, COLMAP's at +0.5)."""
    for cx, cy in ((0.0, 0.0), (640.0, 480.0), (-0.0, 479.5)):
        c = cam.Camera("PINHOLE", 640, 480, [500.0, 500.0, cx, cy])
        assert (c.cx, c.cy) == (cx, cy)
