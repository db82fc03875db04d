"""A user's own local features: hloc's features.h5 read against files written by h5py
directly in hloc's layout, the binary map's Hamming 2-NN against a numpy brute force,
its file sections walked by hand, localization of a synthetic scene against its true
pose, and every bad input refused with a typed error naming what is wrong."""
import struct

import numpy as np
import pytest

import sasse
from sasse import _core, model_io
from sasse.estimator import SASSE
from sasse.features.hloc import (UserFeatureError, UserFeatures, UserKind, check_query_features,
                                 feature_kinds_section, read_features, user_features, write_features)
from sasse.landmarks.build import map_from_pool
from sasse.landmarks.mapfile import LandmarkMapData
from sasse.pose import quat_to_rotmat, rotmat_to_quat
from sasse.synthetic import make_scene

h5py = pytest.importorskip("h5py")
L = _core.landmarks
INTR = {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}


# ------------------------------------------------------------------ references
def hamming_2nn_reference(codes, Q, candidates=None, positions=None, separation=0.0, K=8):
    """Brute force over numpy's unpacked bits: the rule of pq_search_2nn (sorted by
    (distance, index), the second the nearest of the K nearest farther than
    `separation` from the first, the K-th standing in)."""
    cand = np.arange(len(codes)) if candidates is None else np.unique(candidates)
    bits = np.unpackbits(codes[cand], axis=1).astype(int)
    out_i = np.full((len(Q), 2), -1)
    out_d = np.full((len(Q), 2), np.inf)
    for q, row in enumerate(np.unpackbits(Q, axis=1).astype(int)):
        d = (bits != row).sum(1)
        order = np.lexsort((cand, d))
        if not len(order):
            continue
        out_i[q, 0], out_d[q, 0] = cand[order[0]], d[order[0]]
        if separation == 0:
            if len(order) > 1:
                out_i[q, 1], out_d[q, 1] = cand[order[1]], d[order[1]]
            continue
        top = order[:K]
        p0 = positions[cand[top[0]]]
        far = [j for j in top[1:] if np.linalg.norm(positions[cand[j]] - p0) > separation]
        pick = far[0] if far else (top[-1] if len(top) == K else None)
        if pick is not None:
            out_i[q, 1], out_d[q, 1] = cand[pick], d[pick]
    return out_i, out_d


def hloc_file(path, images, transposed=True, dtype=np.uint8):
    """A features.h5 written by h5py in hloc's layout: group per image name,
    keypoints (n, 2), descriptors (D, n), scores (n,), image_size (2,)."""
    with h5py.File(path, "w") as f:
        for name, (kp, desc) in images.items():
            g = f.create_group(name)
            g.create_dataset("keypoints", data=kp.astype(np.float32))
            g.create_dataset("descriptors", data=(desc.T if transposed else desc).astype(dtype))
            g.create_dataset("scores", data=np.ones(len(kp), np.float32))
            g.create_dataset("image_size", data=np.array([640, 480]))
    return path


# ------------------------------------------------------------------ Hamming search
@pytest.mark.parametrize("m", [32, 61, 3])
def test_hamming_2nn_equals_numpy_brute_force(m):
    rng = np.random.default_rng(m)
    codes = rng.integers(0, 256, (300, m), dtype=np.uint8)
    codes[7] = codes[3]                                            # a tie: the lower index first
    Q = rng.integers(0, 256, (40, m), dtype=np.uint8)
    Q[0] = codes[3]
    P = rng.uniform(-1, 1, (300, 3)).astype(np.float32)
    for cand, sep in ((None, 0.0), (rng.choice(300, 120, replace=False), 0.0), (None, 0.4),
                      (np.r_[rng.choice(300, 9), 5, 5], 0.7)):
        idx, d = L.hamming_search_2nn(codes, Q, cand, positions=P, separation=sep)
        ri, rd_ = hamming_2nn_reference(codes, Q, cand, P, sep)
        np.testing.assert_array_equal(idx, ri)
        np.testing.assert_array_equal(d, rd_)
    assert tuple(idx[0]) != (7, 3) and L.hamming_search_2nn(codes, Q[:1])[0][0, 0] == 3


