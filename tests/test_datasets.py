"""Loaders on fixtures in the datasets' exact on-disk layouts."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sasse.datasets import DatasetError, load_7scenes, load_cambridge, load_generic
from sasse.pose import quat_to_rotmat, rotation_error_deg

STAIRS = Path(__file__).parent / "data" / "7scenes_stairs_sample"


@pytest.fixture
def stairs(tmp_path):
    dst = tmp_path / "stairs"
    shutil.copytree(STAIRS, dst)
    return dst


def test_7scenes_fixture_loads_with_its_quirks():
    ds = load_7scenes(STAIRS)
    assert len(ds) == 12 and ds.name == "7scenes_stairs_sample"
    # TrainSplit.txt (CRLF) lists sequence2, sequence3; TestSplit.txt sequence1, sequence4
    assert sorted(set(ds.split("train").sequences)) == ["seq-02", "seq-03"]
    assert sorted(set(ds.split("test").sequences)) == ["seq-01", "seq-04"]
    assert all(p.name.endswith(".color.jpg") and p.is_file() for p in ds.image_paths)
    assert list(ds.frames[:3]) == [0, 1, 2]
    assert ds.intrinsics["fx"] == 525.0 and ds.intrinsics["width"] == 640
    # Independent reference: scipy on the SVD-orthonormalized block of the raw file.
    i = list(ds.image_paths).index(STAIRS / "seq-01" / "frame-000000.color.jpg")
    T = np.loadtxt(STAIRS / "seq-01" / "frame-000000.pose.txt")
    U, _, Vt = np.linalg.svd(T[:3, :3])
    ref_q = Rotation.from_matrix(U @ Vt).as_quat()[[3, 0, 1, 2]]   # scalar first (no scalar_first= before scipy 1.14)
    assert rotation_error_deg(ds.poses[i, :4], ref_q) < 1e-6
    np.testing.assert_allclose(ds.poses[i, 4:], [-1.4903377, -0.49737796, -0.054694783])
    assert np.all(ds.poses[:, 0] >= 0)


def test_7scenes_errors_name_the_file_and_line(stairs):
    (stairs / "seq-02" / "frame-000001.pose.txt").unlink()
    with pytest.raises(DatasetError, match=r"seq-02/frame-000001.pose.txt: pose file missing"):
        load_7scenes(stairs)


def test_7scenes_malformed_pose_line(stairs):
    pf = stairs / "seq-03" / "frame-000002.pose.txt"
    lines = pf.read_text().splitlines()
    lines[1] = "  1.0\t 2.0\t 3.0"
    pf.write_text("\n".join(lines))
    with pytest.raises(DatasetError, match=r"frame-000002.pose.txt:2: expected 4 numbers"):
        load_7scenes(stairs)


def test_7scenes_non_rotation_matrix(stairs):
    pf = stairs / "seq-01" / "frame-000001.pose.txt"
    T = np.loadtxt(pf)
    T[:3, :3] *= 2.0
    np.savetxt(pf, T)
    with pytest.raises(DatasetError, match=r"frame-000001.pose.txt.*is not a rotation"):
        load_7scenes(stairs)


def test_7scenes_bad_split_lines_and_missing_folders(stairs, tmp_path):
    (stairs / "TestSplit.txt").write_text("sequence1\r\nseq4\r\n")
    with pytest.raises(DatasetError, match=r"TestSplit.txt:2: expected 'sequenceN', found 'seq4'"):
        load_7scenes(stairs)
    (stairs / "TestSplit.txt").write_text("sequence9\r\n")
    with pytest.raises(DatasetError, match="lists sequence9 but .*seq-09 does not exist"):
        load_7scenes(stairs)
    (stairs / "TestSplit.txt").write_text("")
    ds = load_7scenes(stairs)
    with pytest.raises(DatasetError, match="the test split of stairs is empty"):
        ds.split("test")
    with pytest.raises(DatasetError, match="no such 7-Scenes scene folder"):
        load_7scenes(tmp_path / "nope")


CAMBRIDGE_LIST = """Visual Landmark Dataset V1
ImageFile, Camera Position [X Y Z W P Q R]

