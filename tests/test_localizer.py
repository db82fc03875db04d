"""Image -> pose: Localizer fit / save / load / localize, model-file sections, CLI."""
import cv2
import numpy as np
import pytest

import sasse
from sasse import _core
from sasse.cli import main
from sasse.features import FisherVector, ImageDescriptor, ImageReadError, LocalFeatures, VLAD
from sasse.model_io import describe

from sasse.synthetic import crop
from sasse.synthetic import textured_canvas as make_canvas


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Crops of one textured canvas; the pose is the crop offset (metres = px / 100)."""
    canvas = make_canvas(5, 420, 560)
    rng = np.random.default_rng(0)
    xy = rng.integers(0, [400, 300], size=(90, 2))
    imgs = [crop(canvas, int(x), int(y)) for x, y in xy]
    poses = np.zeros((len(xy), 7))
    poses[:, 0] = 1.0
    poses[:, 4:6] = xy / 100.0
    d = tmp_path_factory.mktemp("scene")
    paths = []
    for i, im in enumerate(imgs[:4]):
        p = d / f"q{i}.png"
        cv2.imwrite(str(p), np.dstack([im] * 3))      # colour files
        paths.append(str(p))
    return imgs, poses, paths


@pytest.fixture(scope="module", params=["orb-vlad", "sift-fisher"])
def fitted(request, scene):
    imgs, poses, _ = scene
    if request.param == "orb-vlad":
        desc = ImageDescriptor(LocalFeatures("orb", 300, orb_levels=5), VLAD(n_clusters=8))
    else:
        desc = ImageDescriptor(LocalFeatures("sift", 150), FisherVector(n_components=2))
    est = sasse.SASSE(r=7, encoding="continuous", alpha=1e-3, random_state=0)
    return sasse.Localizer.fit(imgs[:70], poses[:70], desc, est)


def test_localizer_fits_and_beats_the_mean_pose(fitted, scene):
    imgs, poses, _ = scene
    pred = np.array([r.pose for r in fitted.localize(imgs[70:])])
    err = np.linalg.norm(pred[:, 4:] - poses[70:, 4:], axis=1)
    base = np.linalg.norm(poses[70:, 4:] - poses[:70, 4:].mean(0), axis=1)
    assert np.median(err) < 0.8 * np.median(base)


def test_save_load_round_trip(fitted, scene, tmp_path, capsys):
    imgs, _, paths = scene
    path = fitted.save(tmp_path / "m.sasse")
    m = sasse.Model.load(path)
    kind = fitted.descriptor.kind
    tag = {"vlad": "VLAD", "fisher": "FISH"}[kind]
    assert m.descriptor_kind == kind and set(m.extra_sections) == {tag}
    assert m.metadata["descriptor"]["kind"] == kind
    loc = sasse.Localizer.load(path)
    assert loc.descriptor.local.params() == fitted.descriptor.local.params()
    # the descriptor is computed as at training time: same pose as the in-memory model
    for im in imgs[70:74]:
        np.testing.assert_allclose(loc.localize(im).pose, fitted.localize(im).pose, atol=1e-6)
        # ... and the pose of the global descriptor computed apart
        np.testing.assert_allclose(loc.localize(im).pose, m.predict(fitted.descriptor.compute(im)), atol=1e-6)
    # a path (colour PNG) and its array give the same pose; a list gives the singles
    batch = loc.localize(paths)
    assert isinstance(batch, list) and len(batch) == len(paths)
    for p, b in zip(paths, batch):
        np.testing.assert_allclose(loc.localize(p).pose, b.pose, atol=1e-6)
    np.testing.assert_allclose(loc.localize(paths[0]).pose, loc.localize(cv2.imread(paths[0])).pose, atol=1e-6)
    # storage counts the codebook / GMM
    st = loc.storage_bytes()
    assert st["descriptor"] == len(m.extra_sections[tag]) - 24
    assert st["total"] == m.storage_bytes()["total"] + st["descriptor"]
    assert loc.storage_bytes(as_float64=True)["descriptor"] == 2 * st["descriptor"]
    assert describe(path)["extra_sections"] == {tag: len(m.extra_sections[tag])}
    # sasse info counts the descriptor section next to the pose model
    from sasse.cli import main

    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    want = m.storage_bytes()["total"] + st["descriptor"]
    assert want == st["total"] == describe(path)["storage_bytes"]["total"]
    assert f"storage {want:,} bytes of parameters at float16" in out and "decoder sign" in out


def test_cpp_vlad_encoder_from_the_model_file(fitted, scene, tmp_path):
    imgs, _, _ = scene
    if fitted.descriptor.kind != "vlad":       # a Fisher model has no VLAD section
        with pytest.raises(ValueError, match="model has no VLAD section"):
            _core.VladEncoder.from_model(fitted.core)
        return
    path = fitted.save(tmp_path / "v.sasse", dtype="float32")
    m = sasse.Model.load(path)
    enc = _core.VladEncoder.from_model(m)
    np.testing.assert_array_equal(enc.codebook, fitted.descriptor.aggregator.codebook_)
    assert (enc.local, enc.max_features, enc.orb_levels, enc.dim) == (2, 300, 5, m.dim)
    loc = fitted.descriptor.local.compute(imgs[80])
    # local descriptors -> pose with only the C++ objects
    np.testing.assert_allclose(m.predict(enc.encode(loc)), sasse.Localizer.load(path).localize(imgs[80]).pose,
                               atol=1e-6)


def test_external_descriptors_model_and_cli(tmp_path, capsys):
    rng = np.random.default_rng(1)
    X = rng.random((60, 12))
    poses = np.zeros((60, 7))
    poses[:, 0] = 1
    poses[:, 4:] = X[:, :3]
    est = sasse.SASSE(r=7, encoding="continuous", random_state=0).fit(X, poses)
    loc = sasse.Localizer(est)
    path = loc.save(tmp_path / "ext.sasse")
    loaded = sasse.Localizer.load(path)
    assert loaded.descriptor_kind == "external" and sasse.load(path).model.descriptor_kind == "external"
    with pytest.raises(ValueError, match="external descriptors"):
        loaded.localize(np.zeros((10, 10), np.uint8))
    np.save(tmp_path / "X.npy", X[:3])
    want = np.array([r.pose for r in loaded.localize(X[:3])])
    np.testing.assert_allclose(want, sasse.Model.load(path).predict_batch(X[:3].astype(np.float32)))
    assert main(["localize", str(path), "--descriptors", str(tmp_path / "X.npy")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 4
    np.testing.assert_allclose([float(t) for t in out[1].split()[1:]], want[0], atol=1e-6)
    np.save(tmp_path / "bad.npy", X[:3, :5])
    assert main(["localize", str(path), "--descriptors", str(tmp_path / "bad.npy")]) == 2
    assert r"must have shape (n, 12), got (3, 5)" in capsys.readouterr().err


def test_cli_localize_images(fitted, scene, tmp_path, capsys):
    _, _, paths = scene
    path = fitted.save(tmp_path / "m.sasse")
    assert main(["localize", str(path), *paths[:2]]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("#") and lines[1].split()[0] == paths[0] and len(lines) == 3
    loc = sasse.Localizer.load(path)
    np.testing.assert_allclose([float(t) for t in lines[2].split()[1:]], loc.localize(paths[1]).pose, atol=1e-5)
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"nope")
    assert main(["localize", str(path), str(bad)]) == 2
    assert "bad.png: cannot read image" in capsys.readouterr().err
    with pytest.raises(ImageReadError):
        loc.localize(bad)


def test_descriptor_dimension_must_match_the_model():
    rng = np.random.default_rng(0)
    X = rng.random((40, 16))
    P = np.zeros((40, 7))
    P[:, 0] = 1
    P[:, 4:] = X[:, :3]
    est = sasse.SASSE(r=7, encoding="continuous").fit(X, P)
    desc = ImageDescriptor(LocalFeatures("orb"), VLAD().set_codebook(np.zeros((8, 256))))
    with pytest.raises(ValueError, match="descriptor dimension must equal the model's d = 16, got 2048"):
        sasse.Localizer(est, desc)


# ------------------------------------------------------------ the typed query path
import copy
import pickle
import re
from pathlib import Path

from sasse import Features, LandmarkQueryOptions, LocalizationResult, LocalizerOptions, RansacOptions
from sasse._core import pose as ap
from sasse._core.camera import Camera, CameraError

HEADERS = Path(__file__).resolve().parents[1] / "cpp" / "include" / "sasse"


def header_fields(header: str, struct: str) -> dict:
    """``name -> default text`` of the data members of ``struct`` in a public header,
    read from the text (independent of the bindings)."""
    text = (HEADERS / header).read_text()
    body = re.search(r"struct " + struct + r" \{(.*?)\n\};", text, re.S).group(1)
    out = {}
    for line in body.splitlines():
        line = line.split("//")[0].strip()
        m = re.match(r"^(?:bool|int|float|double|std::uint64_t|Pose|RansacOptions|LandmarkQueryOptions)\s+(.+);$",
                     line)
        if not m or re.match(r"\w+\s*\(", m.group(1)):       # a member function
            continue
        for decl in m.group(1).split(","):
            name, _, default = decl.partition("=")
            out[name.strip()] = default.strip() or None
    return out


def _value(text):
    if text in ("true", "false"):
        return text == "true"
    if text == "Pose::Zero()":
        return np.zeros(7)
    return float(text.rstrip("f"))


@pytest.mark.parametrize("cls,header,struct", [
    (RansacOptions, "absolute_pose.hpp", "RansacOptions"),
    (LandmarkQueryOptions, "landmarks.hpp", "LandmarkQueryOptions"),
    (LocalizerOptions, "localizer.hpp", "LocalizerOptions"),
])
def test_options_fields_and_defaults_are_the_headers(cls, header, struct):
    want = header_fields(header, struct)
    got = cls().todict()
    assert list(got) == list(want)
    for name, default in want.items():
        if default is None:           # a nested struct: its own defaults
            assert isinstance(getattr(cls(), name), (RansacOptions, LandmarkQueryOptions))
        else:
            assert got[name] == pytest.approx(_value(default)), name


def test_result_fields_are_the_headers():
    want = header_fields("localizer.hpp", "LocalizationResult")
    r = LocalizationResult()
    assert list(r.todict()) == list(want)
    for name, default in want.items():
        np.testing.assert_array_equal(getattr(r, name), _value(default), err_msg=name)
    assert r.pose.shape == (7,) and r.prior.shape == (7,) and r.refined is False
    r.seconds_features, r.seconds_matching = 0.25, 0.5
    assert r.seconds_total == pytest.approx(0.75)


def test_options_are_pycolmap_style_classes():
    o = LocalizerOptions(refine=False)
    assert o.refine is False and o.landmarks.ratio == pytest.approx(0.95)
    o.landmarks.ransac.max_reprojection_error = 2.5         # nested fields are references
    assert o.landmarks.ransac.max_reprojection_error == 2.5
    assert "LocalizerOptions(refine=False, landmarks=LandmarkQueryOptions(ratio=" in repr(o)
    assert "max_reprojection_error=2.5" in repr(o)
    back = pickle.loads(pickle.dumps(o))
    assert back == o and back.landmarks.ransac.max_reprojection_error == 2.5
    c = copy.deepcopy(o)
    c.landmarks.ransac.seed = 9
    assert o.landmarks.ransac.seed == 0 and c != o
    q = LandmarkQueryOptions(ransac=RansacOptions(max_iterations=50), min_inliers=6)
    assert (q.ransac.max_iterations, q.min_inliers) == (50, 6)
    with pytest.raises(TypeError, match=r"LandmarkQueryOptions has no field 'threshold' \(fields: ratio, "):
        LandmarkQueryOptions(threshold=3.0)
    res = pickle.loads(pickle.dumps(LocalizationResult(refined=True, num_inliers=40)))
    assert res.refined and res.num_inliers == 40


# A synthetic scene for the camera tests: landmarks on a wall 4 m ahead, each with a
# random 128-dimensional descriptor (the map's kind, rootsift-map), coded by PQ.
K_MAP = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
MAP_SIZE = (640, 480)


def _look(rng):
    R = cv2.Rodrigues(rng.normal(size=3) * 0.05)[0]
    c = np.array([0.1, -0.05, 0.0]) + rng.normal(size=3) * 0.05
    return R, -R @ c                      # world-to-camera R, t


@pytest.fixture(scope="module")
def synthetic_loc(wall_localizer):
    return wall_localizer(11, 600, 3.5)


ALL = LocalizerOptions(landmarks=LandmarkQueryOptions(restrict_to_prior=False))


def _query(P, D, R, t, Kq, dist, size, rng):
    Xc = P @ R.T + t
    uv = cv2.projectPoints(P, cv2.Rodrigues(R)[0], t, Kq, dist)[0].reshape(-1, 2)
    inside = (Xc[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < size[0]) & (uv[:, 1] >= 0) & (uv[:, 1] < size[1])
    idx = rng.permutation(np.flatnonzero(inside))[:300]
    return uv[idx], D[idx], idx


def _undistort(px, K, coeffs, P=None):
    """OpenCV's undistortion iterated to convergence (cv2.undistortPoints stops at 5)."""
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    return cv2.undistortPoints(px.reshape(-1, 1, 2), K, coeffs, R=None, P=P, criteria=crit).reshape(-1, 2)


