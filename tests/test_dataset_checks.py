"""COLMAP and kapture datasets on disk, as their own tools write them (pycolmap, the
kapture package): cameras validated at load by the camera table, and duplicates that
are errors naming both places (or, with dedupe, dropped with a warning).

The expected places are computed here from the formats' layouts (COLMAP's binary
records, the lines of the text files), not taken from the reader.
"""
import struct
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from sasse.cli import main
from sasse.datasets import DatasetError, DatasetWarning, load_colmap, load_dataset, load_kapture, read_colmap_model

SUPPORTED = "supported: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV"
N_IMAGES = 6


def _images(root: Path, names, size=(16, 12)):
    for n in names:
        (root / n).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / n), np.full((size[1], size[0]), 128, np.uint8))


def _colmap(tmp_path, kind="bin", model="PINHOLE", params=(20.0, 20.0, 8.0, 6.0), n=N_IMAGES, width=16):
    """A COLMAP workspace written by pycolmap: ws/sparse/0 (kind) and ws/images."""
    pycolmap = pytest.importorskip("pycolmap")
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model=model, width=width, height=12,
                                                    params=np.array(params, float), camera_id=1))
    names = [f"seq/img{k:03d}.png" for k in range(n)]
    for k, name in enumerate(names):
        img = pycolmap.Image(name=name, keypoints=np.array([[1.0 + k, 2.0]]), camera_id=1, image_id=10 + k)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d([0, 0, 0, 1]), [k, 0, 0]))
    ws = tmp_path / "ws"
    (ws / "sparse" / "0").mkdir(parents=True)
    (rec.write_binary if kind == "bin" else rec.write_text)(str(ws / "sparse" / "0"))
    _images(ws / "images", names)
    return ws, names


def _image_records(data: bytes):
    """(offset, image id, name) of each record of an images.bin, by COLMAP's layout."""
    out, pos = [], 8
    for _ in range(struct.unpack_from("<Q", data)[0]):
        iid = struct.unpack_from("<I", data, pos)[0]
        end = data.index(b"\0", pos + 64)
        m = struct.unpack_from("<Q", data, end + 1)[0]
        out.append((pos, iid, data[pos + 64:end].decode()))
        pos = end + 1 + 8 + 24 * m
    assert pos == len(data)
    return out


# ------------------------------------------------------------- cameras at load
BAD_CAMERAS = [
    ("PINHOLE", (-20.0, 20.0, 8.0, 6.0), "PINHOLE focal length fx must be > 0, got -20"),
    ("PINHOLE", (1e12, 20.0, 8.0, 6.0), r"PINHOLE focal length fx = 1e\+12 is not plausible for a 16 x 12 image"),
    ("SIMPLE_RADIAL", (20.0, 8.0, 6.0, np.inf), "SIMPLE_RADIAL parameter k must be finite, got inf"),
    ("EQUIRECTANGULAR", (16.0, 12.0), r"camera model EQUIRECTANGULAR( \(COLMAP id 17\))? is not supported; " + SUPPORTED),
    ("THIN_PRISM_FISHEYE", (20.0, 20.0, 8.0, 6.0) + (0.0,) * 8, "camera model THIN_PRISM_FISHEYE"),
]


@pytest.mark.parametrize("kind", ["bin", "txt"])
@pytest.mark.parametrize("model, params, msg", BAD_CAMERAS, ids=[b[0] + str(i) for i, b in enumerate(BAD_CAMERAS)])
def test_bad_cameras_are_refused_at_load_naming_the_place(tmp_path, kind, model, params, msg):
    ws, _ = _colmap(tmp_path, kind, model, params)
    # cameras.bin: u64 count, then the record at byte 8 (its model id at byte 12);
    # cameras.txt: the first line that is not a comment
    line = _data_lines(ws / "sparse" / "0" / "cameras.txt")[0] if kind == "txt" else None
    where = r"cameras\.bin: byte (8|12): camera 1" if kind == "bin" else rf"cameras\.txt:{line}: camera 1"
    with pytest.raises(DatasetError, match=where + ": " + msg):
        load_colmap(ws)


