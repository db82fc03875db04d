"""bench/export_scene.py: a rendered scene exported as a COLMAP model (pycolmap's writer)
and as mapping/query kaptures (the kapture package's writer) reads back, through sasse's
loaders, with the poses of the 7-Scenes pose files (numpy, projected onto SO(3) by SVD),
the scene's intrinsics and its split; pycolmap and kapture read the files back too.
"""
import numpy as np
import pytest

from sasse.datasets import load_dataset
from sasse.datasets import render as rd
from sasse.pose import quat_to_rotmat

pycolmap = pytest.importorskip("pycolmap")
kapture = pytest.importorskip("kapture")


def _pose_files(scene):
    """name -> (R camera-to-world (3, 3), centre (3,)) of the pose files, by numpy alone."""
    out = {}
    for f in sorted(scene.glob("seq-*/frame-*.pose.txt")):
        T = np.loadtxt(f)
        U, _, Vt = np.linalg.svd(T[:3, :3])
        out[f"{f.parent.name}/{f.name.replace('.pose.txt', '.color.png')}"] = (U @ Vt, T[:3, 3])
    return out


def _check_poses(ds, truth):
    for p, pose in zip(ds.image_paths, ds.poses):
        R, c = truth[f"{p.parent.name}/{p.name}"]
        np.testing.assert_allclose(quat_to_rotmat(pose[:4]), R, atol=1e-9, rtol=0)
        np.testing.assert_allclose(pose[4:], c, atol=1e-9, rtol=0)


@pytest.fixture(scope="module")
def exported(tmp_path_factory, export_scene):
    root = tmp_path_factory.mktemp("exports")
    scene = rd.render_dataset(root / "scene", n_sequences=3, frames_per_sequence=8, seed=3, depth=True)
    ex = export_scene
    ex.write_colmap(scene, root / "colmap")
    ex.write_colmap(scene, root / "colmap-text", binary=False)
    ex.write_colmap(scene, root / "colmap-nopoints", points=False)
    ex.write_kapture(scene, root / "kapture")
    return root, scene


def test_colmap_export_reads_back(exported):
    from sasse.datasets import load_7scenes
    from sasse.landmarks.build import choose_source

    root, scene = exported
    ref, truth = load_7scenes(scene), _pose_files(scene)
    want = {f"{p.parent.name}/{p.name}": s for p, s in zip(ref.image_paths, ref.splits)}
    for kind, source in (("colmap", "sfm"), ("colmap-text", "sfm"), ("colmap-nopoints", "triangulate")):
        ws = root / kind
        ds = load_dataset(ws, test_list=ws / "test_list.txt")
        assert ds.info["layout"] == "colmap" and ds.info["binary"] == (kind != "colmap-text")
        assert len(ds) == 24 and {f"{p.parent.name}/{p.name}": s for p, s in zip(ds.image_paths, ds.splits)} == want
        assert set(ds.split("train").sequences) == {"seq-01", "seq-02"} and set(ds.split("test").sequences) == {"seq-03"}
        _check_poses(ds, truth)
        for k in ("fx", "fy", "cx", "cy", "width", "height"):
            assert ds.intrinsics[k] == ref.intrinsics[k], k
        assert choose_source(ds.split("train"))[0] == source
        # pycolmap's own reader: the poses (world-to-camera), the camera, the tracks
        rec = pycolmap.Reconstruction(str(ws / "sparse" / "0"))
        assert rec.num_reg_images() == 24
        for im in rec.images.values():
            R, c = truth[im.name]
            cw = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
            np.testing.assert_allclose(cw.rotation.matrix(), R.T, atol=1e-9, rtol=0)
            np.testing.assert_allclose(cw.translation, -R.T @ c, atol=1e-9, rtol=0)
        np.testing.assert_allclose(rec.cameras[1].params, [525, 525, 319.5, 239.5])
        if source == "sfm":
            assert rec.num_points3D() > 500 and rec.compute_mean_track_length() >= 2
            # every observation is a keypoint where its point projects (depth rounded
            # to the pixel and to the millimetre, so about a pixel)
            assert rec.compute_mean_reprojection_error() < 1.0
            test_ids = {im.image_id for im in rec.images.values() if want[im.name] == "test"}
            assert all(el.image_id not in test_ids for p in rec.points3D.values() for el in p.track.elements)
        else:
            assert rec.num_points3D() == 0


