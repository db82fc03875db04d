"""COLMAP sparse models: ``cameras``, ``images`` and ``points3D``, binary or text.

A model folder holds ``cameras.bin``, ``images.bin``, ``points3D.bin`` (little-endian)
or the ``.txt`` versions; when both are there the binary files are read, as COLMAP
does.  COLMAP 3.12+ also writes ``rigs`` and ``frames`` files; they are not needed
here because every image still carries its own pose.

Binary layout (all little-endian):

- ``cameras.bin``: ``u64 n``, then per camera ``u32 camera_id, i32 model_id,
  u64 width, u64 height, f64 params[P(model)]``.
- ``images.bin``: ``u64 n``, then per image ``u32 image_id, f64 qw qx qy qz,
  f64 tx ty tz, u32 camera_id, name (UTF-8, NUL-terminated), u64 m``, then ``m``
  times ``f64 x, f64 y, i64 point3D_id`` (``-1``: no 3D point).
- ``points3D.bin``: ``u64 n``, then per point ``u64 point3D_id, f64 x y z,
  u8 r g b, f64 error, u64 t``, then ``t`` times ``u32 image_id, u32 point2D_idx``.

Cameras are validated as they are read, by the camera table of the C++ core
(``sasse._core.camera``, ``cpp/include/sasse/camera.hpp``): a model it does not support
(EQUIRECTANGULAR, FOV, the fisheye models, ...), a wrong parameter count, a size outside
[1, 2^31 - 1], a focal length that is not finite and plausible, or a non-finite
principal point or distortion is a DatasetError naming the file and the line or byte.

Duplicates are errors naming both places (lines of a text file, records and byte
offsets of a binary one): two camera records with one camera id, two image records
with one image id, two image ids naming one image file, two 3D points with one id.
With ``dedupe=True`` the first record of each is kept and a DatasetWarning says how
many were dropped.

Poses: ``q, t`` map world to camera, ``x_cam = R(q) x_world + t`` (Hamilton
quaternion, w first); the camera centre is ``C = -R^T t`` and the camera-to-world
quaternion of the library is the conjugate ``[qw, -qx, -qy, -qz]``.  Camera axes are
OpenCV's (x right, y down, z forward), as in the rest of the library.
"""
from __future__ import annotations

import functools
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sasse.datasets.base import Dataset, DatasetError, Duplicates, check_unit_quaternion, floats_at
from sasse.datasets.camera import camera_intrinsics as _intrinsics_of
from sasse.datasets.camera import make_camera, model_row, parse_camera
from sasse.datasets.splits import assign_splits, sequences_and_frames

__all__ = ["ColmapCamera", "ColmapImage", "ColmapPoint3D", "ColmapModel",
           "read_colmap_model", "load_colmap", "find_model_dir", "camera_intrinsics"]

#: An upper bound on any count read from a file before anything is allocated for it.
_MAX_COUNT = 1 << 40
_POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("point3D_id", "<i8")])
_TRACK = np.dtype([("image_id", "<u4"), ("point2D_idx", "<u4")])


@dataclass
class ColmapCamera:
    """One camera record: its id and the validated ``sasse._core.camera.Camera``."""
    camera_id: int
    camera: object

    @property
    def model(self) -> str:
        return self.camera.model

    @property
    def width(self) -> int:
        return int(self.camera.width)

    @property
    def height(self) -> int:
        return int(self.camera.height)

    @property
    def params(self) -> np.ndarray:
        return np.array(self.camera.params, dtype=np.float64)


@dataclass
class ColmapImage:
    """One registered image; ``qvec tvec`` are COLMAP's world-to-camera pose."""
    image_id: int
    name: str
    qvec: np.ndarray              # (4,) qw qx qy qz
    tvec: np.ndarray              # (3,)
    camera_id: int
    xys: np.ndarray               # (m, 2) keypoint pixels
    point3D_ids: np.ndarray       # (m,) int64, -1 where the keypoint has no 3D point

    @property
    def pose(self) -> np.ndarray:
        """``[qw qx qy qz tx ty tz]`` camera-to-world, camera centre (the library's convention)."""
        from sasse.results import camera_to_world

        return camera_to_world(np.r_[self.qvec, self.tvec][None])[0]


