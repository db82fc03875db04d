"""Photometric query variants (sasse.datasets.variants) and exposure-robust extraction
(the contrast normalisation of LocalFeatures.prepare).

References are closed forms or OpenCV / numpy written here, independently of the code.
"""
import cv2
import numpy as np
import pytest

from sasse.datasets import variants as V


def _textured(seed=0, h=96, w=128):
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 256, (h // 8, w // 8), dtype=np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)
    return np.dstack([img, np.roll(img, 3, 1), np.roll(img, 5, 0)])


# ------------------------------------------------------------------ transforms
@pytest.mark.parametrize("g", [0.6, 1.0, 1.6])
def test_gamma_on_a_constant_image_is_the_closed_form(g):
    for v in (0, 1, 64, 128, 200, 255):
        img = np.full((4, 5), v, np.uint8)
        want = int(np.floor(255.0 * (v / 255.0) ** g + 0.5))
        assert (V.gamma(img, g) == want).all()


def test_dusk_without_noise_is_exposure_then_tone_curve():
    img = np.arange(256, dtype=np.uint8).reshape(16, 16)
    out = V.dusk(img, exposure=0.3, gamma=1.4, noise_sigma=0)
    want = np.floor(255.0 * 0.3 * (np.arange(256) / 255.0) ** 1.4 + 0.5).reshape(16, 16)
    np.testing.assert_array_equal(out, want.astype(np.uint8))


def test_dusk_noise_is_deterministic_and_of_the_given_sigma():
    img = np.full((200, 200, 3), 200, np.uint8)      # dusk level about 54, far from the clip at 0
    a, b = V.dusk(img, seed=3), V.dusk(img, seed=3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, V.dusk(img, seed=4))
    base = 255.0 * 0.3 * (200 / 255.0) ** 1.4
    resid = a.astype(float) - base
    assert abs(resid.std() - V.DUSK_NOISE_SIGMA) < 0.1
    assert abs(resid.mean()) < 0.05


def test_blur_matches_a_numpy_gaussian_convolution():
    img = _textured()[:, :, 0]
    s = 1.5
    r = int(np.ceil(3 * s))
    x = np.arange(-r, r + 1)
    k = np.exp(-x ** 2 / (2 * s * s))
    k /= k.sum()
    p = np.pad(img.astype(float), r, mode="reflect")          # numpy 'reflect' = OpenCV reflect-101
    rows = sum(k[i] * p[:, i:i + p.shape[1] - 2 * r] for i in range(2 * r + 1))
    ref = sum(k[i] * rows[i:i + rows.shape[0] - 2 * r, :] for i in range(2 * r + 1))
    out = V.blur(img, s)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.abs(out.astype(float) - ref).max() <= 1.0
    assert V.blur(np.full((9, 9, 3), 77, np.uint8), 2.0).max() == 77 == V.blur(np.full((9, 9, 3), 77, np.uint8), 2.0).min()


@pytest.mark.parametrize("q", [30, 90])
def test_jpeg_is_the_opencv_round_trip(q):
    img = _textured(1)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])
    np.testing.assert_array_equal(V.jpeg(img, q), cv2.imdecode(buf, cv2.IMREAD_COLOR))
    gray = img[:, :, 0].copy()
    ok, buf = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, q])
    np.testing.assert_array_equal(V.jpeg(gray, q), cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE))


def test_lower_jpeg_quality_loses_more():
    img = _textured(2)
    err = [np.abs(V.jpeg(img, q).astype(float) - img).mean() for q in (10, 30, 90)]
    assert err[0] > err[1] > err[2]


@pytest.mark.parametrize("spec,want", [("blur:1.5", ("blur", {"sigma": 1.5})), ("jpeg:30", ("jpeg", {"quality": 30})),
                                       ("dusk", ("dusk", {})), ("dusk:0.4,1.3", ("dusk", {"exposure": 0.4, "gamma": 1.3})),
                                       ("gamma:0.6", ("gamma", {"g": 0.6})), ("native", ("native", {}))])