def test_pack_bits_is_numpy_packbits_and_refuses_bad_bits():
    bits = np.random.default_rng(0).integers(0, 2, (9, 64)).astype(np.float32)
    np.testing.assert_array_equal(L.pack_bits(bits), np.packbits(bits.astype(np.uint8), axis=1))
    with pytest.raises(ValueError, match=r"D a multiple of 8 bits, got D = 60"):
        L.pack_bits(bits[:, :60])
    bits[2, 5] = 0.5
    with pytest.raises(ValueError, match=r"bits 0 or 1, found 0\.5.* at \(2, 5\)"):
        L.pack_bits(bits)


def test_hamming_search_refuses_bad_shapes():
    codes = np.zeros((5, 4), np.uint8)
    with pytest.raises(ValueError, match=r"queries must have 4 bytes \(the landmarks'\), got 3"):
        L.hamming_search_2nn(codes, np.zeros((2, 3), np.uint8))
    with pytest.raises(ValueError, match=r"candidate 9 out of range \[0, 5\)"):
        L.hamming_search_2nn(codes, np.zeros((2, 4), np.uint8), np.array([1, 9]))
    with pytest.raises(ValueError, match=r"separation > 0 needs the positions"):
        L.hamming_search_2nn(codes, np.zeros((2, 4), np.uint8), separation=0.1)