@dataclass
class ColmapPoint3D:
    point3D_id: int
    xyz: np.ndarray               # (3,)
    rgb: np.ndarray               # (3,) uint8
    error: float                  # mean reprojection error, pixels (-1: not computed)
    image_ids: np.ndarray         # (t,) track: observing image ids ...
    point2D_idxs: np.ndarray      # (t,) ... and the keypoint index in each


@dataclass
class ColmapModel:
    cameras: dict = field(default_factory=dict)     # camera_id -> ColmapCamera
    images: dict = field(default_factory=dict)      # image_id -> ColmapImage
    points3D: dict = field(default_factory=dict)    # point3D_id -> ColmapPoint3D
    path: Path | None = None
    binary: bool = True


@functools.lru_cache(maxsize=None)
def _struct(fmt: str) -> struct.Struct:
    return struct.Struct("<" + fmt)


class _Reader:
    """Bounds-checked little-endian reads; errors name the file and the byte offset."""

    def __init__(self, path: Path):
        self.path = path
        self.data = path.read_bytes()
        self.pos = 0

    def fail(self, what: str, at: int | None = None):
        raise DatasetError(f"{self.path}: byte {self.pos if at is None else at}: {what}")

    def take(self, n: int, what: str) -> memoryview:
        if n > len(self.data) - self.pos:
            self.fail(f"truncated {what}: expected {n} bytes, found {len(self.data) - self.pos}")
        out = memoryview(self.data)[self.pos:self.pos + n]
        self.pos += n
        return out

    def unpack(self, fmt: str, what: str):
        st = _struct(fmt)
        return st.unpack(self.take(st.size, what))

    def count(self, what: str, item_bytes: int) -> int:
        at = self.pos
        (n,) = self.unpack("Q", f"number of {what}")
        if n > _MAX_COUNT or n * item_bytes > len(self.data) - self.pos:
            self.fail(f"{n} {what} need at least {n * item_bytes} bytes, {len(self.data) - self.pos} remain", at)
        return n

    def array(self, dtype: np.dtype, n: int, what: str) -> np.ndarray:
        return np.frombuffer(self.take(n * dtype.itemsize, what), dtype=dtype).copy()

    def cstring(self, what: str) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            self.fail(f"{what} has no terminating NUL byte")
        raw = self.data[self.pos:end]
        try:
            s = raw.decode("utf-8")
        except UnicodeDecodeError:
            self.fail(f"{what} is not UTF-8: {raw[:40]!r}")
        self.pos = end + 1
        return s

    def finish(self):
        if self.pos != len(self.data):
            self.fail(f"{len(self.data) - self.pos} unexpected bytes after the last record")


def _read_cameras_bin(path: Path, dedupe: bool = False) -> dict:
    r = _Reader(path)
    cams, ids = {}, Duplicates(path, dedupe)
    for k in range(r.count("cameras", 24)):
        at = r.pos
        cid, mid, w, h = r.unpack("IiQQ", "camera record")
        n = model_row(mid, f"{path}: byte {at + 4}: camera {cid}")["num_params"]
        params = r.unpack(f"{n}d", f"camera {cid} parameters")
        cam = make_camera(f"{path}: byte {at}: camera {cid}", mid, w, h, params)
        if ids.first(cid, f"record {k} (byte {at})", f"camera id {cid}"):
            cams[cid] = ColmapCamera(cid, cam)
    r.finish()
    ids.warn()
    return cams


def _read_images_bin(path: Path, dedupe: bool = False) -> dict:
    r = _Reader(path)
    images, ids, names = {}, Duplicates(path, dedupe), Duplicates(path, dedupe)
    for k in range(r.count("images", 73)):
        at = r.pos
        iid, qw, qx, qy, qz, tx, ty, tz, cid = r.unpack("I7dI", "image record")
        name = r.cstring("image name")
        m = r.count("2D points", _POINT2D.itemsize)
        pts = r.array(_POINT2D, m, "2D points")
        q = floats_at([qw, qx, qy, qz], f"{path}: byte {at}", "qvec")
        t = floats_at([tx, ty, tz], f"{path}: byte {at}", "tvec")
        where = f"record {k} (byte {at}, image id {iid})"
        if ids.first(iid, where, f"image id {iid}") and names.first(name, where, f"image name {name!r}"):
            images[iid] = ColmapImage(iid, name, q, t, cid, np.stack([pts["x"], pts["y"]], axis=1),
                                      pts["point3D_id"].astype(np.int64))
    r.finish()
    ids.warn()
    names.warn()
    return images