def test_kapture_export_reads_back(exported):
    import kapture.io.csv as kcsv

    from sasse.datasets import load_7scenes
    from sasse.landmarks.build import choose_source

    root, scene = exported
    ref, truth = load_7scenes(scene), _pose_files(scene)
    ds = load_dataset(root / "kapture")
    assert ds.info["layout"] == "kapture (mapping + query)"
    want = {f"{p.parent.name}/{p.name}": s for p, s in zip(ref.image_paths, ref.splits)}
    assert {f"{p.parent.name}/{p.name}": s for p, s in zip(ds.image_paths, ds.splits)} == want
    _check_poses(ds, truth)
    for k in ("fx", "fy", "cx", "cy", "width", "height"):
        assert ds.intrinsics[k] == ref.intrinsics[k], k
    assert choose_source(ds.split("train"))[0] == "triangulate"
    # one camera, the sequences in folders of records_data (as kapture's 7-Scenes importer
    # lays them out): one sequence each, in frame order, as the source has them
    names = [f"{p.parent.name}/{p.name}" for p in ds.image_paths]
    assert list(ds.sequences) == [("query/cam0" if n.startswith("seq-03") else f"mapping/cam0/{n[:6]}") for n in names]
    src_frame = {f"{p.parent.name}/{p.name}": f for p, f in zip(ref.image_paths, ref.frames)}
    assert list(ds.frames) == [src_frame[n] for n in names]
    # kapture's own reader: world-to-camera poses of the records, the camera
    for part, split in (("mapping", "train"), ("query", "test")):
        kd = kcsv.kapture_from_dir(str(root / "kapture" / part))
        assert kd.sensors["cam0"].camera_params == [640, 480, 525, 525, 319.5, 239.5]
        names = {ts: name for ts, _, name in kapture.flatten(kd.records_camera)}
        assert sorted(names.values()) == sorted(n for n, s in want.items() if s == split)
        for ts, name in names.items():
            R, c = truth[name]
            pose = kd.trajectories[ts, "cam0"]
            np.testing.assert_allclose(pose.inverse().t_raw, c, atol=1e-9, rtol=0)
            np.testing.assert_allclose(quat_to_rotmat(np.array(pose.r_raw)), R.T, atol=1e-9, rtol=0)


def test_sfm_points_merge_by_position_and_keep_one_observation_per_frame(export_scene):
    ex = export_scene
    K = np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
    poses = np.array([[1.0, 0, 0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0.1, 0, 0], [1.0, 0, 0, 0, 0.2, 0, 0]])
    z = 2.01
    depth = np.full((80, 100), z)
    # one world point seen by the three frames, twice (0.2 px apart) in frame 1; another
    # seen by frame 0 only (a track of one view is dropped)
    uv = [np.array([[75.5, 40.0], [10.0, 10.0]]), np.array([[70.5, 40.0], [70.7, 40.0]]), np.array([[65.5, 40.0]])]
    feats = [(u, np.zeros((len(u), 3), np.uint8)) for u in uv]
    xyz, rgb, obs = ex.sfm_points(feats, [depth] * 3, poses, K)
    assert xyz.shape == (1, 3) and rgb.shape == (1, 3)
    x = [(75.5 - 50) / 100 * z, (70.5 - 50) / 100 * z + 0.1, (65.5 - 50) / 100 * z + 0.2]
    np.testing.assert_allclose(xyz[0], [np.mean(x), 0, z], atol=1e-12)
    assert obs.tolist() == [[0, 0, 0], [0, 1, 0], [0, 2, 0]]
