"""COLMAP and kapture import, the result files for hloc and others, and the CLI's help.

References: hand-computed poses (tests/data/make_interop_fixtures.py describes the
scene), pycolmap (COLMAP's own reader and writer), numpy's 4x4 matrix inverse, and
hloc's own expressions for writing and reading results.
"""
import csv
import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sasse.cli import main
from sasse.datasets import DatasetError, detect_format, load_colmap, load_dataset, load_kapture, read_colmap_model
from sasse.results import (camera_to_world, format_results, read_hloc, world_to_camera, write_results)

DATA = Path(__file__).parent / "data"
COLMAP = DATA / "colmap_scene"
KAPTURE = DATA / "kapture_scene"
GOLDEN = DATA / "golden_v1.sasse"

# Hand-computed camera-to-world poses [qw qx qy qz cx cy cz] of the fixture scene.
# a: camera at (1, 2, 3) looking along world +x: camera x (right) = -y_w, y (down) = -z_w,
#    z (forward) = +x_w, R_c2w = [[0,0,1],[-1,0,0],[0,-1,0]] -> q = [1/2, -1/2, 1/2, -1/2].
# b: identity rotation, C = -t = (-0.5, 0.25, -2).
# c: 180 degrees about z (q_w2c = [0,0,0,1]), C = -R^T t = (1, 0, 0); the conjugate
#    [0,0,0,-1] has qw = 0, so the canonical sign makes z positive.
HAND = {
    "seq1/a.png": [0.5, -0.5, 0.5, -0.5, 1.0, 2.0, 3.0],
    "seq1/b.png": [1.0, 0.0, 0.0, 0.0, -0.5, 0.25, -2.0],
    "seq2/c.png": [0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0],
}


