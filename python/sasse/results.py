"""Pose results for other tools: the two pose conventions and the result files.

Conventions of a 7-vector ``[qw qx qy qz tx ty tz]``:

- ``camera-to-world`` (the library's): ``q`` rotates camera axes into world axes and
  ``t`` is the camera centre ``C`` in world coordinates, ``x_w = R(q) x_c + C``.
- ``world-to-camera`` (COLMAP, hloc, kapture): ``x_c = R(q) x_w + t``, so
  ``q_w2c = conj(q_c2w)`` and ``t = -R_c2w^T C``; ``C = -R_w2c^T t``.

Both conversions are the inverse of a rigid transform, so one function does both.
Quaternions are returned with the library's canonical sign (``qw >= 0``).

Formats (:func:`format_results`):

- ``hloc``: ``name qw qx qy qz tx ty tz`` per line, world-to-camera, numbers as
  Python/numpy ``str`` of a float64 (shortest round-trip), one space between fields,
  ``\\n`` after every line: what hloc's ``localize_sfm`` writes and its evaluation
  (and ``pycolmap``-based scripts) read.  Names must not contain whitespace.
- ``json``: ``{"convention": ..., "poses": [{"image", "qw", ..., "tz"[, "confidence"]}]}``.
- ``csv``: header ``image,qw,qx,qy,qz,tx,ty,tz[,confidence]``, one row per image.
- ``text``: the readable table ``sasse localize`` prints (6 decimals).
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from sasse.pose import as_poses, canonicalize, quat_to_rotmat

__all__ = ["CONVENTIONS", "RESULT_FORMATS", "camera_to_world", "world_to_camera", "convert",
           "resolve_convention", "format_results", "check_output", "write_results", "read_hloc", "format_for_path"]

CONVENTIONS = ("camera-to-world", "world-to-camera")
RESULT_FORMATS = ("text", "hloc", "json", "csv")
COLUMNS = ["qw", "qx", "qy", "qz", "tx", "ty", "tz"]


def _invert(P) -> np.ndarray:
    """Inverse rigid transforms of ``(n, 7)`` poses: ``[conj(q), -R(q)^T t]``."""
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 7:
        raise ValueError(f"poses must have shape (n, 7) [qw qx qy qz tx ty tz], got {P.shape}")
    P = as_poses(P)                               # finite, unit quaternions (renormalized)
    R = quat_to_rotmat(P[:, :4])
    out = np.empty_like(P)
    out[:, 0] = P[:, 0]
    out[:, 1:4] = -P[:, 1:4]
    out[:, :4] = canonicalize(out[:, :4])
    out[:, 4:] = -np.einsum("nji,nj->ni", R, P[:, 4:])
    return out + 0.0                              # no negative zeros


def camera_to_world(poses_w2c) -> np.ndarray:
    """World-to-camera ``(n, 7)`` ``[q, t]`` (COLMAP's ``qvec tvec``) to the library's
    camera-to-world quaternion and camera centre ``C = -R^T t``."""
    return _invert(poses_w2c)


def world_to_camera(poses_c2w) -> np.ndarray:
    """The library's ``(n, 7)`` poses (camera-to-world, centre) to world-to-camera ``[q, t]``."""
    return _invert(poses_c2w)


def convert(poses_c2w, convention: str) -> np.ndarray:
    """The library's poses in ``convention`` (one of :data:`CONVENTIONS`)."""
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    P = as_poses(np.asarray(poses_c2w, dtype=np.float64).reshape(-1, 7))
    return P if convention == "camera-to-world" else world_to_camera(P)


def _num(v: float) -> str:
    return str(float(v) + 0.0)                    # + 0.0: no "-0.0"


def resolve_convention(fmt: str, convention: str | None = None, with_confidence: bool = False) -> str:
    """The convention a result file is written in; ValueError for what ``fmt`` cannot hold."""
    if fmt not in RESULT_FORMATS:
        raise ValueError(f"format must be one of {RESULT_FORMATS}, got {fmt!r}")
    if convention is None:
        convention = "world-to-camera" if fmt == "hloc" else "camera-to-world"
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    if fmt == "hloc" and convention != "world-to-camera":
        raise ValueError("hloc's results format is world-to-camera by definition; "
                         "use --format json or csv for camera-to-world poses")
    if fmt == "hloc" and with_confidence:
        raise ValueError("hloc's results format has no confidence column (its reader takes every number "
                         "after the name as the pose); use --format json or csv")
    return convention


def format_results(names, poses_c2w, fmt: str, convention: str | None = None, confidence=None) -> str:
    """The text of a result file (see the module docstring).

    names : one name per pose (image paths as the user gave them, or descriptor rows).
    poses_c2w : ``(n, 7)`` in the library's convention; written in ``convention``
        (default: world-to-camera for ``hloc``, which is defined so; camera-to-world
        otherwise).
    confidence : optional ``(n,)``, added as a last column (not in ``hloc``).
    """
    convention = resolve_convention(fmt, convention, confidence is not None)
    names = [str(n) for n in names]
    P = convert(poses_c2w, convention)
    if len(names) != len(P):
        raise ValueError(f"{len(names)} names for {len(P)} poses")
    conf = None if confidence is None else np.asarray(confidence, dtype=np.float64).reshape(-1)
    if conf is not None and conf.size != len(P):
        raise ValueError(f"{conf.size} confidences for {len(P)} poses")
    if fmt == "hloc":
        for n in names:
            if not n or any(c.isspace() for c in n):
                raise ValueError(f"image name {n!r} is empty or contains whitespace, which hloc's "
                                 "whitespace-separated format cannot hold; use --format json or csv")
        return "".join(f"{n} " + " ".join(_num(v) for v in p) + "\n" for n, p in zip(names, P))
    if fmt == "text":
        head = "# image " + " ".join(COLUMNS) + (" confidence" if conf is not None else "")
        if convention != "camera-to-world":
            head += f" ({convention})"
        rows = [n + " " + " ".join(f"{v:.6f}" for v in p) + (f" {conf[i]:.4f}" if conf is not None else "")
                for i, (n, p) in enumerate(zip(names, P))]
        return "\n".join([head] + rows) + "\n"
    records = []
    for i, (n, p) in enumerate(zip(names, P)):
        rec = {"image": n, **{k: float(v) + 0.0 for k, v in zip(COLUMNS, p)}}
        if conf is not None:
            rec["confidence"] = float(conf[i])
        records.append(rec)
    if fmt == "json":
        return json.dumps({"convention": convention, "poses": records}, indent=2) + "\n"
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    keys = ["image"] + COLUMNS + (["confidence"] if conf is not None else [])
    w.writerow(keys)
    for rec in records:
        w.writerow([rec["image"]] + [_num(rec[k]) for k in keys[1:]])
    return buf.getvalue()


def format_for_path(path) -> str:
    """The result format a file name implies: ``.json``, ``.csv``, else ``hloc``."""
    suffix = Path(path).suffix.lower()
    return {".json": "json", ".csv": "csv"}.get(suffix, "hloc")


def check_output(path, force: bool = False) -> Path:
    """``path`` if a results file may be written there: not a folder, in an existing
    folder, and not an existing file unless ``force``; ValueError otherwise."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not a results file")
    if path.exists() and not force:
        raise ValueError(f"{path} exists; pass --force to overwrite it")
    if not path.parent.is_dir():
        raise ValueError(f"{path.parent}: no such folder for the results file")
    return path


def write_results(path, names, poses_c2w, fmt: str | None = None, convention: str | None = None,
                  confidence=None, force: bool = False) -> Path:
    """Write :func:`format_results` to ``path`` atomically (a failure leaves any existing
    file as it was); an existing file is an error unless ``force``."""
    from sasse.model_io import _atomic_write

    path = check_output(path, force)
    fmt = fmt or format_for_path(path)
    text = format_results(names, poses_c2w, fmt, convention, confidence)
    _atomic_write(path, text.encode("utf-8"))
    return path


def read_hloc(path):
    """``(names, poses)`` of an hloc results file; poses converted to camera-to-world.
    A malformed line is a ValueError naming the file and line."""
    names, rows = [], []
    for i, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        tok = line.split()
        if len(tok) != 8:
            raise ValueError(f"{path}:{i}: expected 'name qw qx qy qz tx ty tz', found {len(tok)} fields")
        try:
            rows.append([float(v) for v in tok[1:]])
        except ValueError:
            raise ValueError(f"{path}:{i}: not a number in {line.strip()!r}") from None
        names.append(tok[0])
    return names, camera_to_world(np.array(rows).reshape(-1, 7))
