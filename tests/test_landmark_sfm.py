"""Landmarks from an SfM model: a tiny COLMAP model of a rendered scene.

The fixture is a COLMAP workspace written by pycolmap (COLMAP's own writer, so the
exact on-disk format, binary and text) through bench/export_scene.py: every rendered
frame registered with its known pose; the 3-D points are SIFT keypoints of the training
frames back-projected with the rendered depth and merged into tracks by their 3-D
position, each observation a detected keypoint.  References: pycolmap's reader for the
tracks, numpy brute force for the descriptor lookup, the renderer's poses for the
localization.
"""

import numpy as np
import pytest

from sasse._core import landmarks as lmk
from sasse.datasets import load_7scenes, load_dataset
from sasse.datasets import render as rd
from sasse.pose import rotation_error_deg, translation_error

pycolmap = pytest.importorskip("pycolmap")


@pytest.fixture(scope="module")
def colmap_scene(tmp_path_factory, export_scene):
    root = tmp_path_factory.mktemp("sfm")
    scene = root / "scene"
    rd.render_dataset(scene, n_sequences=2, frames_per_sequence=14, seed=2, depth=True)
    ds = load_7scenes(scene)
    export_scene.write_colmap(scene, root / "ws")
    export_scene.write_colmap(scene, root / "txt", binary=False)
    return root, scene, ds


@pytest.mark.slow
def test_tracks_match_pycolmap(colmap_scene):
    from sasse.datasets.colmap import read_colmap_model
    from sasse.landmarks.sfm import tracks_from_colmap

    root, _, _ = colmap_scene
    for kind in ("ws", "txt"):
        d = root / kind / "sparse" / "0"
        ref = pycolmap.Reconstruction(str(d))
        model = read_colmap_model(d)
        tracks = tracks_from_colmap(model, {i: i - 1 for i in model.images})
        want = sorted(ref.points3D.items())
        assert len(tracks) == len(want) > 200
        np.testing.assert_allclose(tracks.xyz, np.array([p.xyz for _, p in want]))
        assert len(tracks.frame) == sum(p.track.length() for _, p in want)
        # every observation is the image's keypoint of pycolmap's track element
        k = 0
        for _, p in want[:50]:
            for el in p.track.elements:
                row = np.flatnonzero((tracks.point == k) & (tracks.frame == el.image_id - 1))
                assert len(row) == 1
                np.testing.assert_allclose(tracks.xy[row[0]], ref.images[el.image_id].points2D[el.point2D_idx].xy)
            k += 1


def test_sfm_descriptors_are_the_nearest_detected_keypoints():
    from sasse.landmarks.sfm import SfmTracks, landmarks_from_sfm

    rng = np.random.default_rng(1)
    feats = [(rng.uniform(0, 640, (40, 2)), rng.random((40, 8)).astype(np.float32)) for _ in range(3)]
    xyz = rng.normal(size=(5, 3))
    # point 0: seen in frames 0 and 1 near keypoints 3 and 7; point 1: only far from any keypoint
    xy = [feats[0][0][3] + 0.5, feats[1][0][7] - 0.3, np.array([-50.0, -50.0]), feats[2][0][5]]
    tr = SfmTracks(xyz, np.array([0, 0, 1, 2]), np.array([0, 1, 2, 2]), np.array(xy))
    P, D, F = landmarks_from_sfm(feats, tr, radius=2.0)
    np.testing.assert_allclose(P, xyz[[0, 2]])
    # brute force: the medoid of the two described observations of point 0
    cand = np.stack([feats[0][1][3], feats[1][1][7]])
    med = cand[np.argmin(((cand - cand.mean(0)) ** 2).sum(1))]
    np.testing.assert_array_equal(D[0], med)
    np.testing.assert_array_equal(D[1], feats[2][1][5])
    assert [f.tolist() for f in F] == [[0, 1], [2]]
    with pytest.raises(ValueError, match="radius must be > 0"):
        landmarks_from_sfm(feats, tr, radius=0)
    with pytest.raises(ValueError, match="frame 2, but features has 2 frames"):
        landmarks_from_sfm(feats[:2], tr)


