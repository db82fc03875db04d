"""End to end: `sasse train --landmarks` on a rendered scene with depth, the
map in the file, `sasse info`, and Localizer.localize refining against the true poses."""
import json
from re import search

import numpy as np
import pytest

from sasse import LandmarkQueryOptions, Localizer, LocalizerOptions
from sasse.cli import main
from sasse.datasets import load_7scenes
from sasse.datasets import render as rd
from sasse.pose import rotation_error_deg, translation_error


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("lmk")
    rd.render_dataset(out / "depth", n_sequences=2, frames_per_sequence=24, seed=2, depth=True)
    rd.render_dataset(out / "plain", n_sequences=2, frames_per_sequence=24, seed=2, depth=False)
    return out


@pytest.mark.slow
def test_train_with_depth_landmarks_refines_to_centimetres(scene, tmp_path, capsys):
    model = tmp_path / "m.sasse"
    assert main(["train", str(scene / "depth"), "-o", str(model), "--landmarks", "auto", "--r", "8",
                 "--clusters", "1", "--jobs", "1"]) == 0
    assert main(["info", str(model)]) == 0
    out = capsys.readouterr().out
    assert "landmark map: " in out and "RootSIFT".lower() in out.lower()
    # a fixed SASSE configuration still gets its candidate mode and acceptance chosen on
    # validation, and the default options are what the file says
    acc = search(r"map search: candidate mode '([a-z ]+)', refined when >= (\d+) inliers and inlier ratio >= "
                 r"([\d.]+)", out)
    assert acc is not None, out
    # the fixed configuration's map had a budget of its own: info compares the map with it
    # (it compared the whole file, and said "over")
    meta = Localizer.load(model).core.metadata["map_search"]
    assert meta["sasse_budget"] is None and meta["map_bytes"] <= meta["budget_bytes"]
    assert f"map {meta['map_bytes']:,} bytes on disk within its budget of {meta['budget_bytes']:,}" in out, out
    loc = Localizer.load(model)
    opts = loc.default_options.landmarks
    assert (opts.min_inliers, opts.min_inlier_ratio) == (int(acc.group(2)), pytest.approx(float(acc.group(3))))
    assert loc.landmarks is not None and len(loc.landmarks) >= 64
    ds = load_7scenes(scene / "depth").split("train")
    te, re, prior_te = [], [], []
    no_refine = LocalizerOptions(refine=False)
    for path, truth in zip(ds.image_paths[::3], ds.poses[::3]):
        r = loc.localize(path)
        np.testing.assert_array_equal(loc.localize(path, options=no_refine).pose, r.prior)
        te.append(translation_error(r.pose[None, 4:], truth[None, 4:])[0])
        re.append(rotation_error_deg(r.pose[None, :4], truth[None, :4])[0])
        prior_te.append(translation_error(r.prior[None, 4:], truth[None, 4:])[0])
        assert r.refined and r.seconds_features > 0 and r.seconds_matching > 0 and r.seconds_ransac > 0
    # Training frames seen again (the scene's intrinsics.txt gives the renderer's camera).
    assert np.median(te) < 0.02 and np.median(re) < 0.5
    assert np.median(te) < np.median(prior_te)
    # `sasse localize` refines too (and --no-refine keeps SASSE's poses)
    paths = [str(p) for p in ds.image_paths[:6:3]]
    for flag, key in (([], "pose"), (["--no-refine"], "prior")):
        out_file = tmp_path / f"poses{len(flag)}.json"
        assert main(["localize", str(model), *paths, "--output", str(out_file), "--convention",
                     "camera-to-world", *flag]) == 0
        got = np.array([[row[k] for k in ("qw", "qx", "qy", "qz", "tx", "ty", "tz")]
                        for row in json.loads(out_file.read_text())["poses"]])
        want = np.array([getattr(r, key) for r in loc.localize(paths)])
        np.testing.assert_allclose(got, want, atol=1e-5)
    # `sasse localize --sequence` tracks a sequence: the poses of Localizer.track, and
    # within 2 cm of the truth
    seq_paths = [str(p) for p in ds.image_paths[:8]]
    out_file = tmp_path / "track.json"
    assert main(["localize", str(model), *seq_paths, "--sequence", "--output", str(out_file), "--convention",
                 "camera-to-world"]) == 0
    got = np.array([[row[k] for k in ("qw", "qx", "qy", "qz", "tx", "ty", "tz")]
                    for row in json.loads(out_file.read_text())["poses"]])
    tracked = loc.track(seq_paths)
    np.testing.assert_allclose(got, np.array([r.pose for r in tracked]), atol=1e-5)
    assert any(r.tracked for r in tracked)
    assert np.median(translation_error(got[:, 4:], ds.poses[:8, 4:])) < 0.02
    # `sasse eval`: one query per frame gives the sasse and the refined rows, with stage times
    capsys.readouterr()
    assert main(["eval", str(model), str(scene / "depth"), "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "sasse + landmarks" in out
    assert search(r"sasse \+ landmarks, median ms a query: features [\d.]+, descriptor [\d.]+, prior [\d.]+, "
                     r"matching [\d.]+, ransac [\d.]+, total [\d.]+", out)


@pytest.mark.slow
def test_depth_landmarks_need_depth_files(scene, tmp_path):
    from sasse.landmarks.build import build_for_dataset

    tr = load_7scenes(scene / "plain").split("train")
    with pytest.raises(ValueError, match=r"--landmarks depth needs a frame-XXXXXX.depth.png beside every "
                                         r"training image; 24 are missing"):
        build_for_dataset(tr, "depth", log=lambda *_: None)
    with pytest.raises(ValueError, match=r"landmarks must be one of \('auto', 'depth', 'sfm', 'triangulate'\), "
                                         r"got 'lidar'"):
        build_for_dataset(tr, "lidar", log=lambda *_: None)


@pytest.mark.slow
def test_a_query_retries_all_landmarks_when_the_prior_is_off(scene):
    """A prior turned half a turn sees none of the frame's landmarks: restricted matching
    falls back to it; retry_all matches again over every landmark and refines."""
    from sasse.estimator import SASSE
    from sasse.landmarks.build import build_for_dataset
    from sasse.pose import quat_to_rotmat, rotmat_to_quat
    from sasse.synthetic import make_scene

    syn = make_scene(60, 5, d=16, seed=0)
    loc = Localizer(SASSE(r=4, n_clusters=1).fit(syn.X_train, syn.poses_train))
    ds = load_7scenes(scene / "depth").split("train")
    loc.set_landmarks(build_for_dataset(ds, "depth", log=lambda m: None, n_landmarks=800)[0])
    path, truth = ds.image_paths[5], ds.poses[5]
    R = quat_to_rotmat(truth[:4]) @ np.diag([-1.0, 1.0, -1.0])     # 180 degrees about the camera y axis
    prior = np.r_[rotmat_to_quat(R), truth[4:]]
    kp, desc = loc.extractor.keypoints_and_descriptors(path)
    w, h = int(loc.landmarks.intrinsics["width"]), int(loc.landmarks.intrinsics["height"])
    core, K = loc.landmarks.core(), loc.landmarks.K
    off = core.localize(kp, desc, K, prior, LandmarkQueryOptions(retry_all=False, image_width=w, image_height=h))
    assert not off.refined and off.num_candidates < 12
    np.testing.assert_array_equal(off.pose, prior)
    r = core.localize(kp, desc, K, prior, LandmarkQueryOptions(image_width=w, image_height=h))
    assert r.retried_all and r.refined and translation_error(r.pose[None, 4:], truth[None, 4:])[0] < 0.02
    assert r.seconds_matching > off.seconds_matching
    with pytest.raises(ValueError, match=r"prior must have shape \(7,\)"):
        core.localize(kp, desc, K, prior[:4])


@pytest.mark.slow
def test_training_extracts_once_for_the_descriptor_and_the_map(scene, tmp_path, monkeypatch):
    """With a map, the default descriptor is VLAD of the map's RootSIFT, and the map is
    built from the training extraction's keypoints (no second RootSIFT pass), so the
    file's query runs one extraction for both."""
    import sasse.landmarks.build as build
    from sasse.workflow import train

    monkeypatch.setattr(build, "rootsift", lambda *a, **k: pytest.fail("a second extraction for the map"))
    res = train(scene / "depth", tmp_path / "m.sasse", landmarks="depth", r=8, clusters=1, n_jobs=1,
                log=lambda *_: None)
    loc = Localizer.load(res["model"])
    assert loc.descriptor.local.kind == "rootsift-map" and loc.landmarks.feature == "rootsift-map"
    assert loc.shared_extraction and loc.model.metadata["descriptor_name"] == "vlad-rootsift-map"
