"""The image path: new local features (AKAZE, BRISK, octaves, downscale), the
``fast`` descriptor preset and its ``LOCF`` section, ``sasse train --descriptor``, and
``sasse experiment latency`` end to end on a tiny rendered scene.

References are OpenCV called directly (cv2.resize, cv2.ORB_create, cv2.SIFT_create) and
the VLAD formula in numpy; no test asserts a timing.
"""
import pickle
import subprocess
import sys

import cv2
import numpy as np
import pytest

from sasse.features import ImageDescriptor, LocalFeatures, VLAD, vlad_numpy
from sasse.features.descriptor import LOCF_TAG, PRESETS, make_descriptor
from sasse.features.local import (LOCAL_DIMS, FeatureUnavailableError, available_kinds, opencv_factory)
from sasse.synthetic import crop
from sasse.synthetic import textured_canvas as make_canvas


@pytest.fixture(scope="module")
def img():
    return crop(make_canvas(0), 0, 0, 240, 320)


@pytest.fixture(scope="module")
def img640():
    """A 640 x 480 frame (the canvas scaled up), the size the presets are for."""
    return cv2.resize(make_canvas(0), (640, 480), interpolation=cv2.INTER_LINEAR)


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    root = tmp_path_factory.mktemp("tiny") / "scene"
    render_dataset(root, n_sequences=3, frames_per_sequence=32, seed=0, depth=False)
    return root


# ------------------------------------------------------------- local features
def test_downscale_matches_opencv_resize_then_orb_and_sift(img):
    small = cv2.resize(img, (160, 120), interpolation=cv2.INTER_AREA)
    o = LocalFeatures("orb", 200, orb_levels=4, downscale=2).compute(img)
    _, raw = cv2.ORB_create(nfeatures=200, nlevels=4).detectAndCompute(small, None)
    assert o.shape == (len(raw), 256) and o.dtype == np.float32
    np.testing.assert_array_equal(np.packbits(o.astype(np.uint8), axis=1), raw)
    s = LocalFeatures("sift", 100, octaves=2, downscale=4).compute(img)
    _, ref = cv2.SIFT_create(nfeatures=100, nOctaveLayers=2).detectAndCompute(
        cv2.resize(img, (80, 60), interpolation=cv2.INTER_AREA), None)
    np.testing.assert_array_equal(s, ref[:100].astype(np.float32))
    assert s.shape[1] == 128


def test_new_kinds_have_documented_shape_or_a_clear_error(img):
    """AKAZE (D = 488) and BRISK (D = 512) where the installed OpenCV has them (OpenCV 4,
    opencv-contrib 5); otherwise the typed error naming the missing factory."""
    for kind, D, B in (("akaze", 488, 61), ("brisk", 512, 64)):
        assert LOCAL_DIMS[kind] == D
        if kind in available_kinds():
            lf = LocalFeatures(kind, max_features=80)
            d = lf.compute(img)
            assert d.dtype == np.float32 and d.shape[1] == D and 0 < len(d) <= 80
            assert set(np.unique(d)) <= {0.0, 1.0}
            assert lf.compute_compact(img).shape == (len(d), B)
            V = ImageDescriptor(lf, VLAD(n_clusters=4)).fit([d]).compute(img)
            assert V.shape == (4 * D,)
        else:
            with pytest.raises(FeatureUnavailableError, match=rf"{kind!r} need cv2\.\w+_create, which OpenCV") as e:
                LocalFeatures(kind, max_features=80)
            assert e.value.kind == kind
            back = pickle.loads(pickle.dumps(e.value))          # as it crosses a process pool
            assert type(back) is FeatureUnavailableError and str(back) == str(e.value)
            with pytest.raises(FeatureUnavailableError):
                opencv_factory(kind)