# ------------------------------------------------------------------ a synthetic binary scene
def scene(seed=0, n=400, dim=256):
    """Landmarks on a wall 3-5 m ahead, random bits per landmark, a query camera."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(3, 5, n)])
    bits = rng.integers(0, 2, (n, dim)).astype(np.float32)
    R = quat_to_rotmat(np.array([np.cos(0.05), 0.0, np.sin(0.05), 0.0]))   # camera-to-world
    c = np.array([0.1, -0.05, 0.2])
    xc = (X - c) @ R                                                   # world -> camera
    K = np.array([[INTR["fx"], 0, INTR["cx"]], [0, INTR["fy"], INTR["cy"]], [0, 0, 1]])
    uv = (xc @ K.T)[:, :2] / xc[:, 2:]
    inside = (uv[:, 0] > 0) & (uv[:, 0] < 640) & (uv[:, 1] > 0) & (uv[:, 1] < 480)
    q = bits[inside].copy()
    flip = rng.random(q.shape) < 0.05                                   # 5 % of the bits flipped
    q[flip] = 1 - q[flip]
    truth = np.r_[rotmat_to_quat(R), c]
    return X, bits, uv[inside] + rng.normal(0, 0.3, (inside.sum(), 2)), q, truth, K


def test_binary_map_localizes_to_the_true_pose():
    X, bits, kp, q, truth, K = scene()
    m = L.LandmarkMap.binary(X.astype(np.float32), np.packbits(bits.astype(np.uint8), axis=1))
    assert m.is_binary and m.dim == 256 and len(m) == len(X)
    prior = truth + np.r_[0, 0, 0, 0, 0.3, -0.2, 0.2]
    opt = L.LandmarkQueryOptions(image_width=640, image_height=480)
    r = m.localize(kp, q, K, prior, opt)
    assert r.refined and r.num_inliers >= 0.9 * len(kp)
    assert np.linalg.norm(r.pose[4:] - truth[4:]) < 0.01
    assert min(np.linalg.norm(r.pose[:4] - truth[:4]), np.linalg.norm(r.pose[:4] + truth[:4])) < 1e-3
    with pytest.raises(ValueError, match=r"descriptors must have d = 256 columns \(bits of the binary map\), got 128"):
        m.localize(kp, q[:, :128], K, prior, opt)
    with pytest.raises(ValueError, match=r"a binary map has no PQ codebook"):
        m.codebook


def binary_map_data(seed=0, n=60):
    X, bits, *_ = scene(seed, n=n)
    kind = UserKind("my-orb", 256, True)
    F = [np.array([i % 5]) for i in range(n)]
    data, stats = map_from_pool((X, bits, F, n), 5, INTR, n_landmarks=n, feature=kind)
    return data, stats, kind, X, bits


def test_binary_map_sections_hold_raw_bits_and_no_codebook():
    data, stats, kind, X, bits = binary_map_data()
    assert stats["pq_m"] is None and data.binary and data.user_kind == kind
    secs = {t: b for t, b, _ in data.sections()}
    assert sorted(secs) == [b"CAMK", b"LKND", b"LMKS"]
    # LKND as docs/model-format.md lays it out
    assert secs[b"LKND"] == struct.pack("<IIIIII", 1, 1, 256, 256, 1, 6) + b"my-orb\0\0"
    ver, n, m, feature, maxf = struct.unpack_from("<IIIII", secs[b"LMKS"])
    assert (ver, n, m, feature) == (2, 60, 32, 256)
    codes = np.frombuffer(secs[b"LMKS"], np.uint8, n * m, 44 + 6 * n).reshape(n, m)
    np.testing.assert_array_equal(np.unpackbits(codes, axis=1), bits.astype(np.uint8))
    data.check()                                                     # the C++ reader accepts them


def test_binary_map_survives_the_model_file(tmp_path):
    data, _, kind, X, bits = binary_map_data()
    sc = make_scene(100, 5, d=16, seed=0)
    est = SASSE(r=4, random_state=0).fit(sc.X_train, sc.poses_train)
    path = model_io.save(est, tmp_path / "m.sasse", extra_sections=data.sections())
    m = model_io.load(path)
    rows = [r for r in _core.local_features(m) if r["user"]]
    assert [(r["code"], r["name"], r["dim"], r["binary"]) for r in rows] == [(256, "my-orb", 256, True)]
    back = LandmarkMapData.from_model(m)
    assert back.user_kind == kind and back.binary
    np.testing.assert_array_equal(back.codes, data.codes)
    core = L.from_model(m)
    assert core["map"].is_binary and core["feature_kind"] == 256
    loc = sasse.Localizer.load(path)
    assert loc.landmarks.user_kind == kind and loc._landmark_core.is_binary


def test_float_user_kind_goes_through_pq(tmp_path):
    rng = np.random.default_rng(1)
    n = 200
    X = rng.uniform(-1, 1, (n, 3))
    D = rng.normal(size=(n, 64)).astype(np.float32)
    kind = UserKind("my-float", 64, False)
    data, stats = map_from_pool((X, D, [np.array([0])] * n, n), 1, INTR, n_landmarks=n, pq_m=8, pq_bits=4,
                                feature=kind)
    assert stats["pq_m"] == 8 and not data.binary and data.codebook.shape == (8, 16, 8)
    assert sorted(t for t, _, _ in data.sections()) == [b"CAMK", b"LKND", b"LMKS", b"LMPQ"]
    data.check()


# ------------------------------------------------------------------ the file rules
def test_lmks_of_a_binary_kind_beside_a_codebook_is_refused():
    data, *_ = binary_map_data()
    secs = {t.decode(): b for t, b, _ in data.sections()}
    secs["LMPQ"] = struct.pack("<IIII", 1, 32, 4, 8) + np.zeros(32 * 4 * 8, "<f2").tobytes()
    with pytest.raises(sasse.FormatError, match=r"'LMKS' section: feature: expected a real-valued kind .* found 256 "
                                                r"\(binary my-orb: its landmarks are raw bits, without 'LMPQ'\)"):
        _core.validate_sections(secs, source="t")


def test_user_kind_whose_dim_differs_from_the_stored_bytes_is_refused():
    data, *_ = binary_map_data()
    secs = {t.decode(): b for t, b, _ in data.sections()}
    secs["LKND"] = feature_kinds_section([UserKind("my-orb", 512, True)])[1]
    with pytest.raises(sasse.FormatError, match=r"'LMKS' section: m: expected 64 \(the bytes of binary kind my-orb, "
                                                r"D = 512\), found 32"):
        _core.validate_sections(secs, source="t")


def test_float_kind_without_its_codebook_is_refused():
    data, *_ = binary_map_data()
    secs = {t.decode(): b for t, b, _ in data.sections()}
    secs["LKND"] = feature_kinds_section([UserKind("my-orb", 256, False)])[1]
    with pytest.raises(sasse.FormatError, match=r"'LMKS' section: expected an 'LMPQ' section beside it, found none"):
        _core.validate_sections(secs, source="t")


def test_map_builder_refuses_a_kind_whose_dim_differs_from_the_descriptors():
    X, bits, *_ = scene(n=80)
    with pytest.raises(ValueError, match=r"descriptors have D = 256, expected 512 for feature 'wide'"):
        map_from_pool((X, bits, [np.array([0])] * 80, 80), 1, INTR, feature=UserKind("wide", 512, True))
    from sasse.landmarks.build import build_map

    feats = [(np.zeros((3, 2)), np.zeros((3, 128), np.float32))]
    with pytest.raises(UserFeatureError, match=r"features: 0: descriptors must have shape \(n, 256\) \(the kind "
                                               r"'my-orb'\), got \(3, 128\)"):
        build_map(None, np.zeros((1, 7)), ["a"], INTR, features=feats, feature=UserKind("my-orb", 256, True),
                  depths=[np.ones((480, 640))])


# ------------------------------------------------------------------ hloc's features.h5
def test_read_features_of_an_hloc_file(tmp_path):
    rng = np.random.default_rng(0)
    imgs = {"seq-01/frame-000000.color.png": (rng.uniform(0, 600, (30, 2)), rng.integers(0, 256, (30, 32))),
            "seq-01/frame-000001.color.png": (rng.uniform(0, 600, (12, 2)), rng.integers(0, 256, (12, 32)))}
    path = hloc_file(tmp_path / "feats-orb.h5", imgs)
    kind, feats = read_features(path, list(imgs)[::-1])
    assert kind == UserKind("feats-orb", 256, True)
    for f, (kp, d) in zip(feats, list(imgs.values())[::-1]):
        np.testing.assert_allclose(f.keypoints, kp.astype(np.float32))
        np.testing.assert_array_equal(f.descriptors, np.unpackbits(d.astype(np.uint8), axis=1))
        assert f.image_size == (640, 480) and f.descriptors.dtype == np.float32
    # a float file (float16 as hloc's as_half), transposed (D, n)
    D = rng.normal(size=(20, 96))
    path2 = hloc_file(tmp_path / "sp.h5", {"a.png": (rng.uniform(0, 9, (20, 2)), D)}, dtype=np.float16)
    kind, (f,) = read_features(path2, ["a.png"], name="superpoint-ish")
    assert kind == UserKind("superpoint-ish", 96, False)
    np.testing.assert_allclose(f.descriptors, D.astype(np.float16).astype(np.float32))


def test_write_features_is_hloc_layout(tmp_path):
    rng = np.random.default_rng(2)
    kind, feats = user_features([rng.uniform(0, 100, (7, 2))], [rng.integers(0, 256, (7, 32), dtype=np.uint8)],
                                name="my-orb")
    path = write_features(tmp_path / "f.h5", {"x/y.png": feats[0]}, kind)
    with h5py.File(path, "r") as f:
        g = f["x"]["y.png"]
        assert g["descriptors"].shape == (32, 7) and g["descriptors"].dtype == np.uint8
        np.testing.assert_array_equal(np.unpackbits(g["descriptors"][()].T, axis=1), feats[0].descriptors)
        assert f.attrs["sasse_feature"] == "my-orb"
    k2, (f2,) = read_features(path, ["x/y.png"])
    assert k2 == kind
    np.testing.assert_array_equal(f2.descriptors, feats[0].descriptors)


def test_h5_without_the_image_is_refused(tmp_path):
    path = hloc_file(tmp_path / "f.h5", {"a.png": (np.zeros((3, 2)), np.zeros((3, 32)))})
    with pytest.raises(UserFeatureError, match=r"f\.h5: no group for image 'b\.png' \(the file holds 1 images\)") as e:
        read_features(path, ["a.png", "b.png"])
    assert e.value.source.endswith("f.h5")
    with pytest.raises(UserFeatureError, match=r"missing\.h5: no such features file"):
        read_features(tmp_path / "missing.h5", ["a.png"])
    (tmp_path / "text.h5").write_text("not hdf5")
    with pytest.raises(UserFeatureError, match=r"text\.h5: not an HDF5 features file"):
        read_features(tmp_path / "text.h5", ["a.png"])


def test_mismatched_counts_are_refused(tmp_path):
    path = hloc_file(tmp_path / "f.h5", {"a.png": (np.zeros((3, 2)), np.zeros((4, 32)))})
    with pytest.raises(UserFeatureError, match=r"f\.h5: a\.png: keypoints and descriptors must have the same count n, "
                                               r"got 3 keypoints and 4 descriptors") as e:
        read_features(path, ["a.png"])
    assert e.value.image == "a.png"
    with pytest.raises(UserFeatureError, match=r"features: 1: keypoints and descriptors must have the same count n"):
        user_features([np.zeros((2, 2)), np.zeros((2, 2))], [np.zeros((2, 8)), np.zeros((3, 8))])


def test_binary_dim_not_a_multiple_of_8_is_refused():
    with pytest.raises(UserFeatureError, match=r"features: 0: binary descriptors must have D a multiple of 8 bits, "
                                               r"got D = 12"):
        user_features([np.zeros((2, 2))], [np.zeros((2, 12), bool)])
    with pytest.raises(ValueError, match=r"a binary feature's dim must be a multiple of 8 .* got 12"):
        UserKind("odd", 12, True)


def test_bad_kind_names_are_refused():
    with pytest.raises(ValueError, match=r"feature name 'orb' is a built-in kind"):
        UserKind("orb", 256, True)
    with pytest.raises(ValueError, match=r"1-64 characters of \[a-z0-9_-\], got 'My ORB'"):
        UserKind("My ORB", 256, True)


# ------------------------------------------------------------------ queries
def test_query_of_another_kind_or_dimension_is_refused():
    kind = UserKind("my-orb", 256, True)
    ok = UserFeatures(np.zeros((4, 2)), np.zeros((4, 256), np.float32))
    check_query_features(kind, ok)
    check_query_features(kind, UserFeatures(np.zeros((4, 2)), np.full((4, 32), 7, np.uint8)))   # packed bytes
    with pytest.raises(UserFeatureError, match=r"^query: descriptors must have D = 256 \(my-orb, bits\), got shape "
                                               r"\(4, 128\)$"):
        check_query_features(kind, UserFeatures(np.zeros((4, 2)), np.zeros((4, 128), np.float32)))

    class Tagged:
        kind = "rootsift"
        descriptors = np.zeros((4, 256))
    with pytest.raises(UserFeatureError, match=r"^query: features of kind 'rootsift', expected the model's 'my-orb'$"):
        check_query_features(kind, Tagged())


def test_image_query_to_a_user_feature_map_is_refused(tmp_path):
    kind = {"name": "my-orb", "dim": 256, "binary": True, "code": 256}      # a row of _core.local_features(model)
    for image in (np.zeros((48, 64), np.uint8), np.zeros((48, 64, 3), np.uint8), tmp_path / "q.png", "q.png"):
        with pytest.raises(UserFeatureError, match=r"^query: this model's local features are the user's own kind "
                                                   r"'my-orb' \(D = 256, binary\), which sasse cannot compute"):
            check_query_features(kind, image)


# ------------------------------------------------------------------ sasse train --features
@pytest.fixture(scope="module")
def rendered_with_features(tmp_path_factory):
    """A small rendered scene with depth and an hloc features.h5 of OpenCV's ORB (a
    feature the map builder does not extract), written by h5py in hloc's layout."""
    import cv2

    from sasse.datasets import load_7scenes
    from sasse.datasets import render as rd

    out = tmp_path_factory.mktemp("userfeat")
    rd.render_dataset(out / "scene", n_sequences=2, frames_per_sequence=12, seed=5, depth=True)
    ds = load_7scenes(out / "scene")
    orb = cv2.ORB_create(500)
    imgs = {}
    for p in ds.image_paths:
        kps, desc = orb.detectAndCompute(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), None)
        imgs[p.relative_to(ds.root).as_posix()] = (np.array([k.pt for k in kps]), desc)
    return out / "scene", hloc_file(out / "orb.h5", imgs), imgs


