"""Writes the COLMAP (binary and text) and kapture fixtures (run once, committed).

    python tests/data/make_interop_fixtures.py

The COLMAP model is written by pycolmap (COLMAP's own writer), so the files are in the
exact on-disk layout; the kapture folder is written by hand following its spec.  The
poses are simple enough to be worked out by hand; tests/test_interop.py holds those
hand-computed values, not values read back by the code under test.

Scene (world-to-camera poses, COLMAP's convention):
  seq1/a.png  q = [0.5, 0.5, -0.5, 0.5], t = (2, 3, -1)   camera at (1, 2, 3) looking along world +x
  seq1/b.png  q = [1, 0, 0, 0],          t = (0.5, -0.25, 2)
  seq2/c.png  q = [0, 0, 0, 1],          t = (1, 0, 0)    180 degrees about z; second camera
"""
from pathlib import Path
import shutil

import cv2
import numpy as np

HERE = Path(__file__).parent
POSES_W2C = {
    "seq1/a.png": ([0.5, 0.5, -0.5, 0.5], [2.0, 3.0, -1.0]),
    "seq1/b.png": ([1.0, 0.0, 0.0, 0.0], [0.5, -0.25, 2.0]),
    "seq2/c.png": ([0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
}


def _png(path: Path, value: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((8, 8, 3), value, np.uint8))


def colmap():
    import pycolmap

    root = HERE / "colmap_scene"
    shutil.rmtree(root, ignore_errors=True)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=8, height=8,
                                                    params=[500.0, 510.0, 4.0, 3.5], camera_id=1))
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="SIMPLE_RADIAL", width=8, height=8,
                                                    params=[400.0, 4.0, 4.0, -0.01], camera_id=2))
    keypoints = {"seq1/a.png": [[1.0, 2.0], [3.5, 4.25]], "seq1/b.png": [[0.5, 0.5]], "seq2/c.png": []}
    ids = {"seq1/a.png": 5, "seq1/b.png": 2, "seq2/c.png": 9}          # not contiguous, not in name order
    for name, (q, t) in POSES_W2C.items():
        img = pycolmap.Image(name=name, keypoints=np.array(keypoints[name], float).reshape(-1, 2),
                             camera_id=2 if name.startswith("seq2") else 1, image_id=ids[name])
        xyzw = [q[1], q[2], q[3], q[0]]
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(xyzw), np.array(t)))
    track = pycolmap.Track()
    track.add_element(5, 1)
    track.add_element(2, 0)
    rec.add_point3D(np.array([1.5, -2.0, 0.25]), track, np.array([10, 20, 30], np.uint8))
    track = pycolmap.Track()
    track.add_element(5, 0)
    rec.add_point3D(np.array([0.0, 1.0, 2.0]), track, np.array([255, 0, 7], np.uint8))
    for kind in ("bin", "txt"):
        d = root / f"sparse_{kind}"
        d.mkdir(parents=True)
        (rec.write_binary if kind == "bin" else rec.write_text)(str(d))
    for i, name in enumerate(POSES_W2C):
        _png(root / "images" / name, 40 * (i + 1))
    (root / "test_list.txt").write_text("# hloc-style query list: name MODEL W H PARAMS\n"
                                        "seq1/b.png PINHOLE 8 8 500 510 4 3.5\n")


def kapture():
    root = HERE / "kapture_scene"
    shutil.rmtree(root, ignore_errors=True)
    head = "# kapture format: 1.1\n"
    # mapping: a and b from one camera (b through a rig), query: c.
    m = root / "mapping" / "sensors"
    m.mkdir(parents=True)
    (m / "sensors.txt").write_text(head + "# sensor_device_id, name, sensor_type, [sensor_params]+\n"
                                   "cam0, phone, camera, PINHOLE, 8, 8, 500, 510, 4, 3.5\n"
                                   "wifi0, , wifi\n")
    (m / "rigs.txt").write_text(head + "# rig_device_id, sensor_device_id, qw, qx, qy, qz, tx, ty, tz\n"
                                "rig0, cam0, 0, 0, 0, 1, 1, 0, 0\n")
    (m / "trajectories.txt").write_text(
        head + "# timestamp, device_id, qw, qx, qy, qz, tx, ty, tz\n"
        "10, cam0, 0.5, 0.5, -0.5, 0.5, 2, 3, -1\n"
        "20, rig0, 1, 0, 0, 0, 0, 0, 1\n")
    (m / "records_camera.txt").write_text(head + "# timestamp, device_id, image_path\n"
                                          "20, cam0, cam0/0020.png\n"
                                          "10, cam0, cam0/0010.png\n")
    _png(m / "records_data" / "cam0" / "0010.png", 40)
    _png(m / "records_data" / "cam0" / "0020.png", 80)
    q = root / "query" / "sensors"
    q.mkdir(parents=True)
    (q / "sensors.txt").write_text(head + "cam1, , camera, SIMPLE_PINHOLE, 8, 8, 400, 4, 4\n")
    (q / "trajectories.txt").write_text(head + "3, cam1, 1, 0, 0, 0, 0.5, -0.25, 2\n")
    (q / "records_camera.txt").write_text(head + "3, cam1, q/0003.png\n"
                                          "4, cam1, q/0004.png\n")          # no pose: left out
    _png(q / "records_data" / "q" / "0003.png", 120)
    _png(q / "records_data" / "q" / "0004.png", 160)


if __name__ == "__main__":
    colmap()
    kapture()
