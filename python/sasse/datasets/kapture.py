"""kapture folders (NAVER LABS' pivot format, version 1.x).

Read here, under ``sensors/``:

- ``sensors.txt``: ``sensor_id, name, sensor_type, [model, model params...]``; for
  cameras the model is a COLMAP model name and its parameters start with the image
  width and height (``PINHOLE, w, h, fx, fy, cx, cy``).
- ``trajectories.txt``: ``timestamp, device_id, qw, qx, qy, qz, tx, ty, tz``, the
  world-to-device pose (as COLMAP's), of a camera or of a rig.
- ``rigs.txt`` (optional): ``rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz``, the
  rig-to-sensor pose; a camera's pose is then ``cam_from_rig * rig_from_world``.
- ``records_camera.txt``: ``timestamp, device_id, image_path``, the path relative to
  ``sensors/records_data/``.

Cameras are validated as they are read, by the camera table of the C++ core
(:mod:`sasse.datasets.camera`): an unsupported model, a wrong parameter count, a size
or a focal length out of range is a DatasetError naming the line (``UNKNOWN_CAMERA``,
which has no parameters, is kept as a size only: enough to train, not for landmarks).
Duplicates are errors naming both lines: two sensors with one id, two poses for one
timestamp and device (trajectories) or rig and sensor (rigs), a repeated record line
or one image in two records.  With ``dedupe=True`` the first of each is kept and a
DatasetWarning says how many were dropped.

Text rules of the format: UTF-8, comma-separated values with the spaces around commas
ignored, ``#`` lines are comments (the first one, ``# kapture format: 1.x``, gives the
version), blank lines ignored.

Splits: a folder holding ``mapping/`` and ``query/`` kaptures (kapture-localization's
layout) gives the mapping images as the training split and the query images as the
test split.  A single kapture (``sensors/`` at the top) is split by the first folder of
the image paths when they are ``mapping/...`` and ``query/...`` (the spec's example),
else by a test list or every 8th image (:mod:`sasse.datasets.splits`).  Images without
a pose (a query kapture often has none) are left out and listed in
``info["without_pose"]``; ``info["timestamps"]`` maps each image path to its
timestamp.  Sequences are the camera ids (``mapping/cam0``, ``query/cam0`` with the two
kaptures), and the folder of the image path too when one camera's records lie in
several folders (``mapping/kinect_rgb/seq-01``: kapture's 7-Scenes importer keeps every
sequence under one camera), frames the timestamp order.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from sasse.datasets.base import Dataset, DatasetError, Duplicates, check_unit_quaternion, floats_at
from sasse.datasets.camera import camera_intrinsics, make_camera
from sasse.datasets.splits import assign_splits, sequences_and_frames

__all__ = ["load_kapture", "is_kapture", "read_kapture_csv"]

SUPPORTED_VERSIONS = ("1.0", "1.1")
_VERSION = re.compile(r"#\s*kapture format\s*:\s*(\S+)")


def read_kapture_csv(path: Path, min_fields: int, required: bool = True, syntax: str | None = None):
    """``(line number, fields)`` of a kapture text file; DatasetError naming file:line
    (and the expected ``syntax`` of a line) when a line has fewer than ``min_fields``."""
    if not path.is_file():
        if required:
            raise DatasetError(f"{path}: kapture file not found")
        return []
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise DatasetError(f"{path}: not UTF-8 text (byte {e.start})") from None
    rows = []
    for i, line in enumerate(text.splitlines(), 1):
        if i == 1:
            m = _VERSION.match(line.strip())
            if m and m.group(1) not in SUPPORTED_VERSIONS:
                raise DatasetError(f"{path}:1: kapture format {m.group(1)} is not supported "
                                   f"(this reader knows {', '.join(SUPPORTED_VERSIONS)})")
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = [f.strip() for f in line.split(",")]
        if len(fields) < min_fields:
            want = f"'{syntax}'" if syntax else f"at least {min_fields} comma-separated fields"
            raise DatasetError(f"{path}:{i}: expected {want}, found {len(fields)} fields: {line.strip()!r}")
        rows.append((i, fields))
    return rows


def _floats(fields, where, what):
    return floats_at(fields, where, what, ", ".join(fields))


def _timestamp(text, where):
    try:
        return int(text)
    except ValueError:
        raise DatasetError(f"{where}: timestamp must be an integer, got {text!r}") from None


def _size(v: float, where: str, what: str) -> int:
    if not float(v).is_integer():
        raise DatasetError(f"{where}: camera {what} must be a whole number of pixels, got {v:g}")
    return int(v)


def _cameras(path: Path, dedupe: bool = False) -> dict:
    """sensor id -> intrinsics dict of the cameras of sensors.txt (validated)."""
    cams, ids = {}, Duplicates(path, dedupe)
    for i, f in read_kapture_csv(path, 3, syntax="sensor_id, name, sensor_type, [params]"):
        where = f"{path}:{i}"
        if not ids.first(f[0], f"line {i}", f"sensor id {f[0]!r}") or f[2] != "camera":
            continue                              # depth, lidar, wifi, ...: not read
        if len(f) < 6:
            raise DatasetError(f"{where}: a camera needs 'model, width, height, params...', found {f[3:]}")
        model = f[3]
        vals = _floats(f[4:], where, "camera parameters")
        w, h = _size(vals[0], where, "width"), _size(vals[1], where, "height")
        if model == "UNKNOWN_CAMERA":
            if not (w >= 1 and h >= 1) or vals.size != 2:
                raise DatasetError(f"{where}: UNKNOWN_CAMERA needs a width and a height >= 1 and nothing "
                                   f"else, found {', '.join(f[4:])}")
            cams[f[0]] = {"model": model, "width": w, "height": h, "params": []}
        else:
            cams[f[0]] = camera_intrinsics(make_camera(f"{where}: camera {f[0]!r}", model, w, h, vals[2:]))
    ids.warn()
    return cams


def _compose(a, b) -> np.ndarray:
    """``a * b`` of world-to-X poses ``[q, t]``: ``R = R_a R_b``, ``t = R_a t_b + t_a``."""
    from sasse.pose import quat_to_rotmat, rotmat_to_quat

    Ra, Rb = quat_to_rotmat(a[:4] / np.linalg.norm(a[:4])), quat_to_rotmat(b[:4] / np.linalg.norm(b[:4]))
    return np.r_[rotmat_to_quat(Ra @ Rb), Ra @ b[4:] + a[4:]]


def is_kapture(path) -> bool:
    p = Path(path)
    return (p / "sensors" / "sensors.txt").is_file() or (p / "mapping" / "sensors" / "sensors.txt").is_file()


def _pose_rows(path: Path, keys: str, dedupe: bool = False):
    """``(where, fields, pose)`` of an optional file of ``keys, qw, qx, qy, qz, tx, ty, tz``
    lines; two lines with the same two keys are a DatasetError naming both lines (with
    ``dedupe``, the later one is dropped with a warning)."""
    syntax = keys + ", qw, qx, qy, qz, tx, ty, tz"
    names = keys.split(", ")
    seen = Duplicates(path, dedupe)
    for i, f in read_kapture_csv(path, 9, required=False, syntax=syntax):
        where = f"{path}:{i}"
        if len(f) != 9:
            raise DatasetError(f"{where}: expected '{syntax}', found {len(f)} fields")
        pose = _floats(f[2:], where, "qw, qx, qy, qz, tx, ty, tz")
        check_unit_quaternion(pose[:4], where)
        key = (_timestamp(f[0], where) if names[0] == "timestamp" else f[0], f[1])
        if seen.first(key, f"line {i}", f"the pose of {names[0]} {f[0]}, {names[1]} {f[1]!r}"):
            yield where, f, pose
    seen.warn()


def _read_one(root: Path, dedupe: bool = False):
    """Records ``[(image path, name, sensor id, timestamp, w2c pose or None)]`` and cameras."""
    s = root / "sensors"
    cams = _cameras(s / "sensors.txt", dedupe)
    traj = {(_timestamp(f[0], where), f[1]): pose
            for where, f, pose in _pose_rows(s / "trajectories.txt", "timestamp, device_id", dedupe)}
    rig_of = {f[1]: (f[0], pose) for _, f, pose in _pose_rows(s / "rigs.txt", "rig_id, sensor_id", dedupe)}
    records = []
    rec_file = s / "records_camera.txt"
    syntax = "timestamp, device_id, image_path"
    lines, images = Duplicates(rec_file, dedupe), Duplicates(rec_file, dedupe)
    for i, f in read_kapture_csv(rec_file, 3, syntax=syntax):
        where = f"{rec_file}:{i}"
        if len(f) != 3:
            raise DatasetError(f"{where}: expected '{syntax}', found {len(f)} fields")
        ts, dev, rel = _timestamp(f[0], where), f[1], f[2]
        if not (lines.first((ts, dev, rel), f"line {i}", f"the record ({ts}, {dev}, {rel})")
                and images.first(rel, f"line {i} (timestamp {ts}, device {dev!r})", f"image {rel!r}")):
            continue
        if dev not in cams:
            raise DatasetError(f"{where}: camera {dev!r} is not a camera of {s / 'sensors.txt'}")
        pose = traj.get((ts, dev))
        if pose is None and dev in rig_of and (ts, rig_of[dev][0]) in traj:
            pose = _compose(rig_of[dev][1], traj[(ts, rig_of[dev][0])])
        if not (s / "records_data" / rel).is_file():
            raise DatasetError(f"{where}: image {s / 'records_data' / rel} not found")
        records.append((s / "records_data" / rel, rel, dev, ts, pose))
    lines.warn()
    images.warn()
    if not records:
        raise DatasetError(f"{rec_file}: no camera records")
    return records, cams


def _sequences(rows) -> list:
    """The sequence of each record ``(path, image path, camera, timestamp, pose, split)``:
    its camera id, after ``mapping/`` or ``query/`` with two kaptures; when one camera's
    records lie in several folders of ``records_data`` (kapture's own 7-Scenes importer
    keeps ``seq-01/``, ``seq-02/``, ... under one camera), that folder too."""
    part = {"train": "mapping/", "test": "query/", None: ""}
    folder = [r[1].rsplit("/", 1)[0] if "/" in r[1] else "" for r in rows]
    folders = {}
    for r, d in zip(rows, folder):
        folders.setdefault((r[5], r[2]), set()).add(d)
    return [part[r[5]] + r[2] + (f"/{d}" if d and len(folders[(r[5], r[2])]) > 1 else "")
            for r, d in zip(rows, folder)]


def load_kapture(folder, *, test_list=None, name: str | None = None, dedupe: bool = False) -> Dataset:
    """A kapture folder as a Dataset (layout, conventions, checks and split rule: module
    docstring; ``dedupe``: keep the first of duplicate records, with a warning)."""
    from sasse.results import camera_to_world

    root = Path(folder)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such kapture folder")
    if (root / "mapping" / "sensors" / "sensors.txt").is_file():
        if test_list is not None:
            raise DatasetError(f"{root}: the mapping/ and query/ kaptures are the splits; a test list "
                               "applies only to a single kapture")
        parts = [("train", root / "mapping")]
        if (root / "query" / "sensors" / "sensors.txt").is_file():
            parts.append(("test", root / "query"))
        layout = "kapture (mapping + query)"
    elif (root / "sensors" / "sensors.txt").is_file():
        parts, layout = [(None, root)], "kapture"
    else:
        raise DatasetError(f"{root}: not a kapture folder (no sensors/sensors.txt, nor "
                           "mapping/sensors/sensors.txt)")
    rows, without, intr = [], [], {}
    for split, r in parts:
        records, cams = _read_one(r, dedupe)
        for path, rel, dev, ts, pose in records:
            if pose is None:
                without.append(str(path))
                continue
            rows.append((path, rel, dev, ts, pose, split))
            intr[str(path)] = cams[dev]
    if not rows:
        raise DatasetError(f"{root}: no camera record has a pose in trajectories.txt")
    order = sorted(range(len(rows)), key=lambda k: (rows[k][5] == "test", rows[k][2], rows[k][3], rows[k][1]))
    rows = [rows[k] for k in order]
    try:
        poses = camera_to_world(np.array([r[4] for r in rows]))
    except ValueError as e:
        raise DatasetError(f"{root}: trajectories: {e}") from None
    rels = [r[1] for r in rows]
    if parts[0][0] is not None:
        splits = np.array([r[5] for r in rows], dtype="<U5")
    else:
        top = {rel.split("/", 1)[0] for rel in rels}
        if test_list is None and top <= {"mapping", "query"} and len(top) == 2:
            splits = np.array(["test" if rel.startswith("query/") else "train" for rel in rels], dtype="<U5")
        else:
            splits = assign_splits(rels, test_list)
    seqs, frames = sequences_and_frames(rels, keys=[(r[3], r[1]) for r in rows], sequences=_sequences(rows))
    paths = [r[0] for r in rows]
    info = {"layout": layout, "without_pose": without, "timestamps": {str(r[0]): r[3] for r in rows}}
    distinct = {tuple(sorted((k, str(v)) for k, v in d.items())) for d in intr.values()}
    intrinsics = None
    if len(distinct) == 1:
        intrinsics = next(iter(intr.values()))
    else:
        info["intrinsics_by_image"] = {str(p): intr[str(p)] for p in paths}
    return Dataset(name or root.resolve().name, root, paths, poses, seqs, frames, splits, intrinsics, info=info)