def _angle_deg(Ra, Rb):
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues(Ra @ Rb.T)[0])))


@pytest.mark.parametrize("camera", [
    "PINHOLE 800 600 780 780 399.5 299.5",               # another size and focal length
    "PINHOLE 640 480 600 480 319.5 239.5",               # fx != fy
    "OPENCV 640 480 500 500 319.5 239.5 -0.2 0.05 0 0",  # radial distortion
])
def test_a_query_through_another_camera_gives_the_pose(synthetic_loc, camera):
    """Keypoints of a known pose projected through the query camera (cv2.projectPoints):
    the query path undistorts them to the map's camera and finds the pose that
    cv2.solvePnP finds on the same undistorted correspondences, and the truth."""
    loc, P, D = synthetic_loc
    cam = Camera.parse(camera)
    coeffs = np.zeros(4) if cam.model == "PINHOLE" else np.array(cam.params[4:8])
    rng = np.random.default_rng(3)
    R, t = _look(rng)
    kp, desc, idx = _query(P, D, R, t, np.array(cam.K), coeffs, (cam.width, cam.height), rng)
    r = loc.localize(Features(kp, desc, (cam.width, cam.height)), camera=camera, options=ALL)
    assert r.refined and r.num_inliers >= 200
    R_est, t_est = ap.from_pose(r.pose)
    norm = _undistort(kp, np.array(cam.K), coeffs)
    ok, rvec, tvec = cv2.solvePnP(P[idx], norm, np.eye(3), None, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    R_cv = cv2.Rodrigues(rvec)[0]
    assert _angle_deg(R_est, R_cv) < 0.05 and np.linalg.norm(t_est - tvec.ravel()) < 1e-3
    assert _angle_deg(R_est, R) < 0.05 and np.linalg.norm(t_est - t) < 2e-3
    # without its camera, the same features are refused (another size) or mislocalized
    if (cam.width, cam.height) != MAP_SIZE:
        with pytest.raises(ValueError, match=r"the features' image is 800 x 600 pixels, the mapping camera's is "
                                             r"640 x 480"):
            loc.localize(Features(kp, desc, (cam.width, cam.height)), options=ALL)
    else:
        wrong = loc.localize(Features(kp, desc, MAP_SIZE), options=ALL)
        assert not wrong.refined or np.linalg.norm(ap.from_pose(wrong.pose)[1] - t) > 5e-3


def test_to_mapping_pixels_matches_opencv(synthetic_loc):
    loc, _, _ = synthetic_loc
    cam = Camera.parse("OPENCV 640 480 520 510 320 240 -0.2 0.05 0.001 -0.001")
    px = np.random.default_rng(0).uniform([0, 0], [640, 480], size=(50, 2))
    got, rows = loc._query_core().to_mapping_pixels(px, cam)
    want = _undistort(px, np.array(cam.K), np.array(cam.params[4:8]), K_MAP)
    np.testing.assert_allclose(got, want[rows], atol=1e-6)
    assert len(rows) == 50


def test_every_query_kind_and_list_input(synthetic_loc):
    loc, P, D = synthetic_loc
    rng = np.random.default_rng(5)
    R, t = _look(rng)
    kp, desc, _ = _query(P, D, R, t, K_MAP, np.zeros(4), MAP_SIZE, rng)
    f = Features(kp, desc, MAP_SIZE)
    r = loc.localize(f, options=ALL)
    assert isinstance(r, LocalizationResult) and r.refined
    assert r.num_matches >= r.num_inliers >= 12 and 0 < r.confidence < 1 and r.num_candidates == len(P)
    # the prior is SASSE's on the VLAD of the same descriptors
    x = loc.descriptor.encode(desc)
    np.testing.assert_allclose(r.prior, loc.model.predict(x), atol=1e-6)
    assert r.prior_confidence == pytest.approx(loc.model.predict_with_confidence(x)[1])
    # global descriptors: the prior alone
    g = loc.localize(x)
    assert not g.refined and g.num_matches == 0
    np.testing.assert_allclose(g.pose, r.prior, atol=1e-6)
    many = loc.localize(np.stack([x, x]))
    assert isinstance(many, list) and len(many) == 2
    # refine off: the prior
    off = loc.localize(f, options=LocalizerOptions(refine=False))
    assert not off.refined and np.array_equal(off.pose, off.prior)
    # a list of mixed queries gives a list, in order
    out = loc.localize([f, x])
    assert [o.refined for o in out] == [loc.localize(f).refined, False]
    # an image of the mapping camera's size goes through the extraction
    img = np.random.default_rng(0).integers(0, 255, size=(480, 640), dtype=np.uint8)
    ri = loc.localize(img)
    assert ri.seconds_features > 0 and not ri.refined


def test_one_extraction_feeds_the_descriptor_and_the_matcher(synthetic_loc, monkeypatch):
    loc, _, _ = synthetic_loc
    assert loc.shared_extraction
    calls = []
    orig = LocalFeatures.keypoints_and_descriptors

    def counted(self, image):
        calls.append(self.kind)
        return orig(self, image)

    monkeypatch.setattr(LocalFeatures, "keypoints_and_descriptors", counted)
    monkeypatch.setattr(ImageDescriptor, "compute", lambda *a: pytest.fail("a second extraction"))
    img = cv2.resize(make_canvas(3, 240, 320), (640, 480))
    loc.localize(img)
    assert calls == ["rootsift-map"]


def test_query_errors_name_what_is_wrong(synthetic_loc):
    loc, P, D = synthetic_loc
    with pytest.raises(ValueError, match=r"global descriptors must have shape \(256,\) or \(n, 256\) \(d = 256, "
                                         r"the model's\), got \(3, 5\)"):
        loc.localize(np.zeros((3, 5)))
    with pytest.raises(ValueError, match=r"got \(2, 2, 256\)"):
        loc.localize(np.zeros((2, 2, 256)))
    with pytest.raises(ValueError, match=r"features have D = 64, the model's map's local features 'rootsift-map' "
                                         r"have D = 128"):
        loc.localize(Features(np.zeros((4, 2)), np.zeros((4, 64)), MAP_SIZE))
    with pytest.raises(ValueError, match=r"the image is 320 x 240 pixels, the mapping camera's is 640 x 480; "
                                         r"give the query's camera"):
        loc.localize(np.zeros((240, 320), np.uint8))
    with pytest.raises(ValueError, match=r"the image is 320 x 240 pixels, the camera's is 800 x 600"):
        loc.localize(np.zeros((240, 320), np.uint8), camera="PINHOLE 800 600 700 700 400 300")
    with pytest.raises(CameraError, match=r"PINHOL") as e:
        loc.localize(np.zeros((480, 640), np.uint8), camera="PINHOL 640 480 500 500 320 240")
    assert e.value.field == "model"
    with pytest.raises(CameraError) as e:
        loc.localize(np.zeros((480, 640), np.uint8), camera="PINHOLE 640 480 -500 500 320 240")
    assert e.value.field == "fx"
    with pytest.raises(TypeError, match=r"camera must be None, a COLMAP camera string"):
        loc.localize(np.zeros((480, 640), np.uint8), camera=3)
    with pytest.raises(TypeError, match=r"options must be a sasse.LocalizerOptions, got dict"):
        loc.localize(np.zeros((480, 640), np.uint8), options={"refine": False})
    with pytest.raises(TypeError, match=r"query must be an image \(a path or an integer array\), sasse.Features"):
        loc.localize(object())


@pytest.mark.parametrize("kw,match", [
    (dict(keypoints=np.zeros((4, 3)), descriptors=np.zeros((4, 8))), r"keypoints must have shape \(n, 2\), got \(4, 3\)"),
    (dict(keypoints=np.zeros((4, 2)), descriptors=np.zeros(8)), r"descriptors must have shape \(n, D\), got \(8,\)"),
    (dict(keypoints=np.zeros((4, 2)), descriptors=np.zeros((3, 8))), r"one row each per keypoint, got 4 and 3"),
    (dict(keypoints=np.full((4, 2), np.nan), descriptors=np.zeros((4, 8))), r"keypoints must be finite"),
    (dict(keypoints=np.zeros((4, 2)), descriptors=np.full((4, 8), np.inf)), r"descriptors must be finite"),
    (dict(keypoints=np.zeros((4, 2), "U1"), descriptors=np.zeros((4, 8))), r"keypoints must be a numeric array"),
    (dict(keypoints=np.zeros((4, 2)), descriptors=np.zeros((4, 8)), image_size=(0, 480)),
     r"image_size width must be a positive integer, got 0"),
    (dict(keypoints=np.zeros((4, 2)), descriptors=np.zeros((4, 8)), image_size=640),
     r"image_size must be \(width, height\), got 640"),
])
def test_features_validate_their_fields(kw, match):
    kw.setdefault("image_size", (640, 480))
    with pytest.raises(ValueError, match=match):
        Features(**kw)


def test_features_keep_float64_keypoints_and_float32_descriptors():
    f = Features(np.ones((3, 2), np.float32), np.ones((3, 8), np.uint8), (np.int64(64), 48))
    assert f.keypoints.dtype == np.float64 and f.descriptors.dtype == np.float32 and f.image_size == (64, 48)
    assert len(f) == 3 and f.dim == 8 and "Features(n=3, D=8" in repr(f)


def test_keypoints_and_descriptors_agree_with_compute():
    img = make_canvas(2, 240, 320)
    for lf in (LocalFeatures("rootsift-map", 300), LocalFeatures("orb", 200), LocalFeatures("sift", 100, downscale=2)):
        kp, desc = lf.keypoints_and_descriptors(img)
        np.testing.assert_array_equal(desc, lf.compute(img))
        assert kp.shape == (len(desc), 2) and len(desc) > 10
        assert (kp >= -0.5).all() and (kp[:, 0] < 320).all() and (kp[:, 1] < 240).all()
    # rootsift-map detects at the map's contrast threshold: OpenCV SIFT at 0.01, L1 + sqrt
    sift = cv2.SIFT_create(nfeatures=300, contrastThreshold=0.01)
    kps, d = sift.detectAndCompute(img, None)
    d = np.sqrt(d / np.maximum(d.sum(1, keepdims=True), 1e-12))[:300]
    kp, desc = LocalFeatures("rootsift-map", 300).keypoints_and_descriptors(img)
    np.testing.assert_allclose(desc, d, atol=1e-6)
    np.testing.assert_allclose(kp, np.array([k.pt for k in kps[:300]]))


def test_features_need_the_descriptors_features(synthetic_loc):
    """A model whose VLAD was trained on other local features than its map's cannot take
    the prior from the map's features: an image is needed (two extractions)."""
    loc, P, D = synthetic_loc
    other = sasse.Localizer(loc.estimator, ImageDescriptor(LocalFeatures("rootsift", 1000), loc.descriptor.aggregator))
    other.set_landmarks(loc.landmarks)
    assert not other.shared_extraction
    with pytest.raises(ValueError, match=r"this model's global descriptor uses 'rootsift' features and its map "
                                         r"'rootsift-map': features alone cannot give the prior"):
        other.localize(Features(np.zeros((4, 2)), np.zeros((4, 128)), MAP_SIZE))
    img = cv2.resize(make_canvas(3, 240, 320), MAP_SIZE)
    r = other.localize(img)
    # the prior is the descriptor's own (its own extraction, counted in seconds_descriptor)
    np.testing.assert_allclose(r.prior, other.model.predict(other.descriptor.compute(img)), atol=1e-6)
    assert r.seconds_descriptor > 0 and r.seconds_features > 0


def test_cli_localize_camera_and_query_lists(synthetic_loc, tmp_path, capsys):
    loc, _, _ = synthetic_loc
    model = loc.save(tmp_path / "m.sasse")
    img = tmp_path / "q.png"
    cv2.imwrite(str(img), cv2.resize(make_canvas(3, 240, 320), (800, 600)))
    assert main(["localize", str(model), str(img), "--camera", "PINHOL 800 600 780 780 400 300"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sasse localize: error:" in err[0] and "PINHOL" in err[0]
    assert main(["localize", str(model), str(img)]) == 2
    assert "the image is 800 x 600 pixels, the mapping camera's is 640 x 480" in capsys.readouterr().err
    assert main(["localize", str(model), str(img), "--camera", "PINHOLE 800 600 780 780 399.5 299.5"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[1].split()
    want = sasse.load(model).localize(str(img), camera="PINHOLE 800 600 780 780 399.5 299.5").pose
    np.testing.assert_allclose([float(v) for v in line[1:]], want, atol=1e-5)


def test_cli_localize_reads_hloc_query_lists_with_intrinsics(synthetic_loc, tmp_path, capsys):
    loc, _, _ = synthetic_loc
    model = loc.save(tmp_path / "m.sasse")
    cv2.imwrite(str(tmp_path / "big.png"), cv2.resize(make_canvas(3, 240, 320), (800, 600)))
    cv2.imwrite(str(tmp_path / "native.png"), cv2.resize(make_canvas(4, 240, 320), MAP_SIZE))
    cam = "PINHOLE 800 600 780 780 399.5 299.5"
    lst = tmp_path / "queries.txt"
    lst.write_text(f"# hloc query list\nbig.png {cam}\nnative.png\n")
    out = tmp_path / "poses.txt"
    assert main(["localize", str(model), "--test-list", str(lst), "--output", str(out)]) == 0
    capsys.readouterr()
    rows = [ln.split() for ln in out.read_text().splitlines() if not ln.startswith("#")]
    assert [Path(r[0]).name for r in rows] == ["big.png", "native.png"]
    # the list's camera is the first image's own: the same as camera= in Python
    from sasse.results import world_to_camera

    want = world_to_camera(np.array([sasse.load(model).localize(str(tmp_path / "big.png"), camera=cam).pose]))[0]
    np.testing.assert_allclose([float(v) for v in rows[0][1:]], want, atol=1e-5)
    lst.write_text("big.png PINHOLE 800 600 -780 780 399.5 299.5\n")
    assert main(["localize", str(model), "--test-list", str(lst)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "queries.txt:1: big.png" in err[0] and "fx" in err[0]


@pytest.mark.slow
def test_a_list_of_images_in_processes_and_through_the_cache(synthetic_loc, tmp_path):
    """localize(list, n_jobs=2, cache_dir=) gives the poses of the one-by-one queries, and
    a second run reads every image's features from the cache."""
    from sasse.features.query import QueryFeatureExtractor

    loc, _, _ = synthetic_loc
    paths = []
    for k in range(3):
        p = tmp_path / f"q{k}.png"
        cv2.imwrite(str(p), cv2.resize(make_canvas(k, 240, 320), MAP_SIZE))
        paths.append(str(p))
    one = [loc.localize(p) for p in paths]
    for run in range(2):
        batch = loc.localize(paths, n_jobs=2, cache_dir=tmp_path / "cache")
        for a, b in zip(one, batch):
            np.testing.assert_array_equal(a.pose, b.pose)
            np.testing.assert_array_equal(a.prior, b.prior)
            assert a.num_matches == b.num_matches and b.seconds_features > 0
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 3
    # the cached layout keeps float64 keypoints exactly (two float32 parts)
    qf = QueryFeatureExtractor(loc.extractor, None, loc.mapping_camera)
    kp, desc, size, _ = qf.extract(paths[0])
    f, seconds = qf.compute(paths[0])
    np.testing.assert_array_equal(f.keypoints, kp)
    np.testing.assert_array_equal(f.descriptors, desc)
    assert f.image_size == size == MAP_SIZE and seconds > 0


@pytest.mark.parametrize("mode, restrict, retry", [("all", False, False), ("prior", True, False),
                                                   ("prior then all", True, True), (None, True, True)])
def test_default_options_take_the_candidate_mode_the_map_search_chose(synthetic_loc, tmp_path, mode, restrict, retry):
    """A file's map-search record (what sasse train stores) sets the default candidates;
    without one the defaults are the C++ header's (restrict_to_prior, retry_all true)."""
    loc, _, _ = synthetic_loc
    meta = {} if mode is None else {"map_search": {"mode": mode}}
    path = loc.save(tmp_path / "m.sasse", metadata=meta)
    opts = sasse.load(path).default_options
    assert (opts.landmarks.restrict_to_prior, opts.landmarks.retry_all) == (restrict, retry)
    assert opts.landmarks.ratio == LandmarkQueryOptions().ratio      # the rest stays the header's
    assert (loc.default_options.landmarks.restrict_to_prior, loc.default_options.landmarks.retry_all) == (True, True)