def test_parse_variant(spec, want):
    assert V.parse_variant(spec) == want


@pytest.mark.parametrize("spec,pattern", [("fog:2", "unknown variant 'fog'"), ("blur", "blur takes sigma, got 0"),
                                          ("jpeg:x", "quality must be a number, got 'x'"),
                                          ("gamma:1,2", "gamma takes g, got 2")])
def test_bad_variant_spec_is_named(spec, pattern):
    with pytest.raises(ValueError, match=pattern):
        V.parse_variant(spec)


@pytest.mark.parametrize("call,pattern", [
    (lambda: V.gamma(np.zeros((4, 4), np.float32), 1.2), r"image must be uint8, got float32"),
    (lambda: V.gamma(np.zeros((4, 4, 2), np.uint8), 1.2), r"image must have shape .*got \(4, 4, 2\)"),
    (lambda: V.gamma(np.zeros((4, 4), np.uint8), -1), r"gamma must be a finite number > 0, got -1"),
    (lambda: V.blur(np.zeros((4, 4), np.uint8), float("nan")), r"sigma must be a finite number > 0"),
    (lambda: V.jpeg(np.zeros((4, 4), np.uint8), 0), r"quality must be an integer in \[1, 100\], got 0"),
    (lambda: V.dusk(np.zeros((4, 4), np.uint8), noise_sigma=-1), r"noise_sigma must be a finite number >= 0"),
])
def test_bad_transform_input_is_named(call, pattern):
    with pytest.raises(ValueError, match=pattern):
        call()