def _read_points3D_bin(path: Path, dedupe: bool = False) -> dict:
    r = _Reader(path)
    points, ids = {}, Duplicates(path, dedupe)
    for k in range(r.count("3D points", 43 + 8)):
        at = r.pos
        pid, x, y, z, cr, cg, cb, err = r.unpack("Q3d3Bd", "3D point record")
        t = r.count("track elements", _TRACK.itemsize)
        track = r.array(_TRACK, t, "track")
        if ids.first(pid, f"record {k} (byte {at})", f"point3D id {pid}"):
            points[pid] = ColmapPoint3D(pid, np.array([x, y, z]), np.array([cr, cg, cb], np.uint8), float(err),
                                        track["image_id"].astype(np.int64), track["point2D_idx"].astype(np.int64))
    r.finish()
    ids.warn()
    return points


def _text_lines(path: Path, keep_blank: bool = False):
    """``(line number, text)`` of the data lines: comments (``#``) skipped, and blank
    lines too unless ``keep_blank`` (an image without keypoints has a blank line)."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise DatasetError(f"{path}: not UTF-8 text (byte {e.start})") from None
    for i, line in enumerate(text.splitlines(), 1):
        if line.startswith("#") or (not keep_blank and not line.strip()):
            continue
        yield i, line


def _ints(tokens, where, what):
    try:
        return [int(v) for v in tokens]
    except ValueError:
        raise DatasetError(f"{where}: not an integer in {what}: {' '.join(tokens)!r}") from None


def _read_cameras_txt(path: Path, dedupe: bool = False) -> dict:
    cams, ids = {}, Duplicates(path, dedupe)
    for i, line in _text_lines(path):
        where = f"{path}:{i}"
        tok = line.split(maxsplit=1)
        if len(tok) < 2:
            raise DatasetError(f"{where}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', found {line!r}")
        cid = _ints(tok[:1], where, "CAMERA_ID")[0]
        cam = parse_camera(f"{where}: camera {cid}", tok[1])
        if ids.first(cid, f"line {i}", f"camera id {cid}"):
            cams[cid] = ColmapCamera(cid, cam)
    ids.warn()
    return cams


def _read_images_txt(path: Path, dedupe: bool = False) -> dict:
    images, ids, names = {}, Duplicates(path, dedupe), Duplicates(path, dedupe)
    lines = _text_lines(path, keep_blank=True)
    for i, line in lines:
        if not line.strip():
            continue                              # blank lines between records
        where = f"{path}:{i}"
        tok = line.split(maxsplit=9)
        if len(tok) != 10:
            raise DatasetError(f"{where}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', found {line!r}")
        iid, cid = _ints([tok[0], tok[8]], where, "IMAGE_ID CAMERA_ID")
        qt = floats_at(tok[1:8], where, "QW QX QY QZ TX TY TZ")
        nxt = next(lines, None)
        if nxt is None:
            raise DatasetError(f"{where}: image {iid} has no POINTS2D line (each image takes two lines)")
        j, pline = nxt
        vals = pline.split()
        if len(vals) % 3:
            raise DatasetError(f"{path}:{j}: POINTS2D must be triples 'X Y POINT3D_ID', found {len(vals)} values")
        xy = floats_at(vals[0::3], f"{path}:{j}", "X").reshape(-1)
        yy = floats_at(vals[1::3], f"{path}:{j}", "Y").reshape(-1)
        pids = np.array(_ints(vals[2::3], f"{path}:{j}", "POINT3D_ID"), np.int64).reshape(-1)
        name = tok[9].rstrip("\r\n")
        here = f"line {i} (image id {iid})"
        if ids.first(iid, here, f"image id {iid}") and names.first(name, here, f"image name {name!r}"):
            images[iid] = ColmapImage(iid, name, qt[:4], qt[4:], cid, np.stack([xy, yy], axis=1), pids)
    ids.warn()
    names.warn()
    return images


def _read_points3D_txt(path: Path, dedupe: bool = False) -> dict:
    points, ids = {}, Duplicates(path, dedupe)
    for i, line in _text_lines(path):
        where = f"{path}:{i}"
        tok = line.split()
        if len(tok) < 8 or (len(tok) - 8) % 2:
            raise DatasetError(f"{where}: expected 'POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...', "
                               f"found {len(tok)} values")
        pid = _ints(tok[:1], where, "POINT3D_ID")[0]
        xyz = floats_at(tok[1:4], where, "X Y Z")
        rgb = _ints(tok[4:7], where, "R G B")
        if not all(0 <= c <= 255 for c in rgb):
            raise DatasetError(f"{where}: colour must be 0..255, got {rgb}")
        err = float(floats_at(tok[7:8], where, "ERROR")[0])
        track = np.array(_ints(tok[8:], where, "TRACK"), np.int64).reshape(-1, 2)
        if ids.first(pid, f"line {i}", f"point3D id {pid}"):
            points[pid] = ColmapPoint3D(pid, xyz, np.array(rgb, np.uint8), err, track[:, 0], track[:, 1])
    ids.warn()
    return points


_READERS = {"bin": (_read_cameras_bin, _read_images_bin, _read_points3D_bin),
            "txt": (_read_cameras_txt, _read_images_txt, _read_points3D_txt)}


def _model_kind(d: Path, points3D: bool = True) -> str | None:
    names = ["cameras", "images"] + (["points3D"] if points3D else [])
    for ext in ("bin", "txt"):
        if all((d / f"{n}.{ext}").is_file() for n in names):
            return ext
    return None


def read_colmap_model(model_dir, points3D: bool = True, *, dedupe: bool = False) -> ColmapModel:
    """Read a COLMAP sparse model folder (binary preferred over text, as COLMAP does).

    Returns cameras (model, size, parameters), images (name, world-to-camera ``qvec``
    and ``tvec``, camera id, keypoints with their 3D point ids) and, unless
    ``points3D=False``, the 3D points (xyz, colour, error, track).  Malformed files,
    cameras the camera table refuses and duplicate records raise DatasetError naming
    the file and the line or byte offset (``dedupe``: keep the first of each, with a
    DatasetWarning; module docstring)."""
    d = Path(model_dir)
    if not d.is_dir():
        raise DatasetError(f"{d}: no such COLMAP model folder")
    kind = _model_kind(d, points3D)
    if kind is None:
        need = "cameras, images" + (" and points3D" if points3D else "")
        found = sorted(p.name for p in d.iterdir() if p.suffix in (".bin", ".txt"))
        raise DatasetError(f"{d}: not a COLMAP model: needs {need} as .bin or .txt files, found {found or 'none'}")
    rc, ri, rp = _READERS[kind]
    model = ColmapModel(rc(d / f"cameras.{kind}", dedupe), ri(d / f"images.{kind}", dedupe), {}, d, kind == "bin")
    if points3D:
        model.points3D = rp(d / f"points3D.{kind}", dedupe)
    for img in model.images.values():
        if img.camera_id not in model.cameras:
            raise DatasetError(f"{d / f'images.{kind}'}: image {img.image_id} ({img.name}) uses camera "
                               f"{img.camera_id}, which is not in cameras.{kind}")
    return model


def camera_intrinsics(cam: ColmapCamera) -> dict:
    """The camera as a dict: ``model``, ``width``, ``height``, ``params`` and ``fx fy cx
    cy`` (the keys of the 7-Scenes intrinsics; every supported model has them)."""
    return _intrinsics_of(cam.camera)


def find_model_dir(path) -> Path | None:
    """The model folder of ``path``: itself, ``sparse/0`` or ``sparse`` (COLMAP's workspace)."""
    p = Path(path)
    for d in (p, p / "sparse" / "0", p / "sparse"):
        if d.is_dir() and _model_kind(d, points3D=False):
            return d
    return None


def _find_images_dir(model_dir: Path) -> Path:
    for d in (model_dir, model_dir.parent, model_dir.parent.parent):
        if (d / "images").is_dir():
            return d / "images"
    raise DatasetError(f"{model_dir}: no images/ folder in it, beside it or beside its parent "
                       "(COLMAP's workspace: WS/images with WS/sparse/0); pass images_dir (--images)")


def _scene_name(path: Path) -> str:
    """The workspace's name for ``WS``, ``WS/sparse`` or ``WS/sparse/0``."""
    parts = path.resolve().parts
    while len(parts) > 1 and (parts[-1] == "sparse" or (parts[-1].isdigit() and len(parts) > 2
                                                        and parts[-2] == "sparse")):
        parts = parts[:-1]
    return parts[-1]


def load_colmap(model_dir, images_dir=None, *, test_list=None, name: str | None = None,
                dedupe: bool = False) -> Dataset:
    """A COLMAP model as a Dataset of its registered images.

    model_dir : the model folder, or a workspace holding ``sparse/0`` or ``sparse``.
    images_dir : the folder the image names are relative to; by default ``images/`` in
        the model folder, beside it, or beside its parent (``WS/images`` for
        ``WS/sparse/0``).
    test_list : a file of image names, one per line (hloc's query lists: the first
        token of each line), that form the test split; without it every 8th image in
        name order (the 1st, 9th, ...) is a test image (:mod:`sasse.datasets.splits`).

    Poses are converted to camera-to-world quaternions and camera centres; frames are
    in name order; the sequence of a frame is the folder part of its name.
    ``intrinsics`` is the camera dict when all images share one camera, else None and
    ``info["intrinsics_by_image"]`` maps every image path to its camera;
    ``info["image_ids"]`` maps every image path to its COLMAP image id (per-image facts
    in ``info`` are keyed by path, so they stay valid in ``Dataset.subset``).
    Cameras are validated and duplicates refused (or with ``dedupe`` dropped) as
    :func:`read_colmap_model` does; ``info["dedupe"]`` keeps the choice for the
    readers of the same model later (the SfM landmarks).
    """
    from sasse.results import camera_to_world

    found = find_model_dir(model_dir)
    if found is None:
        raise DatasetError(f"{model_dir}: no COLMAP model (cameras and images .bin/.txt) in it, "
                           "in sparse/0 or in sparse")
    model = read_colmap_model(found, points3D=False, dedupe=dedupe)
    if not model.images:
        raise DatasetError(f"{found}: the COLMAP model has no registered images")
    root = Path(images_dir) if images_dir is not None else _find_images_dir(found)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such images folder")
    imgs = sorted(model.images.values(), key=lambda im: im.name)
    names = [im.name for im in imgs]
    for im in imgs:
        check_unit_quaternion(im.qvec, f"{found}: image {im.image_id} ({im.name})")
    try:
        poses = camera_to_world(np.array([np.r_[im.qvec, im.tvec] for im in imgs]))
    except ValueError as e:
        raise DatasetError(f"{found}: {e}") from None
    paths = [root / n for n in names]
    for p in paths:
        if not p.is_file():
            raise DatasetError(f"{p}: image of {found / ('images.' + ('bin' if model.binary else 'txt'))} "
                               "not found (wrong --images folder?)")
    seqs, frames = sequences_and_frames(names)
    splits = assign_splits(names, test_list)
    cams = {im.camera_id for im in imgs}
    intrinsics, info = None, {"layout": "colmap", "model_dir": str(found), "binary": model.binary,
                              "image_ids": {str(p): im.image_id for p, im in zip(paths, imgs)}, "dedupe": dedupe}
    if len(cams) == 1:
        intrinsics = camera_intrinsics(model.cameras[cams.pop()])
    else:
        info["intrinsics_by_image"] = {str(p): camera_intrinsics(model.cameras[im.camera_id])
                                       for p, im in zip(paths, imgs)}
    return Dataset(name or _scene_name(Path(model_dir)), root, paths, poses, seqs, frames, splits, intrinsics,
                   info=info)