@pytest.mark.slow
def test_sfm_map_localizes_the_test_frames(colmap_scene):
    from sasse._core import pose as ap  # noqa: F401  (the extension is importable)
    from sasse.landmarks.build import build_for_dataset, rootsift

    root, _, _ = colmap_scene
    ds = load_dataset(root / "ws", test_list=root / "ws" / "test_list.txt")
    tr, te = ds.split("train"), ds.split("test")
    from sasse.landmarks.build import dataset_sources

    assert dataset_sources(tr, "auto")[0] == "sfm"          # the workspace's images/ has no depth beside
    data, stats = build_for_dataset(tr, "sfm", log=lambda m: None, n_landmarks=600, pq_m=16, pq_bits=6)
    assert stats["source"] == "sfm" and len(data) >= 200
    core, K = data.core(), data.K
    errs = []
    for p, truth in zip(te.image_paths, te.poses):
        kp, desc = rootsift(p)
        prior = truth.copy()
        prior[4:] += 0.2                                  # a decimetre prior
        r = core.localize(kp, desc, K, prior, lmk.LandmarkQueryOptions(
            restrict_to_prior=False, image_width=640, image_height=480))
        errs.append((translation_error(r.pose[None, 4:], truth[None, 4:])[0],
                     rotation_error_deg(r.pose[None, :4], truth[None, :4])[0], r.refined, r.num_inliers))
    errs = np.array(errs)
    # seq-02 leaves seq-01's ground at its end: a frame or two fall back (measured 13 of 14 refined)
    assert errs[:, 2].mean() >= 0.8
    te_m, re_deg = np.median(errs[:, :2], axis=0)
    assert te_m < 0.02 and re_deg < 0.5


@pytest.mark.slow
def test_sfm_source_needs_a_colmap_model(colmap_scene):
    from sasse.landmarks.build import build_for_dataset

    _, scene, ds = colmap_scene
    with pytest.raises(ValueError, match="--landmarks sfm needs a COLMAP model"):
        build_for_dataset(ds.split("train"), "sfm", log=lambda m: None)


@pytest.mark.slow
def test_cli_train_with_sfm_landmarks_and_a_budget(colmap_scene, tmp_path, capsys):
    from sasse.cli import main
    from sasse.landmarks.budget import map_bytes
    from sasse.model_io import load

    root, _, ref = colmap_scene
    model = tmp_path / "m.sasse"
    # COLMAP's default test split (every 8th image) leaves 24 training frames in two
    # sequences: enough for the one validation rule of the map search (at least 20)
    assert main(["train", str(root / "ws"), "-o", str(model), "--landmarks", "sfm",
                 "--map-budget", "20KB", "--r", "4", "--clusters", "1", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "landmark map " in out
    from sasse.landmarks.mapfile import LandmarkMapData

    lm = LandmarkMapData.from_model(load(model))
    m, ks, _ = lm.codebook.shape
    total = lm.storage_bytes()["total"]
    # the budget counts bytes on disk: the sections with their headers and padding
    on_disk = sum(16 + len(b) + (-len(b)) % 8 for _, b, _ in lm.sections())
    assert on_disk <= 20 * 1024 and on_disk == map_bytes(len(lm), m, ks.bit_length() - 1)
    assert f"landmark map {total:,} bytes" in out


def test_track_element_outside_its_image_is_an_error():
    from sasse.datasets.colmap import ColmapImage, ColmapModel, ColmapPoint3D
    from sasse.landmarks.sfm import tracks_from_colmap

    img = ColmapImage(1, "a.png", np.array([1.0, 0, 0, 0]), np.zeros(3), 1, np.zeros((3, 2)), np.full(3, -1))
    pt = ColmapPoint3D(7, np.zeros(3), np.zeros(3, np.uint8), 0.5, np.array([1]), np.array([5]))
    model = ColmapModel(images={1: img}, points3D={7: pt})
    with pytest.raises(ValueError, match=r"point3D 7: track element \(image 1, keypoint 5\) is outside its image "
                                         r"\(3 keypoints\)"):
        tracks_from_colmap(model, {1: 0})
    assert len(tracks_from_colmap(model, {}).frame) == 0        # images not in the training split are left out