def test_local_feature_parameter_errors():
    with pytest.raises(ValueError, match=r"downscale must be one of \(1, 2, 4\), got 3"):
        LocalFeatures("orb", downscale=3)
    with pytest.raises(ValueError, match="octaves does not apply to orb"):
        LocalFeatures("orb", octaves=3)
    with pytest.raises(ValueError, match=r"octaves must be an integer in \[1, 8\] for sift, got 0"):
        LocalFeatures("sift", octaves=0)
    assert LocalFeatures("sift", octaves=3).octaves is None          # OpenCV's default is the default
    assert LocalFeatures("sift").params() == {"kind": "sift", "max_features": 1000, "orb_levels": 8}


# ------------------------------------------------------------------ presets
def test_fast_preset_shape_and_vlad_formula(img640):
    img = img640
    desc = make_descriptor("fast")
    p = PRESETS["fast"]
    assert desc.local.kind == p["descriptor"].split("-")[1] and desc.local.downscale == p["downscale"]
    assert desc.local.max_features == p["max_features"] and desc.aggregator.n_clusters == p["n_clusters"]
    locs = desc.local.compute(img)
    desc.fit([locs, desc.local.compute(img[::-1].copy())])
    v = desc.compute(img)
    assert v.shape == (p["n_clusters"] * desc.local.dim,) == (desc.dim,)
    np.testing.assert_allclose(v, vlad_numpy(locs, desc.aggregator.codebook_), atol=1e-4)   # sqrt near 0
    assert make_descriptor("fast", max_features=123).local.max_features == 123


def test_bad_descriptor_names_are_clear_errors():
    with pytest.raises(ValueError, match=r"descriptor must be one of \(.*'fast'\), got 'fastest'"):
        make_descriptor("fastest")
    res = subprocess.run([sys.executable, "-m", "sasse", "train", "nowhere", "-o", "m.sasse",
                          "--descriptor", "fastest"], capture_output=True, text=True)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "descriptor must be one of" in lines[0] and "'fastest'" in lines[0]


@pytest.mark.slow
def test_preset_round_trips_through_the_model_file(tiny_scene, tmp_path):
    from sasse import Localizer
    from sasse.datasets import load_7scenes
    from sasse.estimator import SASSE

    ds = load_7scenes(tiny_scene)
    tr = ds.split("train")
    loc = Localizer.fit(tr.image_paths, tr.poses, make_descriptor("fast"),
                        SASSE(r=10, n_clusters=1, encoding="thermometer", precision=8), n_jobs=1)
    path = loc.save(tmp_path / "fast.sasse")
    back = Localizer.load(path)
    assert back.descriptor.local.params() == loc.descriptor.local.params()
    assert back.descriptor.local.downscale == PRESETS["fast"]["downscale"]
    np.testing.assert_array_equal(back.descriptor.aggregator.codebook_, loc.descriptor.aggregator.codebook_)
    q = ds.split("test").image_paths[0]
    np.testing.assert_array_equal(back.descriptor.compute(q), loc.descriptor.compute(q))
    np.testing.assert_allclose(back.localize(q).pose, loc.core.predict(loc.descriptor.compute(q)), atol=1e-6)
    from sasse.model_io import load

    m = load(path)
    assert LOCF_TAG.decode() in m.extra_sections
    assert m.metadata["descriptor"]["downscale"] == PRESETS["fast"]["downscale"]
    # the default descriptor writes no LOCF section (files as before)
    assert [t for t, _, _ in make_descriptor("vlad-rootsift").fit([np.eye(128, dtype=np.float32)] * 8).sections()] \
        == [b"VLAD"]