def _qvec2rotmat(q):
    """World-to-camera rotation of a COLMAP/hloc qvec (w first), written out here."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# ------------------------------------------------------------------ COLMAP
@pytest.mark.parametrize("kind", ["bin", "txt"])
def test_colmap_fixture_gives_the_hand_computed_poses(kind):
    ds = load_colmap(COLMAP / f"sparse_{kind}", COLMAP / "images")
    names = [str(p.relative_to(COLMAP / "images")) for p in ds.image_paths]
    assert names == sorted(HAND)                                  # name order, not image-id order
    np.testing.assert_allclose(ds.poses, [HAND[n] for n in names], atol=1e-15)
    assert list(ds.sequences) == ["seq1", "seq1", "seq2"] and list(ds.frames) == [0, 1, 0]
    assert list(ds.splits) == ["test", "train", "train"]          # every 8th in name order: the 1st
    assert ds.info["layout"] == "colmap" and ds.info["binary"] == (kind == "bin")
    assert [ds.info["image_ids"][str(p)] for p in ds.image_paths] == [5, 2, 9]
    sub = ds.split("train")                                       # per-image info is keyed by path
    assert [sub.info["image_ids"][str(p)] for p in sub.image_paths] == [2, 9]
    by = ds.info["intrinsics_by_image"]                           # two cameras: per image
    assert ds.intrinsics is None
    assert by[str(ds.image_paths[0])] == {"model": "PINHOLE", "width": 8, "height": 8,
                                          "params": [500.0, 510.0, 4.0, 3.5], "fx": 500.0, "fy": 510.0,
                                          "cx": 4.0, "cy": 3.5}
    assert by[str(ds.image_paths[2])]["fx"] == 400.0 and by[str(ds.image_paths[2])]["model"] == "SIMPLE_RADIAL"
    listed = load_colmap(COLMAP / f"sparse_{kind}", COLMAP / "images", test_list=COLMAP / "test_list.txt")
    assert list(listed.splits) == ["train", "test", "train"]      # hloc-style list, first token


@pytest.mark.parametrize("kind", ["bin", "txt"])
def test_read_colmap_model_fixture_fields(kind):
    m = read_colmap_model(COLMAP / f"sparse_{kind}")
    assert sorted(m.cameras) == [1, 2] and sorted(m.images) == [2, 5, 9]
    a = m.images[5]
    assert a.name == "seq1/a.png" and a.camera_id == 1
    np.testing.assert_array_equal(a.qvec, [0.5, 0.5, -0.5, 0.5])
    np.testing.assert_array_equal(a.tvec, [2, 3, -1])
    np.testing.assert_array_equal(a.xys, [[1.0, 2.0], [3.5, 4.25]])
    assert m.images[9].xys.shape == (0, 2)                        # the blank POINTS2D line
    p1, p2 = (m.points3D[k] for k in sorted(m.points3D))
    np.testing.assert_array_equal(p1.xyz, [1.5, -2.0, 0.25])
    assert p1.rgb.tolist() == [10, 20, 30] and p2.rgb.tolist() == [255, 0, 7]
    assert list(zip(p1.image_ids, p1.point2D_idxs)) == [(5, 1), (2, 0)]
    # observations: keypoint 1 of a and keypoint 0 of b see point 1
    assert a.point3D_ids.tolist() == [p2.point3D_id, p1.point3D_id]
    assert m.images[2].point3D_ids.tolist() == [p1.point3D_id]


def _random_reconstruction(pycolmap, rng, n_images=12, n_points=40, sep=" "):
    rec = pycolmap.Reconstruction()
    # every supported model (the others are refused: tests/test_dataset_checks.py)
    models = [("SIMPLE_PINHOLE", 3), ("OPENCV", 8), ("SIMPLE_RADIAL", 4), ("RADIAL", 5), ("PINHOLE", 4)]
    for cid, (model, n) in enumerate(models, 3):
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model=model, width=640 + cid, height=480,
                                                        params=rng.uniform(50, 150, n), camera_id=cid))
    for k in range(n_images):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        m = int(rng.integers(0, 6))
        img = pycolmap.Image(name=f"dir{k % 3}/img{sep}{k:03d}.jpg", keypoints=rng.uniform(0, 640, (m, 2)),
                             camera_id=3 + k % 5, image_id=100 + 7 * k)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(q), rng.normal(0, 5, 3)))
    free = [(iid, j) for iid, im in rec.images.items() for j in range(im.num_points2D())]
    rng.shuffle(free)
    for _ in range(n_points):
        track = pycolmap.Track()
        seen = set()
        for _ in range(int(rng.integers(1, 4))):
            if free and free[-1][0] not in seen:
                iid, j = free.pop()
                seen.add(iid)
                track.add_element(int(iid), int(j))
        if track.length():
            rec.add_point3D(rng.normal(0, 3, 3), track, rng.integers(0, 256, 3).astype(np.uint8))
    return rec


@pytest.mark.parametrize("kind", ["bin", "txt"])
def test_read_colmap_model_matches_pycolmap(tmp_path, kind):
    pycolmap = pytest.importorskip("pycolmap")
    # COLMAP's text reader cuts a name at its first space (this reader keeps the rest of
    # the line); names with spaces are tested in the binary model only.
    rec = _random_reconstruction(pycolmap, np.random.default_rng(3), sep=" " if kind == "bin" else "_")
    (rec.write_binary if kind == "bin" else rec.write_text)(str(tmp_path))
    ref = pycolmap.Reconstruction(str(tmp_path))                  # COLMAP's reader
    m = read_colmap_model(tmp_path)
    assert sorted(m.cameras) == sorted(ref.cameras) and sorted(m.images) == sorted(ref.images)
    for cid, c in ref.cameras.items():
        mine = m.cameras[cid]
        assert (mine.model, mine.width, mine.height) == (c.model.name, c.width, c.height)
        np.testing.assert_array_equal(mine.params, c.params)
    for iid, im in ref.images.items():
        mine = m.images[iid]
        assert mine.name == im.name and mine.camera_id == im.camera_id
        pose = im.cam_from_world()
        xyzw = pose.rotation.quat
        np.testing.assert_array_equal(mine.qvec, [xyzw[3], xyzw[0], xyzw[1], xyzw[2]])
        np.testing.assert_array_equal(mine.tvec, pose.translation)
        np.testing.assert_allclose(mine.pose[4:], im.projection_center(), atol=1e-12)
        np.testing.assert_array_equal(mine.xys.reshape(-1, 2), np.array([p.xy for p in im.points2D]).reshape(-1, 2))
        want = [p.point3D_id if p.has_point3D() else -1 for p in im.points2D]
        assert mine.point3D_ids.tolist() == want
    assert sorted(m.points3D) == sorted(ref.points3D) and len(m.points3D) > 10
    for pid, p in ref.points3D.items():
        mine = m.points3D[pid]
        np.testing.assert_array_equal(mine.xyz, p.xyz)
        assert mine.rgb.tolist() == list(p.color) and mine.error == pytest.approx(p.error)
        assert list(zip(mine.image_ids, mine.point2D_idxs)) == [(e.image_id, e.point2D_idx)
                                                                for e in p.track.elements]
    # the Dataset's camera-to-world rotation is the transpose of pycolmap's cam_from_world
    from sasse.pose import quat_to_rotmat

    (tmp_path / "images").mkdir()
    for im in ref.images.values():
        (tmp_path / "images" / im.name).parent.mkdir(exist_ok=True)
        (tmp_path / "images" / im.name).write_bytes(b"")
    ds = load_colmap(tmp_path)                                    # images/ found inside the model folder
    for p, name in zip(ds.poses, [str(q.relative_to(tmp_path / "images")) for q in ds.image_paths]):
        im = ref.find_image_with_name(name)
        np.testing.assert_allclose(quat_to_rotmat(p[:4]), im.cam_from_world().rotation.matrix().T, atol=1e-12)
        np.testing.assert_allclose(p[4:], im.projection_center(), atol=1e-12)


def test_colmap_binary_is_preferred_and_workspace_layout_is_found(tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(COLMAP / "sparse_bin", ws / "sparse" / "0")
    shutil.copytree(COLMAP / "images", ws / "images")
    for f in (COLMAP / "sparse_txt").iterdir():                 # both kinds in one folder
        shutil.copy(f, ws / "sparse" / "0" / f.name)
    assert detect_format(ws) == "colmap"
    ds = load_dataset(ws)
    assert ds.info["binary"] is True and ds.name == "ws" and len(ds) == 3
    (ws / "sparse" / "0" / "images.txt").write_text("garbage that the binary preference never reads\n")
    assert len(load_dataset(ws, "colmap")) == 3


def _truncate(src: Path, dst: Path, n: int):
    shutil.copytree(src, dst)
    data = (src / "images.bin").read_bytes()
    (dst / "images.bin").write_bytes(data[:n])


def test_colmap_binary_errors_name_file_and_offset(tmp_path):
    data = (COLMAP / "sparse_bin" / "images.bin").read_bytes()
    _truncate(COLMAP / "sparse_bin", tmp_path / "t1", 30)
    with pytest.raises(DatasetError, match=r"images\.bin: byte 0: 3 images need at least 219 bytes, 22 remain"):
        read_colmap_model(tmp_path / "t1")
    _truncate(COLMAP / "sparse_bin", tmp_path / "t2", len(data) - 3)
    _truncate(COLMAP / "sparse_bin", tmp_path / "t3", 8 + 64 + len("seq1/a.png") + 1 + 8 + 8)
    t3 = tmp_path / "t3" / "images.bin"
    t3.write_bytes(struct.pack("<Q", 1) + t3.read_bytes()[8:])
    # the last image (c, no keypoints) ends with its u64 number of 2D points
    with pytest.raises(DatasetError, match=rf"images\.bin: byte {len(data) - 8}: truncated number of 2D points: "
                                           r"expected 8 bytes, found 5"):
        read_colmap_model(tmp_path / "t2")
    # one image said; the first record is a's (2 keypoints of 24 bytes after the count at byte 83)
    assert data[72:83] == b"seq1/a.png\0"
    with pytest.raises(DatasetError, match=r"images\.bin: byte 83: 2 2D points need at least 48 bytes, 8 remain"):
        read_colmap_model(tmp_path / "t3")
    shutil.copytree(COLMAP / "sparse_bin", tmp_path / "huge")
    (tmp_path / "huge" / "images.bin").write_bytes(struct.pack("<Q", 2**62) + data[8:])
    with pytest.raises(DatasetError, match=r"byte 0: 4611686018427387904 images need at least"):
        read_colmap_model(tmp_path / "huge")
    shutil.copytree(COLMAP / "sparse_bin", tmp_path / "tail")
    (tmp_path / "tail" / "images.bin").write_bytes(data + b"\0")
    with pytest.raises(DatasetError, match=r"byte \d+: 1 unexpected bytes after the last record"):
        read_colmap_model(tmp_path / "tail")
    shutil.copytree(COLMAP / "sparse_bin", tmp_path / "model")
    cams = bytearray((COLMAP / "sparse_bin" / "cameras.bin").read_bytes())
    cams[12:16] = struct.pack("<i", 99)
    (tmp_path / "model" / "cameras.bin").write_bytes(bytes(cams))
    with pytest.raises(DatasetError, match=r"cameras\.bin: byte 12: camera 1: camera model id 99 is not a COLMAP "
                                           r"camera model; supported: SIMPLE_PINHOLE, PINHOLE, "):
        read_colmap_model(tmp_path / "model")
    shutil.copytree(COLMAP / "sparse_bin", tmp_path / "nul")
    assert data[-19:-8] == b"seq2/c.png\0"                        # the last record: name, then 0 points
    (tmp_path / "nul" / "images.bin").write_bytes(data[:-9])
    with pytest.raises(DatasetError, match=rf"byte {len(data) - 19}: image name has no terminating NUL"):
        read_colmap_model(tmp_path / "nul")


@pytest.mark.parametrize("fname, old, new, msg", [
    ("cameras.txt", "1 PINHOLE 8 8 500 510 4 3.5", "1 PINHOLE 8 8 500 510 4",
     r"cameras\.txt:\d+: camera 1: PINHOLE needs 4 parameters \(fx, fy, cx, cy\), got 3"),
    ("cameras.txt", "1 PINHOLE 8 8", "1 PINHOLE_X 8 8",
     r"cameras\.txt:\d+: camera 1: camera model 'PINHOLE_X' is not a COLMAP camera model; supported: "),
    ("cameras.txt", "1 PINHOLE 8 8 500", "1 PINHOLE 8 8 nan",
     r"cameras\.txt:\d+: camera 1: PINHOLE parameter fx must be finite, got nan"),
    ("images.txt", "5 0.5 0.5 -0.5 0.5 2 3 -1 1 seq1/a.png", "5 0.5 0.5 -0.5 0.5 2 x -1 1 seq1/a.png",
     r"images\.txt:5: not a number in QW QX QY QZ TX TY TZ"),
    ("images.txt", "1 2 2 3.5 4.25 1", "1 2 2 3.5 4.25", r"images\.txt:6: POINTS2D must be triples"),
    ("images.txt", "2 1 0 0 0 0.5 -0.25 2 1 seq1/b.png", "2 1 0 0 0 0.5 -0.25 2 7 seq1/b.png",
     r"image 2 \(seq1/b\.png\) uses camera 7, which is not in cameras\.txt"),
    ("images.txt", "5 0.5 0.5 -0.5 0.5 2 3 -1 1 seq1/a.png", "5 0.5 0.5 -0.5 0.5 2 3 -1 seq1/a.png",
     r"images\.txt:5: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'"),
    ("points3D.txt", " 10 20 30 ", " 10 20 300 ", r"points3D\.txt:\d+: colour must be 0\.\.255"),
    ("points3D.txt", " 10 20 30 ", " 10 20 30 5 ", r"points3D\.txt:\d+: expected 'POINT3D_ID X Y Z R G B ERROR"),
])
def test_colmap_text_errors_name_file_and_line(tmp_path, fname, old, new, msg):
    d = tmp_path / "m"
    shutil.copytree(COLMAP / "sparse_txt", d)
    text = (d / fname).read_text()
    assert old in text
    (d / fname).write_text(text.replace(old, new, 1))
    with pytest.raises(DatasetError, match=msg):
        read_colmap_model(d)


def test_colmap_pose_that_is_not_a_rotation_is_an_error(tmp_path):
    d = tmp_path / "m"
    shutil.copytree(COLMAP / "sparse_txt", d)
    text = (d / "images.txt").read_text()
    (d / "images.txt").write_text(text.replace("2 1 0 0 0 0.5 -0.25 2 1 seq1/b.png",
                                               "2 2 0 0 0 0.5 -0.25 2 1 seq1/b.png"))
    with pytest.raises(DatasetError, match=r"/m: image 2 \(seq1/b\.png\): quaternion \[2\.0, 0\.0, 0\.0, 0\.0\] "
                                           r"has norm 2, not 1"):
        load_colmap(d, COLMAP / "images")


def test_colmap_missing_lines_files_images_and_bad_lists(tmp_path):
    d = tmp_path / "m"
    shutil.copytree(COLMAP / "sparse_txt", d)
    lines = (d / "images.txt").read_text().splitlines()
    (d / "images.txt").write_text("\n".join(lines[:-2]) + "\n9 0 0 0 1 1 0 0 2 seq2/c.png")
    with pytest.raises(DatasetError, match=r"images\.txt:\d+: image 9 has no POINTS2D line"):
        read_colmap_model(d)
    (d / "points3D.txt").unlink()
    with pytest.raises(DatasetError, match=r"not a COLMAP model: needs cameras, images and points3D as \.bin "
                                           r"or \.txt files"):
        read_colmap_model(d)
    with pytest.raises(DatasetError, match="no COLMAP model"):
        load_colmap(tmp_path / "nowhere")
    good = tmp_path / "good"
    shutil.copytree(COLMAP / "sparse_bin", good)
    with pytest.raises(DatasetError, match=r"no images/ folder in it, beside it or beside its parent"):
        load_colmap(good)
    with pytest.raises(DatasetError, match=r"c\.png: image of .*images\.bin not found \(wrong --images folder\?\)"):
        empty = tmp_path / "imgs"
        shutil.copytree(COLMAP / "images", empty)
        (empty / "seq2" / "c.png").unlink()
        load_colmap(good, empty)
    lst = tmp_path / "list.txt"
    lst.write_text("seq1/b.png\nseq9/typo.png\n")
    with pytest.raises(DatasetError, match=r"list\.txt: 1 listed name\(s\) are not images of the dataset, "
                                           r"e\.g\. \['seq9/typo\.png'\]"):
        load_colmap(good, COLMAP / "images", test_list=lst)
    lst.write_text("# nothing\n")
    with pytest.raises(DatasetError, match="the test list names no image"):
        load_colmap(good, COLMAP / "images", test_list=lst)
    with pytest.raises(DatasetError, match="test list not found"):
        load_colmap(good, COLMAP / "images", test_list=tmp_path / "nope.txt")


# ------------------------------------------------------------------ kapture
def test_kapture_fixture_gives_the_hand_computed_poses():
    ds = load_kapture(KAPTURE)
    rel = [str(p.relative_to(KAPTURE)) for p in ds.image_paths]
    assert rel == ["mapping/sensors/records_data/cam0/0010.png", "mapping/sensors/records_data/cam0/0020.png",
                   "query/sensors/records_data/q/0003.png"]
    # 0010: camera a of the COLMAP scene; 0020 through the rig: rig_from_world (I, (0,0,1)),
    # cam_from_rig (Rz(180), (1,0,0)) -> cam_from_world (Rz(180), (1,0,1)), C = -R^T t = (1,0,-1);
    # 0003: identity, t = (0.5, -0.25, 2) -> C = (-0.5, 0.25, -2).
    np.testing.assert_allclose(ds.poses, [HAND["seq1/a.png"], [0, 0, 0, 1, 1, 0, -1], HAND["seq1/b.png"]],
                               atol=1e-15)
    assert list(ds.splits) == ["train", "train", "test"]
    assert list(ds.sequences) == ["mapping/cam0", "mapping/cam0", "query/cam1"] and list(ds.frames) == [0, 1, 0]
    assert [ds.info["timestamps"][str(p)] for p in ds.image_paths] == [10, 20, 3]
    assert [Path(p).name for p in ds.info["without_pose"]] == ["0004.png"]
    by = ds.info["intrinsics_by_image"]
    assert by[str(ds.image_paths[2])] == {"model": "SIMPLE_PINHOLE", "width": 8, "height": 8,
                                          "params": [400.0, 4.0, 4.0], "fx": 400.0, "fy": 400.0, "cx": 4.0,
                                          "cy": 4.0}
    assert detect_format(KAPTURE) == "kapture"
    mapping = load_kapture(KAPTURE / "mapping")                   # a single kapture, no mapping/query paths
    assert mapping.intrinsics["fx"] == 500.0 and list(mapping.splits) == ["test", "train"]


def _single_kapture(tmp_path, paths, with_traj=True):
    s = tmp_path / "k" / "sensors"
    s.mkdir(parents=True)
    (s / "sensors.txt").write_text("# kapture format: 1.1\ncam, , camera, SIMPLE_PINHOLE, 8, 8, 400, 4, 4\n")
    (s / "records_camera.txt").write_text("".join(f"{i}, cam, {p}\n" for i, p in enumerate(paths)))
    if with_traj:
        (s / "trajectories.txt").write_text("".join(f"{i}, cam, 1, 0, 0, 0, {i}, 0, 0\n" for i in range(len(paths))))
    for p in paths:
        (s / "records_data" / p).parent.mkdir(parents=True, exist_ok=True)
        (s / "records_data" / p).write_bytes(b"")
    return tmp_path / "k", s


def test_kapture_single_folder_split_rules(tmp_path):
    root, _ = _single_kapture(tmp_path, ["mapping/a.jpg", "query/b.jpg", "mapping/c.jpg"])
    ds = load_kapture(root)
    assert list(ds.splits) == ["train", "test", "train"]          # the spec's mapping/ and query/ paths
    np.testing.assert_allclose(ds.poses[:, 4:], [[0, 0, 0], [-1, 0, 0], [-2, 0, 0]])   # C = -t
    root2, _ = _single_kapture(tmp_path / "b", [f"img{i:02d}.jpg" for i in range(10)])
    assert np.flatnonzero(load_kapture(root2).splits == "test").tolist() == [0, 8]
    (tmp_path / "list.txt").write_text("img03.jpg\n")
    assert np.flatnonzero(load_kapture(root2, test_list=tmp_path / "list.txt").splits == "test").tolist() == [3]
    assert load_dataset(root2, test_list=tmp_path / "list.txt").info["layout"] == "kapture"


@pytest.mark.parametrize("fname, text, msg", [
    ("sensors.txt", "# kapture format: 2.0\ncam, , camera, SIMPLE_PINHOLE, 8, 8, 400, 4, 4\n",
     r"sensors\.txt:1: kapture format 2\.0 is not supported \(this reader knows 1\.0, 1\.1\)"),
    ("sensors.txt", "cam, , camera, SIMPLE_PINHOLE, 8, 8, 400, 4\n",
     r"sensors\.txt:1: camera 'cam': SIMPLE_PINHOLE needs 3 parameters \(f, cx, cy\), got 2"),
    ("sensors.txt", "cam, , camera, FANCY, 8, 8, 400\n",
     r"sensors\.txt:1: camera 'cam': camera model 'FANCY' is not a COLMAP camera model"),
    ("trajectories.txt", "0, cam, 1, 0, 0, 0, 0, 0\n", r"trajectories\.txt:1: expected 'timestamp, device_id, qw"),
    ("trajectories.txt", "0, cam, 1, 0, 0, 0, 0, zero, 0\n", r"trajectories\.txt:1: not a number in qw"),
    ("trajectories.txt", "t0, cam, 1, 0, 0, 0, 0, 0, 0\n", r"trajectories\.txt:1: timestamp must be an integer"),
    ("trajectories.txt", "0, cam, 2, 0, 0, 0, 0, 0, 0\n", r"trajectories\.txt:1: quaternion .* has norm 2, not 1"),
    ("records_camera.txt", "0, other, a.jpg\n", r"records_camera\.txt:1: camera 'other' is not a camera of"),
    ("records_camera.txt", "0, cam, missing.jpg\n", r"records_camera\.txt:1: image .*missing\.jpg not found"),
    ("records_camera.txt", "# only comments\n", r"records_camera\.txt: no camera records"),
])
def test_kapture_errors_name_file_and_line(tmp_path, fname, text, msg):
    root, s = _single_kapture(tmp_path, ["a.jpg"])
    (s / fname).write_text(text)
    with pytest.raises(DatasetError, match=msg):
        load_kapture(root)


def test_kapture_without_poses_and_list_with_two_kaptures(tmp_path):
    root, _ = _single_kapture(tmp_path, ["a.jpg"], with_traj=False)
    with pytest.raises(DatasetError, match="no camera record has a pose in trajectories.txt"):
        load_kapture(root)
    with pytest.raises(DatasetError, match="a test list applies only to a single kapture"):
        load_kapture(KAPTURE, test_list=COLMAP / "test_list.txt")
    with pytest.raises(DatasetError, match="not a kapture folder"):
        load_kapture(tmp_path)
    with pytest.raises(DatasetError, match="--test-list applies to COLMAP and kapture only"):
        load_dataset(DATA / "7scenes_stairs_sample", test_list=COLMAP / "test_list.txt")
    with pytest.raises(DatasetError, match="--images applies to COLMAP models only"):
        load_dataset(KAPTURE, images_dir=COLMAP / "images")


def test_the_generic_examples_of_docs_datasets_md_load(tmp_path):
    import re

    from sasse.datasets import load_generic

    doc = (Path(__file__).parent.parent / "docs" / "datasets.md").read_text()
    blocks = dict(re.findall(r"```(csv|json)\n(.*?)```", doc, re.S))
    assert set(blocks) == {"csv", "json"}
    for kind, text in blocks.items():
        (tmp_path / f"frames.{kind}").write_text(text)
        ds = load_generic(tmp_path / f"frames.{kind}")
        assert len(ds) >= 2 and set(ds.splits) == {"train", "test"}
    # the JSON matrix is Ry(90 degrees) = [[0,0,1],[0,1,0],[-1,0,0]]: q = [cos 45, 0, sin 45, 0]
    np.testing.assert_allclose(ds.poses[1], [np.sqrt(0.5), 0, np.sqrt(0.5), 0, 2.0, 1.0, 1.4], atol=1e-12)


# ------------------------------------------------------------------ results
def test_conversions_hand_computed_and_against_matrix_inverse():
    c2w = np.array([HAND[n] for n in sorted(HAND)])
    w2c = world_to_camera(c2w)
    np.testing.assert_allclose(w2c, [[0.5, 0.5, -0.5, 0.5, 2, 3, -1], [1, 0, 0, 0, 0.5, -0.25, 2],
                                     [0, 0, 0, 1, 1, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(camera_to_world(w2c), c2w, atol=1e-15)
    from sasse.pose import pose_to_matrix, rotmat_to_quat

    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4))
    P = np.c_[q / np.linalg.norm(q, axis=1, keepdims=True), rng.normal(0, 10, (50, 3))]
    inv = np.linalg.inv(pose_to_matrix(P))                        # numpy's inverse of the 4x4 camera-to-world
    W = world_to_camera(P)
    np.testing.assert_allclose(W[:, 4:], inv[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(W[:, :4] * rotmat_to_quat(inv[:, :3, :3]), axis=1)), 1, atol=1e-12)
    assert np.all(W[:, 0] >= 0)


HLOC_NAMES = ["query/a.png", "b.jpg", "c.png", "d.png", "e.png"]
HLOC_C2W = np.array([
    [0.5, -0.5, 0.5, -0.5, 1, 2, 3],
    [1, 0, 0, 0, -0.5, 0.25, -2],
    [0, 0, 0, 1, 1, 0, -1],
    [0.5, 0.5, 0.5, 0.5, 0.1, 0.2, 0.3],
    [1, 0, 0, 0, 1e-5, 123456.789, 1e16],
])


def test_hloc_output_matches_the_hand_written_file_byte_for_byte(tmp_path):
    expected = (DATA / "hloc_expected.txt").read_bytes()
    out = write_results(tmp_path / "results.txt", HLOC_NAMES, HLOC_C2W, "hloc")
    assert out.read_bytes() == expected
    assert format_results(HLOC_NAMES, HLOC_C2W, "hloc", "world-to-camera") == expected.decode()
    # hloc writes ' '.join(map(str, qvec)) of numpy float64 arrays: the same text
    rng = np.random.default_rng(1)
    q = rng.normal(size=(20, 4))
    scale = 10.0 ** rng.integers(-6, 17, (20, 1))                 # small, large and exponent notation
    P = np.c_[q / np.linalg.norm(q, axis=1, keepdims=True), rng.normal(0, 3, (20, 3)) * scale]
    W = world_to_camera(P)
    hloc = "".join(f"im{i}.jpg {' '.join(map(str, W[i, :4]))} {' '.join(map(str, W[i, 4:]))}\n" for i in range(20))
    assert format_results([f"im{i}.jpg" for i in range(20)], P, "hloc") == hloc


def test_hloc_output_reads_as_hloc_evaluation_reads_it(tmp_path):
    write_results(tmp_path / "r.txt", HLOC_NAMES, HLOC_C2W, "hloc")
    # hloc/pipelines/Cambridge/utils.py evaluate(): split, first token the name, the rest q | t
    for line, c2w in zip((tmp_path / "r.txt").read_text().rstrip().split("\n"), HLOC_C2W):
        data = line.split()
        q, t = np.split(np.array(data[1:], float), [4])
        R = _qvec2rotmat(q)
        np.testing.assert_allclose(-R.T @ t, c2w[4:], rtol=1e-15, atol=1e-15)
    names, back = read_hloc(tmp_path / "r.txt")
    assert names == HLOC_NAMES
    np.testing.assert_allclose(back, HLOC_C2W, rtol=1e-14, atol=1e-15)


def test_json_and_csv_results(tmp_path):
    conf = np.array([0.5, 0.25, 1.0, 0.75, 0.1])
    write_results(tmp_path / "r.json", HLOC_NAMES, HLOC_C2W, convention="world-to-camera", confidence=conf)
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["convention"] == "world-to-camera"
    assert [p["image"] for p in doc["poses"]] == HLOC_NAMES
    first = doc["poses"][0]
    assert [first[k] for k in ("qw", "qx", "qy", "qz", "tx", "ty", "tz")] == [0.5, 0.5, -0.5, 0.5, 2, 3, -1]
    assert [p["confidence"] for p in doc["poses"]] == conf.tolist()
    write_results(tmp_path / "r.csv", HLOC_NAMES, HLOC_C2W)                  # camera-to-world by default
    with open(tmp_path / "r.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["image", "qw", "qx", "qy", "qz", "tx", "ty", "tz"]
    np.testing.assert_array_equal([[float(r[k]) for k in list(r)[1:]] for r in rows], HLOC_C2W)
    # a CSV of camera-to-world poses with a split column reads back as a generic dataset
    from sasse.datasets import load_generic

    text = (tmp_path / "r.csv").read_text().splitlines()
    (tmp_path / "g.csv").write_text("\n".join([text[0] + ",split"] + [t + ",train" for t in text[1:]]) + "\n")
    np.testing.assert_allclose(load_generic(tmp_path / "g.csv").poses, HLOC_C2W)


def test_result_file_errors(tmp_path):
    with pytest.raises(ValueError, match="world-to-camera by definition"):
        format_results(["a"], HLOC_C2W[:1], "hloc", "camera-to-world")
    with pytest.raises(ValueError, match="no confidence column"):
        format_results(["a"], HLOC_C2W[:1], "hloc", confidence=[0.5])
    with pytest.raises(ValueError, match=r"image name 'my photo\.jpg' is empty or contains whitespace"):
        format_results(["my photo.jpg"], HLOC_C2W[:1], "hloc")
    with pytest.raises(ValueError, match="convention must be one of"):
        format_results(["a"], HLOC_C2W[:1], "json", "camera_to_world")
    with pytest.raises(ValueError, match="format must be one of"):
        format_results(["a"], HLOC_C2W[:1], "yaml")
    with pytest.raises(ValueError, match="2 names for 1 poses"):
        format_results(["a", "b"], HLOC_C2W[:1], "csv")
    (tmp_path / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match=r"keep\.txt exists; pass --force"):
        write_results(tmp_path / "keep.txt", ["a"], HLOC_C2W[:1])
    assert (tmp_path / "keep.txt").read_text() == "mine"
    with pytest.raises(ValueError, match="is a folder"):
        write_results(tmp_path, ["a"], HLOC_C2W[:1])
    with pytest.raises(ValueError, match="no such folder"):
        write_results(tmp_path / "no" / "r.txt", ["a"], HLOC_C2W[:1])
    (tmp_path / "bad.txt").write_text("a 1 0 0 0 1 2\n")
    with pytest.raises(ValueError, match=r"bad\.txt:1: expected 'name qw qx qy qz tx ty tz', found 7 fields"):
        read_hloc(tmp_path / "bad.txt")


# ------------------------------------------------------------------ CLI: localize
def test_cli_localize_writes_hloc_json_csv(tmp_path, capsys):
    from sasse import Model

    X = np.load(DATA / "golden_v1_expected.npz")["X"][:4]
    np.save(tmp_path / "X.npy", X)
    P = Model.load(GOLDEN).predict_batch(X)                             # camera-to-world
    out = tmp_path / "results.txt"
    assert main(["localize", str(GOLDEN), "--descriptors", str(tmp_path / "X.npy"), "--output", str(out)]) == 0
    assert "4 poses (hloc, world-to-camera)" in capsys.readouterr().out
    lines = out.read_text().splitlines()
    assert [ln.split()[0] for ln in lines] == [f"{tmp_path / 'X.npy'}[{i}]" for i in range(4)]
    for line, p in zip(lines, P):
        q, t = np.split(np.array(line.split()[1:], float), [4])
        np.testing.assert_allclose(-_qvec2rotmat(q).T @ t, p[4:], atol=1e-6)     # camera centre
        np.testing.assert_allclose(_qvec2rotmat(q).T, _qvec2rotmat(p[:4]), atol=1e-6)
    before = out.read_bytes()
    assert main(["localize", str(GOLDEN), "--descriptors", str(tmp_path / "X.npy"), "--output", str(out)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err and out.read_bytes() == before
    assert main(["localize", str(GOLDEN), "--descriptors", str(tmp_path / "X.npy"), "--output",
                 str(tmp_path / "r.json"), "--confidence"]) == 0
    assert "4 poses (json, camera-to-world)" in capsys.readouterr().out
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["convention"] == "camera-to-world"
    np.testing.assert_allclose([[d[k] for k in ("qw", "qx", "qy", "qz", "tx", "ty", "tz")] for d in doc["poses"]],
                               P, atol=1e-6)
    assert all(0 < d["confidence"] <= 1 for d in doc["poses"])
    assert main(["localize", str(GOLDEN), "--descriptors", str(tmp_path / "X.npy"), "--format", "csv",
                 "--convention", "world-to-camera"]) == 0
    rows = list(csv.reader(capsys.readouterr().out.splitlines()))
    assert rows[0][0] == "image" and len(rows) == 5
    np.testing.assert_allclose([float(v) for v in rows[1][5:]], -_qvec2rotmat(P[0, :4]).T @ P[0, 4:], atol=1e-6)
    for bad, msg in ((["--format", "hloc", "--confidence"], "no confidence column"),
                     (["--format", "hloc", "--convention", "camera-to-world"], "world-to-camera by definition")):
        assert main(["localize", str(GOLDEN), "--descriptors", str(tmp_path / "X.npy")] + bad) == 2
        assert msg in capsys.readouterr().err


def test_cli_localize_images_after_options_get_the_clear_message(tmp_path, capsys):
    np.save(tmp_path / "X.npy", np.zeros((1, 16), np.float32))
    for argv in (["localize", str(GOLDEN), "--descriptors", str(tmp_path / "X.npy"), "img.jpg"],
                 ["localize", str(GOLDEN), "img.jpg", "--descriptors", str(tmp_path / "X.npy")]):
        assert main(argv) == 2
        assert "give images or --descriptors, not both" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["localize", str(GOLDEN), "img.jpg", "--bogus"])
    assert e.value.code == 2 and "unrecognized arguments: --bogus" in capsys.readouterr().err


# ------------------------------------------------------------------ CLI: help
def _all_parsers():
    import argparse

    from sasse.cli import build_parser

    root = build_parser()
    sub = next(a for a in root._actions if isinstance(a, argparse._SubParsersAction))
    return root, sub.choices


def test_every_option_has_help_and_its_default_is_shown():
    import argparse

    root, commands = _all_parsers()
    for name, p in [("sasse", root)] + list(commands.items()):
        text = p.format_help()
        for a in p._actions:
            if isinstance(a, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
                continue
            assert a.help, f"{name} {a.dest}: no help"
            if a.option_strings and not a.required and not isinstance(a, argparse._StoreTrueAction):
                rendered = p._get_formatter()._get_help_string(a) % {"default": a.default}
                assert "default" in rendered, f"{name} {a.option_strings}: default not shown"
                assert rendered.split()[0] in " ".join(text.split()), f"{name} {a.option_strings}"
        assert "``" not in text and "Parsing and printing only" not in text, name
    train = commands["train"].format_help()
    assert "--seed SEED" in train and "(default: 0)" in " ".join(train.split())


def test_top_level_help_is_for_users_and_lists_commands_in_order(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "Parsing and printing only" not in out and "``" not in out
    order = ["demo", "train", "eval", "localize", "info", "update", "strip", "render", "experiment"]
    block = out[out.index("commands:"):out.index("options:")].splitlines()
    assert [ln.split()[0] for ln in block if ln.startswith("    ")] == order
    assert "start here:" in out and "your own scenes:" in out
    _, commands = _all_parsers()
    assert list(commands) == order                                 # argparse's own order too


@pytest.mark.slow
def test_bare_sasse_lists_every_command_including_experiment():
    res = subprocess.run([sys.executable, "-m", "sasse"], capture_output=True, text=True)
    assert res.returncode == 2 and "a command is required" in res.stderr
    listing = res.stderr.split("commands:", 1)[1]            # the usage line above may wrap
    listed = [ln.split()[0] for ln in listing.splitlines() if ln.startswith("    ")]
    assert listed == ["demo", "train", "eval", "localize", "info", "update", "strip", "render", "experiment"]


def test_experiment_description_punctuation():
    _, commands = _all_parsers()
    text = commands["experiment"].description
    assert ".;" not in text and not any(ln.rstrip().endswith((",", ";")) for ln in text.splitlines())
    assert "  encodings " in text and "  all " in text


def test_gitignore_ignores_the_demo_folder():
    from sasse.cli import DEMO_DIR

    root = Path(__file__).parent.parent
    assert f"{DEMO_DIR}/" in (root / ".gitignore").read_text().splitlines()
    if (root / ".git").exists():                                  # and git agrees, in a checkout
        res = subprocess.run(["git", "check-ignore", "-q", f"{DEMO_DIR}/run-1/report.md"], cwd=root)
        assert res.returncode == 0


# ------------------------------------------------------------------ CLI: train and eval on COLMAP and kapture
@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    out = tmp_path_factory.mktemp("interop") / "scene"
    render_dataset(out, n_sequences=3, frames_per_sequence=30, seed=2, depth=False)
    return out


def _w2c_from_pose_files(scene):
    """(name, qvec, tvec) per frame from the 7-Scenes pose files, by numpy's inverse
    and pycolmap's rotation-to-quaternion (independent of sasse's conversions)."""
    import pycolmap

    out = []
    for f in sorted(scene.glob("seq-*/frame-*.pose.txt")):
        T = np.linalg.inv(np.loadtxt(f))
        U, _, Vt = np.linalg.svd(T[:3, :3])
        xyzw = pycolmap.Rotation3d(U @ Vt).quat
        name = f"{f.parent.name}/{f.name.replace('.pose.txt', '.color.png')}"
        out.append((name, np.r_[xyzw[3], xyzw[:3]], T[:3, 3]))
    return out


def _write_colmap(scene, model_dir):
    import pycolmap

    from sasse.datasets.render import DEFAULT_K

    rec = pycolmap.Reconstruction()
    K = DEFAULT_K
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=640, height=480,
                                                    params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=1))
    for i, (name, q, t) in enumerate(_w2c_from_pose_files(scene), 1):
        img = pycolmap.Image(name=name, keypoints=np.zeros((0, 2)), camera_id=1, image_id=i)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(np.r_[q[1:], q[0]]), t))
    model_dir.mkdir(parents=True)
    rec.write_binary(str(model_dir))


def _write_kapture(scene, root):
    test = {f"seq-{int(s.strip()[8:]):02d}" for s in (scene / "TestSplit.txt").read_text().split()}
    rows = _w2c_from_pose_files(scene)
    for part, keep in (("mapping", lambda n: n.split("/")[0] not in test),
                       ("query", lambda n: n.split("/")[0] in test)):
        s = root / part / "sensors"
        s.mkdir(parents=True)
        os.symlink(scene, s / "records_data")
        head = "# kapture format: 1.1\n"
        (s / "sensors.txt").write_text(head + "cam, demo, camera, PINHOLE, 640, 480, 525, 525, 319.5, 239.5\n")
        mine = [(1000 * int(n[4:6]) + int(n.split("frame-")[1][:6]), n, q, t) for n, q, t in rows if keep(n)]
        (s / "trajectories.txt").write_text(head + "".join(
            f"{ts}, cam, " + ", ".join(repr(float(v)) for v in np.r_[q, t]) + "\n" for ts, _, q, t in mine))
        (s / "records_camera.txt").write_text(head + "".join(f"{ts}, cam, {n}\n" for ts, n, _, _ in mine))
    return test


@pytest.mark.slow
def test_colmap_and_kapture_train_and_evaluate_through_the_cli(rendered, tmp_path, capsys):
    from sasse.datasets import load_7scenes

    ref = load_7scenes(rendered)
    ws = tmp_path / "colmap"
    _write_colmap(rendered, ws / "sparse" / "0")
    os.symlink(rendered, ws / "images")
    test_seqs = _write_kapture(rendered, tmp_path / "kapture")
    lst = tmp_path / "test_list.txt"
    lst.write_text("".join(f"{p.parent.name}/{p.name}\n" for p, s in zip(ref.image_paths, ref.splits) if s == "test"))
    # the loaders give the 7-Scenes loader's poses and splits
    for ds in (load_dataset(ws, test_list=lst), load_dataset(tmp_path / "kapture")):
        np.testing.assert_allclose(ds.poses, ref.poses, atol=1e-12)
        assert list(ds.splits) == list(ref.splits) and len(ds) == 90
    assert set(load_dataset(tmp_path / "kapture").split("test").sequences) == {"query/cam"} and test_seqs == {"seq-03"}
    rows = {}
    # COLMAP: trained from the workspace, evaluated from the bare model folder with --images
    colmap_eval = [str(ws / "sparse" / "0"), "--images", str(rendered), "--test-list", str(lst)]
    for kind, path, extra, ev in (("colmap", ws, ["--test-list", str(lst)], colmap_eval),
                                  ("kapture", tmp_path / "kapture", [], [str(tmp_path / "kapture")])):
        model = tmp_path / f"{kind}.sasse"
        assert main(["train", "--landmarks", "none", str(path), "-o", str(model), "--descriptor", "vlad-orb", "--clusters", "1",
                     "--jobs", "1", "-q"] + extra) == 0
        assert "trained on 60 images" in capsys.readouterr().out
        assert main(["eval", str(model)] + ev + ["--json", "--jobs", "1", "-q"]) == 0
        rows[kind] = json.loads(capsys.readouterr().out)[0]
        assert rows[kind]["frames"] == 30 and np.isfinite(rows[kind]["median_t_m"])
    # same images, poses and order: the same model, the same errors
    for key in ("median_t_m", "median_r_deg", "storage_bytes"):
        assert rows["colmap"][key] == rows["kapture"][key], key