def test_a_camera_of_an_absurd_width_is_refused(tmp_path):
    ws, _ = _colmap(tmp_path, "bin")
    p = ws / "sparse" / "0" / "cameras.bin"
    data = bytearray(p.read_bytes())
    data[16:24] = struct.pack("<Q", 2 ** 31)          # u32 id, i32 model, u64 width at byte 16
    p.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"cameras\.bin: byte 8: camera 1: width must be in \[1, 2147483647\] "
                                           r"pixels, got 2147483648"):
        read_colmap_model(ws / "sparse" / "0")
    data[16:24] = struct.pack("<Q", 2 ** 64 - 1)
    p.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="width must be in"):
        read_colmap_model(ws / "sparse" / "0")


def _no_extraction(monkeypatch):
    import sasse.localizer
    import sasse.selection

    def boom(*a, **k):
        raise AssertionError("feature extraction started")

    monkeypatch.setattr(sasse.localizer.Localizer, "fit", boom)
    monkeypatch.setattr(sasse.selection, "select_images", boom)


@pytest.mark.parametrize("model, params, msg", [BAD_CAMERAS[0], BAD_CAMERAS[1], BAD_CAMERAS[3]])
def test_cli_train_with_triangulated_landmarks_fails_in_one_line_before_extraction(tmp_path, capsys, monkeypatch,
                                                                                 model, params, msg):
    ws, _ = _colmap(tmp_path, "bin", model, params)
    _no_extraction(monkeypatch)                     # an error after extraction would be exit 1, a bug
    code = main(["train", str(ws), "-o", str(tmp_path / "m.sasse"), "--landmarks", "triangulate", "--paper", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith("sasse train: error: ") and "cameras.bin: byte" in err and "camera 1: " in err
    assert not (tmp_path / "m.sasse").exists()


def test_landmarks_need_a_camera_with_a_focal_length_before_extraction(tmp_path, capsys, monkeypatch):
    root = _kapture_folder(tmp_path, camera="UNKNOWN_CAMERA, 16, 12")
    assert load_kapture(root).intrinsics == {"model": "UNKNOWN_CAMERA", "width": 16, "height": 12, "params": []}
    _no_extraction(monkeypatch)
    code = main(["train", str(root), "-o", str(tmp_path / "m.sasse"), "--landmarks", "triangulate", "--paper", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert ("the dataset's camera: no camera model with a focal length (model UNKNOWN_CAMERA); supported models: "
            "SIMPLE_PINHOLE, PINHOLE") in err


# ------------------------------------------------------------- COLMAP duplicates
@pytest.mark.parametrize("kind", ["bin", "txt"])
def test_two_colmap_records_with_one_image_id(tmp_path, kind):
    ws, names = _colmap(tmp_path, kind)
    d = ws / "sparse" / "0"
    if kind == "bin":
        data = bytearray((d / "images.bin").read_bytes())
        recs = _image_records(bytes(data))
        data[recs[3][0]:recs[3][0] + 4] = struct.pack("<I", recs[1][1])      # record 3 takes record 1's id
        (d / "images.bin").write_bytes(bytes(data))
        first, second = rf"record 1 \(byte {recs[1][0]}, image id 11\)", rf"record 3 \(byte {recs[3][0]}, image id 11\)"
    else:
        lines = (d / "images.txt").read_text().splitlines()
        rows = [i for i, ln in enumerate(lines) if ln and not ln.startswith("#")][::2]   # the pose lines
        lines[rows[3]] = "11" + lines[rows[3]][2:]
        (d / "images.txt").write_text("\n".join(lines) + "\n")
        first, second = rf"line {rows[1] + 1} \(image id 11\)", rf"line {rows[3] + 1} \(image id 11\)"
    with pytest.raises(DatasetError, match=rf"images\.{kind}: image id 11 at {second} repeats image id 11 at {first} "
                                           r"\(pass --dedupe"):
        load_colmap(ws)
    with pytest.warns(DatasetWarning, match=r"dropped 1 duplicate record, keeping the first of each \(image id 11"):
        ds = load_colmap(ws, dedupe=True)
    assert len(ds) == N_IMAGES - 1 and ds.info["image_ids"][str(ws / "images" / names[1])] == 11
    assert str(ws / "images" / names[3]) not in ds.info["image_ids"]


@pytest.mark.parametrize("kind", ["bin", "txt"])
def test_two_colmap_ids_naming_one_image_file(tmp_path, kind):
    ws, names = _colmap(tmp_path, kind)
    d = ws / "sparse" / "0"
    f = d / f"images.{kind}"
    if kind == "bin":
        data = f.read_bytes()
        recs = _image_records(data)
        f.write_bytes(data.replace(names[4].encode(), names[2].encode()))  # same length: the layout holds
        where2, where4 = (rf"record {k} \(byte {recs[k][0]}, image id {10 + k}\)" for k in (2, 4))
    else:
        text = f.read_text()
        lines = text.splitlines()
        f.write_text(text.replace(names[4], names[2]))
        rows = [i + 1 for i, ln in enumerate(lines) if names[2] in ln or names[4] in ln]
        where2, where4 = (rf"line {rows[k]} \(image id {10 + 2 * k + 2}\)" for k in (0, 1))
    with pytest.raises(DatasetError, match=rf"image name '{names[2]}' at {where4} repeats image name "
                                           rf"'{names[2]}' at {where2}"):
        load_colmap(ws)
    with pytest.warns(DatasetWarning, match="dropped 1 duplicate record"):
        ds = load_colmap(ws, dedupe=True)
    assert sorted(ds.info["image_ids"].values()) == [10, 11, 12, 13, 15]        # the first record of the name


def test_duplicate_colmap_camera_and_point_ids(tmp_path):
    ws, _ = _colmap(tmp_path, "txt")
    d = ws / "sparse" / "0"
    cams = (d / "cameras.txt").read_text().splitlines()
    (d / "cameras.txt").write_text("\n".join(cams + ["1 SIMPLE_PINHOLE 16 12 30 8 6"]) + "\n")
    with pytest.raises(DatasetError, match=rf"cameras\.txt: camera id 1 at line {len(cams) + 1} repeats camera id 1 "
                                           rf"at line {len(cams)}"):
        read_colmap_model(d)
    (d / "cameras.txt").write_text("\n".join(cams) + "\n")
    (d / "points3D.txt").write_text("7 0 0 1 1 2 3 0.5 10 0\n7 0 0 2 1 2 3 0.5 11 0\n")
    with pytest.raises(DatasetError, match=r"points3D\.txt: point3D id 7 at line 2 repeats point3D id 7 at line 1"):
        read_colmap_model(d)
    with pytest.warns(DatasetWarning, match=r"points3D\.txt: dropped 1 duplicate record"):
        m = read_colmap_model(d, dedupe=True)
    assert m.points3D[7].xyz.tolist() == [0, 0, 1]


# ------------------------------------------------------------- kapture
GOOD_CAMERA = "PINHOLE, 16, 12, 20, 20, 8, 6"


def _kapture_folder(tmp_path, camera=GOOD_CAMERA, n=N_IMAGES):
    """A kapture written by the kapture package (its own csv writer); a camera the
    package does not know (EQUIRECTANGULAR, negative focal lengths, ...) is then
    written into its sensors.txt line by hand."""
    kapture = pytest.importorskip("kapture")
    import kapture.io.csv as kcsv

    root = tmp_path / "kap"
    names = [f"cam0/{k:04d}.png" for k in range(n)]
    _images(root / "sensors" / "records_data", names)
    sensors = kapture.Sensors()
    sensors["cam0"] = kapture.Camera("PINHOLE", [16, 12, 20.0, 20.0, 8.0, 6.0])
    traj, records = kapture.Trajectories(), kapture.RecordsCamera()
    for k, name in enumerate(names):
        traj[(k, "cam0")] = kapture.PoseTransform(r=[1, 0, 0, 0], t=[k, 0, 0])
        records[(k, "cam0")] = name
    kcsv.kapture_to_dir(str(root), kapture.Kapture(sensors=sensors, trajectories=traj, records_camera=records))
    f = root / "sensors" / "sensors.txt"
    assert GOOD_CAMERA in f.read_text()
    f.write_text(f.read_text().replace(GOOD_CAMERA, camera))
    return root


def _data_lines(path: Path):
    return [i + 1 for i, ln in enumerate(path.read_text().splitlines()) if ln.strip() and not ln.startswith("#")]


def test_kapture_two_poses_for_one_timestamp_and_device(tmp_path):
    root = _kapture_folder(tmp_path)
    f = root / "sensors" / "trajectories.txt"
    rows = _data_lines(f)
    with f.open("a") as fh:
        fh.write("2, cam0, 1, 0, 0, 0, 9, 9, 9\n")
    with pytest.raises(DatasetError, match=rf"trajectories\.txt: the pose of timestamp 2, device_id 'cam0' at line "
                                           rf"{rows[-1] + 1} repeats the pose of timestamp 2, device_id 'cam0' at "
                                           rf"line {rows[2]} \(pass --dedupe"):
        load_kapture(root)
    with pytest.warns(DatasetWarning, match="dropped 1 duplicate record"):
        ds = load_kapture(root, dedupe=True)
    np.testing.assert_allclose(ds.poses[2, 4:], [-2, 0, 0])                  # the first pose, C = -t


def test_kapture_repeated_record_line_and_one_image_in_two_records(tmp_path):
    root = _kapture_folder(tmp_path)
    f = root / "sensors" / "records_camera.txt"
    text = f.read_text()
    rows = _data_lines(f)
    f.write_text(text + "3, cam0, cam0/0003.png\n")
    with pytest.raises(DatasetError, match=rf"records_camera\.txt: the record \(3, cam0, cam0/0003\.png\) at line "
                                           rf"{rows[-1] + 1} repeats the record \(3, cam0, cam0/0003\.png\) at line "
                                           rf"{rows[3]}"):
        load_kapture(root)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        ds = load_kapture(root, dedupe=True)
    assert len(ds) == N_IMAGES and [str(x.message).count("dropped 1 duplicate record") for x in w] == [1]
    f.write_text(text + "7, cam0, cam0/0003.png\n")          # a second timestamp naming the same image
    with f.parent.joinpath("trajectories.txt").open("a") as fh:
        fh.write("7, cam0, 1, 0, 0, 0, 7, 0, 0\n")
    with pytest.raises(DatasetError, match=rf"image 'cam0/0003\.png' at line {rows[-1] + 1} \(timestamp 7, device "
                                           rf"'cam0'\) repeats image 'cam0/0003\.png' at line {rows[3]} "
                                           r"\(timestamp 3, device 'cam0'\)"):
        load_kapture(root)


def test_kapture_bad_cameras_are_refused_at_load(tmp_path):
    root = _kapture_folder(tmp_path, camera="EQUIRECTANGULAR, 16, 12")
    with pytest.raises(DatasetError, match=r"sensors\.txt:\d+: camera 'cam0': camera model EQUIRECTANGULAR is not "
                                           "supported; " + SUPPORTED):
        load_kapture(root)
    root = _kapture_folder(tmp_path / "b", camera="PINHOLE, 16, 12, -20, 20, 8, 6")
    with pytest.raises(DatasetError, match=r"sensors\.txt:\d+: camera 'cam0': PINHOLE focal length fx must be > 0"):
        load_kapture(root)
    root = _kapture_folder(tmp_path / "c", camera="PINHOLE, 16.5, 12, 20, 20, 8, 6")
    with pytest.raises(DatasetError, match=r"sensors\.txt:\d+: camera width must be a whole number of pixels, "
                                           "got 16.5"):
        load_kapture(root)


def test_dedupe_applies_to_colmap_and_kapture_only_and_the_cli_passes_it(tmp_path, capsys, monkeypatch):
    stairs = Path(__file__).parent / "data" / "7scenes_stairs_sample"
    with pytest.raises(DatasetError, match="--dedupe applies to COLMAP and kapture only; a 7scenes dataset"):
        load_dataset(stairs, dedupe=True)
    ws, _ = _colmap(tmp_path, "txt")
    d = ws / "sparse" / "0"
    (d / "images.txt").write_text((d / "images.txt").read_text().replace("seq/img004.png", "seq/img001.png"))
    code = main(["train", str(ws), "-o", str(tmp_path / "m.sasse"), "--paper", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "repeats image name 'seq/img001.png'" in err
    import sasse.workflow

    seen = []

    def fake(*args, **kwargs):
        seen.append(kwargs.get("dedupe"))
        raise DatasetError("stop here")

    monkeypatch.setattr(sasse.workflow, "load_dataset", fake)
    assert main(["train", str(ws), "-o", str(tmp_path / "m.sasse"), "--paper", "--dedupe", "-q"]) == 2
    import sasse.localizer

    class Loaded:
        def _need_descriptor(self):
            pass

    monkeypatch.setattr(sasse.localizer.Localizer, "load", staticmethod(lambda path: Loaded()))
    assert main(["eval", str(tmp_path / "m.sasse"), str(ws), "--dedupe", "-q"]) == 2
    assert main(["eval", str(tmp_path / "m.sasse"), str(ws), "-q"]) == 2
    assert seen == [True, True, False]
    import sasse.scale.workflow                      # the out-of-core path (--keep-stats, --scheduler)

    def fake_scaled(*args, **kwargs):
        seen.append(("scaled", kwargs.get("dedupe")))
        raise DatasetError("stop here")

    monkeypatch.setattr(sasse.scale.workflow, "train_scaled", fake_scaled)
    assert main(["train", str(ws), "-o", str(tmp_path / "m.sasse"), "--keep-stats", "--dedupe", "-q"]) == 2
    assert seen[-1] == ("scaled", True)


def test_cameras_of_an_hloc_query_list_are_validated(tmp_path):
    ws, names = _colmap(tmp_path, "bin")
    lst = tmp_path / "queries_with_intrinsics.txt"
    lst.write_text(f"# name MODEL W H PARAMS\n{names[1]} SIMPLE_RADIAL 16 12 20 8 6 -0.01\n{names[2]}\n")
    assert list(load_colmap(ws, test_list=lst).splits) == ["train", "test", "test", "train", "train", "train"]
    lst.write_text(f"{names[1]} SIMPLE_RADIAL 16 12 20 8 6 -0.01\n{names[2]} EQUIRECTANGULAR 16 12 16 12\n")
    with pytest.raises(DatasetError, match=rf"queries_with_intrinsics\.txt:2: {names[2]}: camera model EQUIRECTANGULAR "
                                           "is not supported; " + SUPPORTED):
        load_colmap(ws, test_list=lst)
    lst.write_text(f"{names[1]} PINHOLE 16 12 -20 20 8 6\n")
    with pytest.raises(DatasetError, match=r"queries_with_intrinsics\.txt:1: .*PINHOLE focal length fx must be > 0"):
        load_colmap(ws, test_list=lst)


def test_kapture_two_sensors_with_one_id_and_two_rig_poses_for_one_sensor(tmp_path):
    root = _kapture_folder(tmp_path)
    s = root / "sensors"
    rows = _data_lines(s / "sensors.txt")
    with (s / "sensors.txt").open("a") as fh:
        fh.write("cam0, other, camera, SIMPLE_PINHOLE, 16, 12, 30, 8, 6\n")
    with pytest.raises(DatasetError, match=rf"sensors\.txt: sensor id 'cam0' at line {rows[-1] + 1} repeats sensor id "
                                           rf"'cam0' at line {rows[0]}"):
        load_kapture(root)
    with pytest.warns(DatasetWarning, match=r"sensors\.txt: dropped 1 duplicate record"):
        assert load_kapture(root, dedupe=True).intrinsics["fx"] == 20.0            # the first camera
    root = _kapture_folder(tmp_path / "rig")
    (root / "sensors" / "rigs.txt").write_text("rig, cam0, 1, 0, 0, 0, 0, 0, 0\n# a comment\nrig, cam0, 1, 0, 0, 0, 1, 0, 0\n")
    with pytest.raises(DatasetError, match=r"rigs\.txt: the pose of rig_id rig, sensor_id 'cam0' at line 3 repeats the "
                                           r"pose of rig_id rig, sensor_id 'cam0' at line 1"):
        load_kapture(root)