def test_corrupt_locf_section_is_refused():
    import struct

    import sasse
    from sasse import _core

    desc = make_descriptor("fast").fit([np.random.default_rng(0).integers(0, 2, (40, 256)).astype(np.float32)])
    secs = {t.decode(): b for t, b, _ in desc.sections()}
    body = secs["LOCF"]
    assert struct.unpack("<IIII", body) == (1, 2, 0xFFFFFFFF, 4)      # version, ORB, default octaves, downscale
    _core.validate_sections(secs)
    for bad, msg in ((body[:8], "'LOCF' section length: expected 16 bytes, found 8"),
                     (b"\x02" + body[1:], r"byte 0: 'LOCF' section: version: expected 1 <= version <= 1, found 2"),
                     (body[:4] + b"\x00" + body[5:], "byte 4: 'LOCF' section: local: expected the descriptor section's "
                                                     "kind 2, found 0"),
                     (body[:12] + b"\x03\0\0\0", "byte 12: 'LOCF' section: downscale: expected 1, 2 or 4, found 3")):
        with pytest.raises(sasse.FormatError, match=msg):
            _core.validate_sections({**secs, "LOCF": bad})


def test_vlad_section_accepts_the_new_kind_codes():
    from sasse import _core

    C = np.random.default_rng(0).random((4, 488)).astype(np.float32)
    enc = _core.VladEncoder(C, local=3)
    assert enc.local == 3
    assert _core.VladEncoder.from_section(enc.to_section()).local == 3
    with pytest.raises(ValueError, match=r"local feature kind must be one of 0 \(sift\).*5 \(rootsift-map\), "
                                         r"6 \(rootsift-map-clahe\) or a user code >= 256, got 7"):
        _core.VladEncoder(C, local=7)


# --------------------------------------------------------------- experiment
@pytest.mark.slow
def test_latency_experiment_end_to_end(tiny_scene, tmp_path):
    from sasse.experiments import run
    from sasse.experiments.latency import LATENCY_COLUMNS, STAGES, carve_validation

    res = run("latency", tiny_scene, tmp_path / "out", quick=True, seeds=1, n_jobs=1, log=lambda m: None)
    sec = res["sections"]["latency"]
    rows = sec.data["rows"]
    assert rows and all(set(c[0] for c in LATENCY_COLUMNS) <= set(r) for r in rows)
    for r in rows:
        assert all(r[f"{s}_ms"] >= 0 for s in STAGES) and r["val_t_m"] >= 0 and r["d"] == r["K"] * LOCAL_DIMS[r["kind"]]
        assert r["model_bytes"] > 0 and r["descriptor_bytes"] == 4 * r["d"]
    assert any(r["pareto"] == "yes" for r in rows)
    header = (tmp_path / "out" / "latency" / "latency.csv").read_text().splitlines()[0].split(",")
    assert header[:len(LATENCY_COLUMNS)] == [c[0] for c in LATENCY_COLUMNS]
    assert (tmp_path / "out" / "latency" / "latency.png").stat().st_size > 0
    # the test split only for the presets (always in the grid), the default and the fast candidates
    names = [t["descriptor"] for t in sec.data["test_rows"]]
    assert set(PRESETS) <= set(names) <= set(PRESETS) | {"default (vlad-rootsift)", "fast candidate"}
    assert all(np.isfinite(t["test_t_m"]) for t in sec.data["test_rows"])
    # validation by the one rule (two training sequences: blocks of each with a gap), disjoint
    # from the fitted frames and the test split
    from sasse.selection import validation_split

    ctx = res["context"]
    fit, val = carve_validation(ctx.dataset, ctx.train_idx)
    tr, va, _ = validation_split(ctx.train_idx.size, ctx.dataset.sequences[ctx.train_idx])
    assert np.array_equal(val, ctx.train_idx[va]) and not set(fit) & set(val)
    assert not set(val) & set(ctx.test_idx)


def test_latency_on_a_context_without_images_says_so(tmp_path):
    from sasse.experiments import Context, run_context
    from sasse.synthetic import make_scene

    s = make_scene(60, 20, d=16, seed=0)
    ctx = Context.from_descriptors(s.X_train, s.poses_train, s.X_test, s.poses_test, seeds=1, quick=True,
                                   log=lambda m: None)
    sec = run_context("latency", ctx, tmp_path)["sections"]["latency"]
    assert sec.data["rows"] == [] and "Not run: the frontier times the image path" in sec.markdown(tmp_path)