@pytest.mark.slow
def test_train_with_an_hloc_features_file(rendered_with_features, tmp_path, capsys):
    from sasse.cli import main

    scene, h5, imgs = rendered_with_features
    model = tmp_path / "m.sasse"
    assert main(["train", str(scene), "-o", str(model), "--features", str(h5), "--landmarks", "depth",
                 "--budget", "60KB"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith(f"{model}: ") and "of the user's user-orb (D = 256, bits)" in line
    assert model.stat().st_size <= 60_000
    assert main(["info", str(model)]) == 0
    assert "landmarks (user-orb), raw bits, 32 bytes each, the user's own kind" in capsys.readouterr().out
    m = model_io.load(model)
    assert [r["name"] for r in _core.local_features(m) if r["user"]] == ["user-orb"]      # orb.h5: not the built-in
    back = LandmarkMapData.from_model(m)
    assert back.binary and back.user_kind.dim == 256 and back.user_kind.code == 256
    d = _core.descriptor_section(m)
    assert d["local"] == 256 and d["K"] * d["D"] == m.dim
    # a test frame's own features refine against the map (the query engineer's path aside)
    name = next(n for n in imgs if n.startswith("seq-02"))
    kind, (f,) = read_features(h5, [name])
    check_query_features(back.user_kind, f)
    from sasse.features.vlad import VLAD

    prior = m.predict(VLAD(n_clusters=d["K"]).set_codebook(d["codebook"]).encode(f.descriptors))
    r = back.core().localize(f.keypoints, f.descriptors, back.K, prior,
                             L.LandmarkQueryOptions(image_width=640, image_height=480))
    # the one query path: the same features give the same pose, one extraction for both
    loc = sasse.load(model)
    assert loc.shared_extraction and loc.extractor.dim == 256
    res = loc.localize(sasse.Features(f.keypoints, f.descriptors, f.image_size))
    np.testing.assert_allclose(res.prior, prior, atol=1e-5)
    assert res.refined == r.refined and res.num_matches == r.num_matches
    np.testing.assert_allclose(res.pose, r.pose, atol=1e-6)
    with pytest.raises(UserFeatureError, match=r"^query: this model's local features are the user's own kind "
                                               r"'user-orb' \(D = 256, binary\), which sasse cannot compute"):
        loc.localize(scene / name)
    with pytest.raises(ValueError, match=r"features have D = 128, the model's map's local features 'user-orb' have "
                                         r"D = 256"):
        loc.localize(sasse.Features(f.keypoints, f.descriptors[:, :128], f.image_size))


@pytest.mark.slow
def test_train_with_features_refuses_bad_input_in_one_line(rendered_with_features, tmp_path, capsys):
    from sasse.cli import main

    scene, h5, imgs = rendered_with_features
    partial = hloc_file(tmp_path / "partial.h5", dict(list(imgs.items())[:3]))
    assert main(["train", str(scene), "-o", str(tmp_path / "a.sasse"), "--features", str(partial),
                 "--landmarks", "depth"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "partial.h5: no group for image 'seq-01/frame-000003.color.png'" in err[0]
    assert main(["train", str(scene), "-o", str(tmp_path / "b.sasse"), "--features", str(h5),
                 "--landmarks", "none"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs its landmark map: --landmarks auto, depth, sfm or triangulate" in err[0]
    assert not (tmp_path / "a.sasse").exists() and not (tmp_path / "b.sasse").exists()


def test_user_features_experiment_is_registered_and_skips_what_it_cannot_run():
    from types import SimpleNamespace

    from sasse.experiments.registry import EXPERIMENTS

    fn = EXPERIMENTS["user-features"].fn
    sec = fn(SimpleNamespace(quick=True, dataset=None, cache_dir=None), None)
    assert sec.parts[0][1].startswith("Not run: a quick run")
    sec = fn(SimpleNamespace(quick=False, dataset=None, cache_dir=None), None)
    assert sec.parts[0][1].startswith("Not run: the dataset is not a 7-Scenes folder with depth images")
