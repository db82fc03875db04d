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
    pred = fitted.localize_batch(imgs[70:])
    err = np.linalg.norm(pred[:, 4:] - poses[70:, 4:], axis=1)
    base = np.linalg.norm(poses[70:, 4:] - poses[:70, 4:].mean(0), axis=1)
    assert np.median(err) < 0.8 * np.median(base)


def test_save_load_round_trip(fitted, scene, tmp_path, capsys):
    imgs, _, paths = scene
    path = fitted.save(tmp_path / "m.sasse")
    m = sasse.load(path)
    kind = fitted.descriptor.kind
    tag = {"vlad": "VLAD", "fisher": "FISH"}[kind]
    assert m.descriptor_kind == kind and set(m.extra_sections) == {tag}
    assert m.metadata["descriptor"]["kind"] == kind
    loc = sasse.Localizer.load(path)
    assert loc.descriptor.local.params() == fitted.descriptor.local.params()
    # the descriptor is computed as at training time: same pose as the in-memory model
    for im in imgs[70:74]:
        np.testing.assert_allclose(loc.localize(im), fitted.localize(im), atol=1e-6)
    # a path (colour PNG) and its array give the same pose; batch = singles
    batch = loc.localize_batch(paths)
    for p, b in zip(paths, batch):
        np.testing.assert_allclose(loc.localize(p), b, atol=1e-6)
    np.testing.assert_allclose(loc.localize(paths[0]), loc.localize(cv2.imread(paths[0])), atol=1e-6)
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
    m = sasse.load(path)
    enc = _core.VladEncoder.from_model(m)
    np.testing.assert_array_equal(enc.codebook, fitted.descriptor.aggregator.codebook_)
    assert (enc.local, enc.max_features, enc.orb_levels, enc.dim) == (2, 300, 5, m.dim)
    loc = fitted.descriptor.local.compute(imgs[80])
    # local descriptors -> pose with only the C++ objects
    np.testing.assert_allclose(m.predict(enc.encode(loc)), sasse.Localizer.load(path).localize(imgs[80]),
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
    assert loaded.descriptor_kind == "external" and sasse.load(path).descriptor_kind == "external"
    with pytest.raises(ValueError, match="external descriptors"):
        loaded.localize(np.zeros((10, 10), np.uint8))
    np.save(tmp_path / "X.npy", X[:3])
    want = loaded.localize_descriptors(tmp_path / "X.npy")
    np.testing.assert_allclose(want, sasse.load(path).predict_batch(X[:3].astype(np.float32)))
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
    np.testing.assert_allclose([float(t) for t in lines[2].split()[1:]], loc.localize(paths[1]), atol=1e-5)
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
