"""Microsoft 7-Scenes.

Layout: ``scene/seq-XX/frame-XXXXXX.color.png`` with ``frame-XXXXXX.pose.txt`` (a 4x4
camera-to-world matrix, OpenCV camera axes, metres), and ``TrainSplit.txt`` /
``TestSplit.txt`` whose lines are ``sequenceN``.  Quirks of the real files handled here:
CRLF line endings in the split files; tab-separated pose rows with leading spaces and
three-digit exponents (``9.3817085e-001``); rotation blocks that are orthonormal only
to about 1.5e-4 (projected onto the nearest rotation).  Colour frames may also be
``.color.jpg`` (re-encoded redistributions), used when the ``.png`` is absent.

Depth: ``frame-XXXXXX.depth.png`` (uint16 millimetres, 65535 or 0 = invalid) where it
exists; :func:`depth_path` finds it and ``info["depth_frames"]`` counts them.
Registration caveat: 7-Scenes' depth comes from the Kinect depth camera and is NOT
registered to the colour camera (a different viewpoint, and focal about 585 px instead of
525), so back-projecting colour keypoints with it misplaces points by a few pixels at
depth edges; the built-in renderer's depth is registered (same camera as the colour).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from sasse.datasets.base import Dataset, DatasetError, missing_image, parse_floats
from sasse.pose import matrix_to_pose

__all__ = ["SEVEN_SCENES_INTRINSICS", "depth_path", "load_7scenes", "read_pose_file"]

#: Pinhole intrinsics of the 7-Scenes colour camera (640 x 480), see docs/datasets.md.
SEVEN_SCENES_INTRINSICS = {"fx": 525.0, "fy": 525.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
#: Optional file at a scene's root (a sasse extension, written by ``sasse render``):
#: one line ``fx fy cx cy width height`` that replaces :data:`SEVEN_SCENES_INTRINSICS`.
INTRINSICS_FILE = "intrinsics.txt"
#: Optional file at a scene's root (written by ``sasse render --camera``): one line
#: ``MODEL WIDTH HEIGHT PARAMS...`` in COLMAP syntax, the whole camera (distortion
#: included); the intrinsics file beside it, if any, must hold its pinhole part.
CAMERA_FILE = "camera.txt"


def read_intrinsics_file(path: Path) -> dict:
    """The camera of an :data:`INTRINSICS_FILE`; DatasetError naming the file otherwise."""
    try:
        tok = [t for ln in Path(path).read_text().splitlines() if not ln.startswith("#") for t in ln.split()]
        fx, fy, cx, cy, w, h = (float(t) for t in tok)
    except (OSError, ValueError):
        raise DatasetError(f"{path}: expected one line 'fx fy cx cy width height'") from None
    if not (fx > 0 and fy > 0 and w >= 1 and h >= 1 and w == int(w) and h == int(h) and np.isfinite([cx, cy]).all()):
        raise DatasetError(f"{path}: expected fx, fy > 0, finite cx, cy and integer width, height >= 1")
    return {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": int(w), "height": int(h)}


def read_camera_file(path: Path, intrinsics: dict | None = None) -> dict:
    """The intrinsics dict (model, params, fx fy cx cy width height) of a
    :data:`CAMERA_FILE`; DatasetError naming the file and the field, or naming both files
    when ``intrinsics`` (the :data:`INTRINSICS_FILE`'s) is not the camera's pinhole part."""
    from sasse.datasets.camera import camera_intrinsics, parse_camera

    try:
        lines = [ln for ln in Path(path).read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    except (OSError, UnicodeDecodeError):
        raise DatasetError(f"{path}: cannot read the camera file") from None
    if len(lines) != 1:
        raise DatasetError(f"{path}: expected one line 'MODEL WIDTH HEIGHT PARAMS...', found {len(lines)}")
    cam = camera_intrinsics(parse_camera(str(path), lines[0]))
    if intrinsics is not None:
        for k in ("fx", "fy", "cx", "cy", "width", "height"):
            if not np.isclose(intrinsics[k], cam[k], rtol=1e-9, atol=1e-9):
                raise DatasetError(f"{path}: {k} = {cam[k]:g} contradicts {INTRINSICS_FILE}'s {intrinsics[k]:g}")
    return cam


def read_pose_file(path: Path) -> np.ndarray:
    """A 4x4 matrix from a 7-Scenes ``.pose.txt``; DatasetError naming file and line."""
    try:
        lines = [ln for ln in Path(path).read_text().splitlines() if ln.strip()]
    except OSError as e:
        raise DatasetError(f"{path}: cannot read pose file ({e.strerror})") from None
    if len(lines) != 4:
        raise DatasetError(f"{path}: expected 4 rows of a 4x4 matrix, found {len(lines)}")
    T = np.stack([parse_floats(ln, 4, path, i + 1, "pose matrix row") for i, ln in enumerate(lines)])
    try:
        return matrix_to_pose(T, name=str(path))
    except ValueError as e:
        raise DatasetError(str(e)) from None


def depth_path(color_path) -> Path | None:
    """The ``frame-XXXXXX.depth.png`` beside a colour frame, or None when absent."""
    p = Path(color_path)
    d = p.with_name(p.name.split(".")[0] + ".depth.png")
    return d if d.is_file() else None


def _read_split(path: Path) -> list:
    """Sequence numbers of a split file; a sequence listed twice is an error (its frames
    would be counted twice)."""
    if not path.is_file():
        raise DatasetError(f"{path}: split file not found")
    seqs, first = [], {}
    for i, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        m = re.fullmatch(r"sequence(\d+)", line)
        if not m:
            raise DatasetError(f"{path}:{i}: expected 'sequenceN', found {line!r}")
        n = int(m.group(1))
        if n in first:
            raise DatasetError(f"{path}:{i}: sequence{n} listed twice (first at line {first[n]})")
        first[n] = i
        seqs.append(n)
    return seqs


def load_7scenes(root, name: str | None = None, skip_missing: bool = False) -> Dataset:
    """Load one 7-Scenes scene folder (both splits; use ``.split("train")``).

    Intrinsics: the scene's ``camera.txt`` when there is one (:data:`CAMERA_FILE`, the whole
    camera), else its ``intrinsics.txt`` (:data:`INTRINSICS_FILE`, the rendered scenes'),
    else :data:`SEVEN_SCENES_INTRINSICS`.
    A sequence in both split files, or listed twice in one, is a DatasetError; so is a
    ``frame-*.pose.txt`` without its colour image, unless ``skip_missing`` (then a
    DatasetWarning and the frame is left out)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such 7-Scenes scene folder")
    paths, poses, seqs, frames, splits = [], [], [], [], []
    listed = {}
    for split, fname in (("train", "TrainSplit.txt"), ("test", "TestSplit.txt")):
        for n in _read_split(root / fname):
            if n in listed:
                raise DatasetError(f"{root / fname}: sequence{n} is also in {listed[n]}")
            listed[n] = fname
            seq_dir = root / f"seq-{n:02d}"
            if not seq_dir.is_dir():
                raise DatasetError(f"{root / fname}: lists sequence{n} but {seq_dir} does not exist")
            images = {p.name.split(".")[0]: p for p in sorted(seq_dir.glob("frame-*.color.jpg"))}
            images.update({p.name.split(".")[0]: p for p in sorted(seq_dir.glob("frame-*.color.png"))})
            for pf in sorted(seq_dir.glob("frame-*.pose.txt")):
                if pf.name.split(".")[0] not in images:
                    missing_image(f"{pf}: pose file without its image {pf.name.split('.')[0]}.color.png", skip_missing)
            if not images:
                raise DatasetError(f"{seq_dir}: no frame-XXXXXX.color.png images")
            for stem in sorted(images):
                img = images[stem]
                pf = seq_dir / f"{stem}.pose.txt"
                if not pf.is_file():
                    raise DatasetError(f"{pf}: pose file missing for {img.name}")
                paths.append(img)
                poses.append(read_pose_file(pf))
                seqs.append(f"seq-{n:02d}")
                frames.append(int(stem.split("-")[1]))
                splits.append(split)
    intr = root / INTRINSICS_FILE
    intrinsics = read_intrinsics_file(intr) if intr.is_file() else dict(SEVEN_SCENES_INTRINSICS)
    if (root / CAMERA_FILE).is_file():
        intrinsics = read_camera_file(root / CAMERA_FILE, intrinsics if intr.is_file() else None)
    return Dataset(name or root.name, root, paths, np.array(poses).reshape(-1, 7), np.array(seqs),
                   np.array(frames), np.array(splits), intrinsics,
                   info={"layout": "7scenes", "depth_frames": sum(depth_path(p) is not None for p in paths)})