# ------------------------------------------------------------------ dataset copies
def _scene(root):
    (root / "seq-01").mkdir(parents=True)
    (root / "TestSplit.txt").write_text("sequence1\n")
    (root / "intrinsics.txt").write_text("525 525 64 48 128 96\n")
    paths = []
    for i in range(3):
        p = root / "seq-01" / f"frame-{i:06d}.color.png"
        cv2.imwrite(str(p), _textured(i))
        (root / "seq-01" / f"frame-{i:06d}.pose.txt").write_text(f"1 0 0 {i}\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
        cv2.imwrite(str(root / "seq-01" / f"frame-{i:06d}.depth.png"), np.full((96, 128), 1000 + i, np.uint16))
        paths.append(p)
    return paths


def test_write_variant_keeps_the_layout_and_equals_the_transform(tmp_path):
    src = tmp_path / "src"
    paths = _scene(src)
    out = tmp_path / "dusk"
    written = V.write_variant(src, out, "dusk:0.3,1.4", paths, seed=5)
    assert [p.relative_to(out) for p in written] == [p.relative_to(src) for p in paths]
    assert (out / "TestSplit.txt").read_text() == "sequence1\n"
    assert (out / "intrinsics.txt").read_text() == (src / "intrinsics.txt").read_text()
    for i, (p, w) in enumerate(zip(paths, written)):
        stem = p.name.split(".")[0]
        assert (out / "seq-01" / f"{stem}.pose.txt").read_text() == (src / "seq-01" / f"{stem}.pose.txt").read_text()
        np.testing.assert_array_equal(cv2.imread(str(out / "seq-01" / f"{stem}.depth.png"), cv2.IMREAD_UNCHANGED),
                                      cv2.imread(str(p.with_name(f"{stem}.depth.png")), cv2.IMREAD_UNCHANGED))
        got = cv2.imread(str(w), cv2.IMREAD_UNCHANGED)
        # noise-free part: the closed form; the whole: deterministic for the seed
        base = np.floor(255.0 * 0.3 * (cv2.imread(str(p)) / 255.0) ** 1.4 + 0.5)
        assert np.abs(got - base).mean() < 2.5
    again = V.write_variant(src, tmp_path / "dusk2", "dusk:0.3,1.4", paths, seed=5)
    for a, b in zip(written, again):
        np.testing.assert_array_equal(cv2.imread(str(a)), cv2.imread(str(b)))


def test_write_variant_jpeg_equals_the_round_trip(tmp_path):
    src = tmp_path / "src"
    paths = _scene(src)
    written = V.write_variant(src, tmp_path / "j", "jpeg:30", paths)
    for p, w in zip(paths, written):
        ok, buf = cv2.imencode(".jpg", cv2.imread(str(p)), [cv2.IMWRITE_JPEG_QUALITY, 30])
        np.testing.assert_array_equal(cv2.imread(str(w)), cv2.imdecode(buf, cv2.IMREAD_COLOR))


def test_write_variant_refuses_to_overwrite_or_write_into_the_source(tmp_path):
    src = tmp_path / "src"
    paths = _scene(src)
    before = cv2.imread(str(paths[0]))
    with pytest.raises(ValueError, match="out must differ from root"):
        V.write_variant(src, src, "blur:1.5", paths)
    V.write_variant(src, tmp_path / "b", "blur:1.5", paths[:1])
    with pytest.raises(FileExistsError, match=r"frame-000000.color.png: exists"):
        V.write_variant(src, tmp_path / "b", "blur:2", paths[:1])
    with pytest.raises(ValueError, match="not under the dataset root"):
        V.write_variant(src / "seq-01", tmp_path / "c", "blur:1.5", [tmp_path / "elsewhere.png"])
    np.testing.assert_array_equal(cv2.imread(str(paths[0])), before)


# ------------------------------------------------------------------ contrast normalisation
from sasse.features.local import CONTRAST_MODES, LocalFeatures, normalize_contrast  # noqa: E402


def _scene_gray(seed=0):
    from sasse.synthetic import textured_canvas

    c = textured_canvas(seed)
    g = c if c.ndim == 2 else cv2.cvtColor(c, cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(g[:240, :320])


def test_std_mode_is_the_affine_map_to_the_target_mean_and_std():
    from sasse.features.local import STD_TARGET

    g = (_scene_gray() * 0.3).astype(np.uint8)
    m, s = STD_TARGET
    ref = np.clip(np.floor(m + s * (g - g.mean()) / g.std() + 0.5), 0, 255)
    out = normalize_contrast(g, "std")
    assert np.abs(out.astype(float) - ref).max() <= 1.0
    assert abs(out.mean() - m) < 3 and abs(out.std() - s) < 3


def test_stretch_mode_maps_the_percentiles_to_the_full_range():
    from sasse.features.local import STRETCH_PERCENTILES

    g = (_scene_gray(1) * 0.25 + 20).astype(np.uint8)
    lo, hi = np.percentile(g, STRETCH_PERCENTILES, method="inverted_cdf")
    ref = np.clip(np.floor(255.0 * (g.astype(float) - lo) / (hi - lo) + 0.5), 0, 255)
    np.testing.assert_array_equal(normalize_contrast(g, "stretch"), ref.astype(np.uint8))


def test_clahe_mode_is_opencv_clahe_and_none_is_identity():
    g = _scene_gray(2)
    np.testing.assert_array_equal(normalize_contrast(g, "clahe"), cv2.createCLAHE(2.0, (8, 8)).apply(g))
    assert normalize_contrast(g, "none") is g
    flat = np.full((8, 8), 9, np.uint8)          # zero contrast: no division by zero
    assert normalize_contrast(flat, "std").std() == 0 and normalize_contrast(flat, "stretch").std() == 0


def test_std_mode_gives_a_dark_image_the_keypoints_of_the_bright_one():
    g = _scene_gray(3)
    dark = np.floor(g * 0.3 + 0.5).astype(np.uint8)
    sift = cv2.SIFT_create(contrastThreshold=0.04)
    n_native = len(sift.detect(g, None))
    n_dark_raw = len(sift.detect(dark, None))
    plain, norm = LocalFeatures("rootsift", 0), LocalFeatures("rootsift", 0, contrast="std")
    n_dark = len(norm.compute(dark))
    assert len(plain.compute(dark)) == n_dark_raw < 0.7 * n_native
    assert abs(n_dark - len(norm.compute(g))) <= 0.15 * n_native


def test_contrast_is_a_parameter_that_survives_pickling_and_stays_out_of_default_params():
    import pickle

    assert "contrast" not in LocalFeatures("rootsift").params()
    lf = LocalFeatures("orb", 500, contrast="clahe")
    assert lf.params()["contrast"] == "clahe" and "contrast='clahe'" in repr(lf)
    assert pickle.loads(pickle.dumps(lf)).contrast == "clahe"
    assert set(CONTRAST_MODES) == {"none", "std", "stretch", "clahe"}


def test_the_normalised_map_kind_is_a_row_of_the_header_table():
    import re
    from pathlib import Path

    from sasse import _core

    text = (Path(__file__).parents[1] / "cpp" / "include" / "sasse" / "local_features.hpp").read_text()
    rows = re.findall(r'\{(\d+), "([a-z-]+)", (\d+), (true|false), ([0-9.]+), (-?\d+), (-?\d+), (-?\d+), "(\w+)"\}', text)
    header = {r[1]: (int(r[0]), int(r[2]), float(r[4]), r[8]) for r in rows}
    assert header["rootsift-map-clahe"] == (6, 128, 0.01, "clahe")
    assert all(c == "none" for n, (_, _, _, c) in header.items() if n != "rootsift-map-clahe")
    bound = {r["name"]: (r["code"], r["dim"], r["contrast_threshold"], r["contrast"]) for r in _core.local_features()}
    assert bound == header


def test_the_normalised_map_kind_equals_the_map_kind_on_the_normalised_image():
    g = (_scene_gray(4) * 0.08).astype(np.uint8)      # very dark: most keypoints fall under 0.01
    lf = LocalFeatures("rootsift-map-clahe", 500)
    assert lf.contrast == "clahe" and "contrast" not in lf.params() and "contrast" not in repr(lf)
    got = lf.compute(g)
    # reference: OpenCV SIFT at the map's threshold on OpenCV's CLAHE of the image, RootSIFT by hand
    ref_img = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(g)
    _, d = cv2.SIFT_create(nfeatures=500, contrastThreshold=0.01).detectAndCompute(ref_img, None)
    d = np.sqrt(d[:500] / d[:500].sum(1, keepdims=True))
    np.testing.assert_allclose(got, d, atol=1e-6)
    assert len(LocalFeatures("rootsift-map", 500).compute(g)) < 0.8 * len(got)
    assert LocalFeatures("rootsift-map-clahe", 500, contrast="none").params()["contrast"] == "none"


@pytest.mark.parametrize("call,pattern", [
    (lambda: LocalFeatures("sift", contrast="hist"), r"contrast must be one of .*got 'hist'"),
    (lambda: normalize_contrast(np.zeros((4, 4), np.uint8), "hist"), r"contrast must be one of .*got 'hist'"),
    (lambda: normalize_contrast(np.zeros((4, 4), np.float32), "std"), r"needs a 2-D uint8 image, got float32"),
    (lambda: normalize_contrast(np.zeros((4, 4, 3), np.uint8), "std"), r"got uint8 of shape \(4, 4, 3\)"),
])
def test_bad_contrast_input_is_named(call, pattern):
    with pytest.raises(ValueError, match=pattern):
        call()


# ------------------------------------------------------------------ the experiment's split
def test_validation_is_the_last_fifth_of_the_last_sequence_after_a_gap():
    from sasse.experiments.lighting import carve_validation

    seq = np.array(["a"] * 30 + ["b"] * 100)
    fit, val = carve_validation(seq, fraction=0.2, gap=10)
    np.testing.assert_array_equal(val, np.arange(110, 130))
    np.testing.assert_array_equal(fit, np.r_[np.arange(0, 30), np.arange(30, 100)])
    assert not set(fit) & set(val) and not set(range(100, 110)) & set(fit)
    with pytest.raises(ValueError, match="cannot carve a validation split from 1 training frames"):
        carve_validation(np.array(["a"]))