seq1/frame00001.png 1.0 2.0 3.0 0.7071067811865476 0.7071067811865476 0.0 0.0
seq1/frame00002.png -4.5 0.25 10.0 1.0 0.0 0.0 0.0
"""


def test_cambridge_conversion_hand_computed(tmp_path):
    (tmp_path / "dataset_train.txt").write_text(CAMBRIDGE_LIST)
    (tmp_path / "dataset_test.txt").write_text(CAMBRIDGE_LIST.splitlines(True)[0] * 3 +
                                               "seq2/frame00007.png 0 0 0 1 0 0 0\n")
    ds = load_cambridge(tmp_path)
    assert len(ds) == 3 and list(ds.splits) == ["train", "train", "test"]
    # Frame 1: WPQR is the world-to-camera rotation Rx(+90 deg), which maps world +y to
    # camera +z (the optical axis): the camera looks along world +y from its centre
    # (1, 2, 3).  So the camera-to-world rotation maps camera +z to world +y.
    q = ds.poses[0, :4]
    np.testing.assert_allclose(quat_to_rotmat(q) @ [0, 0, 1], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(q, [np.sqrt(0.5), -np.sqrt(0.5), 0, 0], atol=1e-12)
    np.testing.assert_allclose(ds.poses[0, 4:], [1, 2, 3])
    # A world point 2 m ahead of camera 1 projects to the image centre (x = y = 0, z = 2).
    R_w2c = Rotation.from_quat([0.7071067811865476, 0, 0, 0.7071067811865476]).as_matrix()   # x y z w
    P_w = np.array([1.0, 2.0, 3.0]) + 2.0 * (quat_to_rotmat(q) @ [0, 0, 1])
    np.testing.assert_allclose(R_w2c @ (P_w - [1, 2, 3]), [0, 0, 2], atol=1e-12)
    assert ds.sequences[0] == "seq1" and ds.frames[1] == 2
    assert ds.image_paths[2] == tmp_path / "seq2/frame00007.png"


def test_cambridge_errors(tmp_path):
    (tmp_path / "dataset_train.txt").write_text(CAMBRIDGE_LIST + "seq1/frame00003.png 1 2 3 0.5 0.5\n")
    (tmp_path / "dataset_test.txt").write_text(CAMBRIDGE_LIST)
    with pytest.raises(DatasetError, match=r"dataset_train.txt:6: expected 7 numbers"):
        load_cambridge(tmp_path)
    (tmp_path / "dataset_train.txt").write_text(CAMBRIDGE_LIST + "seq1/frame00003.png 1 2 3 2 0 0 0\n")
    with pytest.raises(DatasetError, match=r"dataset_train.txt:6: pose\[0\] quaternion has norm 2"):
        load_cambridge(tmp_path)
    (tmp_path / "dataset_train.txt").write_text(CAMBRIDGE_LIST)
    (tmp_path / "dataset_test.txt").unlink()
    with pytest.raises(DatasetError, match="dataset_test.txt: Cambridge list file not found"):
        load_cambridge(tmp_path)


def test_generic_csv_with_poses_and_matrices(tmp_path):
    csv = tmp_path / "frames.csv"
    csv.write_text("image,split,sequence,qw,qx,qy,qz,tx,ty,tz\n"
                   "a.png,train,s1,1,0,0,0,0.5,0,0\n"
                   "b.png,test,s1,0,0,0,-1,1,2,3\n")
    ds = load_generic(csv)
    assert len(ds) == 2 and list(ds.splits) == ["train", "test"]
    np.testing.assert_allclose(ds.poses[1], [0, 0, 0, 1, 1, 2, 3])   # canonical sign
    assert ds.image_paths[0] == tmp_path / "a.png"
    cols = ",".join(f"m{i}{j}" for i in range(4) for j in range(4))
    T = np.eye(4)
    T[:3, 3] = [7, 8, 9]
    (tmp_path / "m.csv").write_text(f"image,split,{cols}\nc.png,train," + ",".join(map(str, T.ravel())) + "\n")
    np.testing.assert_allclose(load_generic(tmp_path / "m.csv").poses[0], [1, 0, 0, 0, 7, 8, 9])


def test_generic_json(tmp_path):
    items = [{"image": "x.png", "split": "train", "pose": [1, 0, 0, 0, 1, 1, 1]},
             {"image": "/abs/y.png", "split": "test", "matrix": np.eye(4).tolist(), "sequence": "s"}]
    (tmp_path / "l.json").write_text(json.dumps(items))
    ds = load_generic(tmp_path / "l.json")
    assert ds.image_paths[1] == Path("/abs/y.png") and ds.sequences[1] == "s"


@pytest.mark.parametrize("content,suffix,msg", [
    ("image,split,qw\nx,train,1\n", ".csv", r":1: header needs the columns"),
    ("image,split,qw,qx,qy,qz,tx,ty,tz\nx,val,1,0,0,0,0,0,0\n", ".csv", r":2: split must be 'train' or 'test', got 'val'"),
    ("image,split,qw,qx,qy,qz,tx,ty,tz\nx,train,1,0,0,zero,0,0,0\n", ".csv", r":2: not a number"),
    ('[{"image": "x", "split": "train"}]', ".json", r"\[0\]: give exactly one of 'pose' or 'matrix'"),
    ('{"image": "x"}', ".json", "expected a JSON list"),
    ("[1, 2", ".json", "invalid JSON"),
    ("a b c", ".txt", "expected a .csv or .json"),
])
def test_generic_errors(tmp_path, content, suffix, msg):
    p = tmp_path / f"list{suffix}"
    p.write_text(content)
    with pytest.raises(DatasetError, match=msg):
        load_generic(p)


def test_dataset_repr_is_one_short_line():
    import numpy as np

    from sasse.datasets.base import Dataset

    n = 5000
    ds = Dataset("big", Path("/data/big"), [f"/data/big/{i:05d}.png" for i in range(n)], np.zeros((n, 7)),
                 np.repeat(["a", "b"], n // 2), np.arange(n), np.array(["train"] * 4000 + ["test"] * 1000),
                 info={"layout": "generic"})
    assert repr(ds) == ("Dataset('big', root='/data/big', 5000 frames: 4000 train, 1000 test, 2 sequences, "
                        "layout 'generic')")
