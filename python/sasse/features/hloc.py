"""A user's own local features: arrays in Python or hloc's ``features.h5``.

hloc (Sarlin et al. 2019, ``hloc/extract_features.py``) writes one HDF5 group per image,
named by the image's path relative to the image folder (``seq-01/frame-000000.color.png``:
"/" makes nested groups), holding

* ``keypoints`` (n, 2): x, y in pixels of the original image (OpenCV's convention: the
  centre of the first pixel is 0, 0), float32 or float16 (``as_half``);
* ``descriptors`` (D, n): one column per keypoint (hloc stores them transposed);
* ``scores`` (n,): detection scores (optional here);
* ``image_size`` (2,): width, height of the original image.

sasse reads that layout (h5py, the optional extra ``sasse[hloc]``) and writes it
(:func:`write_features`).  Binary descriptors are stored packed, ``uint8`` (D / 8, n)
with D = 8 x the rows, or ``bool`` (D, n) as unpacked bits; the root attributes
``sasse_feature`` (name) and ``sasse_binary`` (0 / 1), when present, name the kind.
In memory a user's features are :class:`UserFeatures` per image: keypoints (n, 2)
float64 and descriptors (n, D), float32, or for a binary kind the bits unpacked to
{0, 1} float32 (as the built-in ORB: squared L2 between bit vectors is their Hamming
distance, so VLAD and the map builder treat them as the built-in binary kinds).

The kind of such features is a user row of the C++ local-feature table
(:class:`UserKind`: code >= 256, name, dim, binary), written to the model file's
``LKND`` section (:func:`feature_kinds_section`).  sasse cannot compute them: a query
to such a model gives features of the same kind (:func:`check_query_features`).
"""
from __future__ import annotations

import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sasse import _core
from sasse.features.local import LocalFeatures

__all__ = ["UserKind", "UserFeatures", "UserFeatureError", "read_features", "write_features", "user_features",
           "feature_kinds_section", "check_query_features", "train_with_features", "UserFeatureModel",
           "most_landmarks_within", "image_names", "UserLocalFeatures", "user_kind_of",
           "FEATURE_KINDS_TAG", "FIRST_USER_CODE"]

FEATURE_KINDS_TAG = b"LKND"
#: The first code of a user row (``kFirstUserFeatureCode``, sasse/local_features.hpp).
FIRST_USER_CODE = 256
_MAX_DIM = 1 << 16
_NAME = re.compile(r"^[a-z0-9_-]{1,64}$")


class UserFeatureError(ValueError):
    """User features that cannot be used: ``.source`` names the file or array,
    ``.image`` the image (or None)."""

    def __init__(self, source, message, image=None):
        where = f"{source}: {image}: " if image is not None else f"{source}: "
        super().__init__(where + message)
        self.source = str(source)
        self.image = image


@dataclass(frozen=True)
class UserKind:
    """A user's local-feature kind: a row of the file's ``LKND`` section."""

    name: str
    dim: int
    binary: bool
    code: int = FIRST_USER_CODE

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ValueError(f"feature name must be 1-64 characters of [a-z0-9_-], got {self.name!r}")
        builtin = {r["name"] for r in _core.local_features()}
        if self.name in builtin:
            raise ValueError(f"feature name {self.name!r} is a built-in kind; a user kind needs another name")
        if not (isinstance(self.dim, (int, np.integer)) and 1 <= self.dim <= _MAX_DIM):
            raise ValueError(f"feature dim must be an integer in [1, {_MAX_DIM}], got {self.dim!r}")
        if self.binary and self.dim % 8:
            raise ValueError(f"a binary feature's dim must be a multiple of 8 (bits of whole bytes), got {self.dim}")
        if not (FIRST_USER_CODE <= int(self.code) < 2 ** 32):
            raise ValueError(f"a user kind's code must be >= {FIRST_USER_CODE}, got {self.code}")

    @property
    def packed_bytes(self) -> int:
        """Bytes of one packed binary descriptor (dim / 8); 0 for a float kind."""
        return self.dim // 8 if self.binary else 0


@dataclass
class UserFeatures:
    """One image's features: keypoints (n, 2) float64 pixels, descriptors (n, D)
    float32 (binary: bits as 0 / 1), image_size (width, height) or None."""

    keypoints: np.ndarray
    descriptors: np.ndarray
    image_size: tuple | None = None
    scores: np.ndarray | None = None

    def __iter__(self):                 # (keypoints, descriptors), as the map builders take
        return iter((self.keypoints, self.descriptors))

    def __len__(self) -> int:
        return len(self.keypoints)


def _as_features(kp, desc, *, binary: bool, source, image=None, image_size=None, scores=None,
                 packed: bool = False) -> UserFeatures:
    kp = np.asarray(kp)
    desc = np.asarray(desc)
    if kp.ndim != 2 or kp.shape[1] != 2 or kp.dtype.kind not in "fiu":
        raise UserFeatureError(source, f"keypoints must be a real array of shape (n, 2), got shape {kp.shape} "
                                       f"dtype {kp.dtype}", image)
    if desc.ndim != 2 or desc.dtype.kind not in "fiub":
        raise UserFeatureError(source, f"descriptors must be a 2-D array (n, D), got shape {desc.shape}", image)
    if len(desc) != len(kp):
        raise UserFeatureError(source, f"keypoints and descriptors must have the same count n, got {len(kp)} "
                                       f"keypoints and {len(desc)} descriptors", image)
    if not np.isfinite(kp).all():
        raise UserFeatureError(source, "keypoints must be finite", image)
    if binary:
        if packed or desc.dtype == np.uint8 and not np.isin(desc, (0, 1)).all():
            if desc.dtype != np.uint8:
                raise UserFeatureError(source, f"packed binary descriptors must be uint8, got {desc.dtype}", image)
            desc = np.unpackbits(desc, axis=1)
        elif desc.dtype == np.bool_ or desc.dtype.kind in "iu":
            if not np.isin(desc, (0, 1)).all():
                raise UserFeatureError(source, "unpacked binary descriptors must hold only 0 and 1", image)
        elif not np.isin(desc, (0.0, 1.0)).all():
            raise UserFeatureError(source, f"binary descriptors must be uint8 packed bytes or 0 / 1 bits, got "
                                           f"{desc.dtype} values other than 0 and 1", image)
        if desc.shape[1] % 8:
            raise UserFeatureError(source, f"binary descriptors must have D a multiple of 8 bits, got D = "
                                           f"{desc.shape[1]}", image)
        desc = desc.astype(np.float32)
    else:
        if desc.dtype == np.bool_:
            raise UserFeatureError(source, "bool descriptors are binary: pass binary=True", image)
        desc = np.ascontiguousarray(desc, np.float32)
        if not np.isfinite(desc).all():
            raise UserFeatureError(source, "descriptors must be finite", image)
    if image_size is not None:
        image_size = tuple(int(v) for v in np.asarray(image_size).ravel())
        if len(image_size) != 2 or min(image_size) < 1:
            raise UserFeatureError(source, f"image_size must be (width, height) >= 1, got {image_size}", image)
    return UserFeatures(np.ascontiguousarray(kp, np.float64), np.ascontiguousarray(desc), image_size,
                        None if scores is None else np.asarray(scores, np.float32))


def user_features(keypoints, descriptors, *, name: str = "user", binary: bool | None = None, image_sizes=None,
                  source: str = "features"):
    """(:class:`UserKind`, list of :class:`UserFeatures`) from per-image arrays:
    ``keypoints[i]`` (n_i, 2) pixels, ``descriptors[i]`` (n_i, D): float, or binary as
    ``uint8`` packed bytes (D = 8 x the columns) or 0 / 1 bits (``bool`` or numbers).
    ``binary`` None: ``bool`` / ``uint8`` descriptors are binary, others float.  Every
    image must have the same D; :class:`UserFeatureError` names the image otherwise."""
    keypoints, descriptors = list(keypoints), list(descriptors)
    if len(keypoints) != len(descriptors):
        raise UserFeatureError(source, f"got keypoints of {len(keypoints)} images and descriptors of "
                                       f"{len(descriptors)}")
    if not keypoints:
        raise UserFeatureError(source, "no images")
    if binary is None:
        binary = np.asarray(descriptors[0]).dtype in (np.bool_, np.uint8)
    sizes = list(image_sizes) if image_sizes is not None else [None] * len(keypoints)
    feats = [_as_features(k, d, binary=bool(binary), source=source, image=i, image_size=s,
                          packed=np.asarray(d).dtype == np.uint8)
             for i, (k, d, s) in enumerate(zip(keypoints, descriptors, sizes))]
    dims = {f.descriptors.shape[1] for f in feats}
    if len(dims) > 1:
        raise UserFeatureError(source, f"every image must have the same descriptor dimension D, got {sorted(dims)}")
    return UserKind(name, dims.pop(), bool(binary)), feats


def _h5py():
    try:
        import h5py
    except ImportError:
        raise ImportError("reading features.h5 needs h5py: pip install 'sasse[hloc]'") from None
    return h5py


def read_features(path, names, *, name: str | None = None, binary: bool | None = None):
    """(:class:`UserKind`, list of :class:`UserFeatures`) of the images ``names`` (the
    group names: paths relative to the image folder, as hloc writes them) from an
    hloc ``features.h5``.  The kind's name is ``name``, else the file's
    ``sasse_feature`` attribute, else the file's stem (``user-`` before a built-in name:
    ``orb.h5`` gives ``user-orb``); ``binary`` None: the file's
    ``sasse_binary`` attribute, else ``bool`` / ``uint8`` descriptors are binary.
    :class:`UserFeatureError` names the file and the image: a missing image, a group
    without ``keypoints`` / ``descriptors``, counts that disagree, dimensions that differ."""
    h5py = _h5py()
    path = Path(os.fspath(path))
    if not path.is_file():
        raise UserFeatureError(path, "no such features file" if not path.exists() else "not a regular file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise UserFeatureError(path, f"not an HDF5 features file ({e})") from None
    with f:
        attr_name = f.attrs.get("sasse_feature")
        if isinstance(attr_name, bytes):
            attr_name = attr_name.decode()
        if binary is None and "sasse_binary" in f.attrs:
            binary = bool(int(f.attrs["sasse_binary"]))
        feats = []
        for image in names:
            key = Path(image).as_posix()
            if key not in f or not isinstance(f[key], h5py.Group):
                raise UserFeatureError(path, f"no group for image {key!r} (the file holds {_count_groups(f)} images)")
            g = f[key]
            for ds in ("keypoints", "descriptors"):
                if ds not in g:
                    raise UserFeatureError(path, f"group has no '{ds}' dataset", key)
            kp = g["keypoints"][()]
            dt = g["descriptors"][()]
            if dt.ndim != 2:
                raise UserFeatureError(path, f"descriptors must be stored (D, n), got shape {dt.shape}", key)
            is_bin = binary if binary is not None else dt.dtype in (np.bool_, np.uint8)
            size = g["image_size"][()] if "image_size" in g else None
            scores = g["scores"][()] if "scores" in g else None
            feats.append(_as_features(kp, dt.T, binary=bool(is_bin), source=path, image=key, image_size=size,
                                      scores=scores, packed=dt.dtype == np.uint8 and bool(is_bin)))
    if not feats:
        raise UserFeatureError(path, "no images asked for")
    dims = {ft.descriptors.shape[1] for ft in feats}
    if len(dims) > 1:
        raise UserFeatureError(path, f"every image must have the same descriptor dimension D, got {sorted(dims)}")
    kind_name = name or attr_name
    if not kind_name:                   # from the file's stem, never a built-in kind's name
        kind_name = re.sub(r"[^a-z0-9_-]", "-", path.stem.lower())[:59] or "user"
        if kind_name in {r["name"] for r in _core.local_features()}:
            kind_name = "user-" + kind_name
    return UserKind(kind_name, dims.pop(), bool(binary if binary is not None else is_bin)), feats


def _count_groups(f) -> int:
    n = 0

    def visit(_, obj):
        nonlocal n
        if "keypoints" in getattr(obj, "keys", lambda: ())():
            n += 1
    f.visititems(visit)
    return n


def write_features(path, features: dict, kind: UserKind | None = None) -> Path:
    """Write (or add to) an hloc ``features.h5``: ``features`` maps image names to
    :class:`UserFeatures` (or ``(keypoints, descriptors)`` pairs); binary descriptors
    (0 / 1 bits) are written packed, ``uint8`` (D / 8, n).  An image already in the file
    is replaced; the others are kept."""
    h5py = _h5py()
    path = Path(os.fspath(path))
    with h5py.File(path, "a") as f:
        if kind is not None:
            f.attrs["sasse_feature"] = kind.name
            f.attrs["sasse_binary"] = int(kind.binary)
        for image, ft in features.items():
            if not isinstance(ft, UserFeatures):
                ft = _as_features(*ft, binary=bool(kind and kind.binary), source=path, image=image)
            key = Path(image).as_posix()
            if key in f:
                del f[key]
            g = f.create_group(key)
            g.create_dataset("keypoints", data=ft.keypoints.astype(np.float32))
            d = ft.descriptors
            if kind is not None and kind.binary:
                d = np.packbits(d.astype(np.uint8), axis=1)
            g.create_dataset("descriptors", data=np.ascontiguousarray(d.T))
            if ft.scores is not None:
                g.create_dataset("scores", data=ft.scores.astype(np.float32))
            if ft.image_size is not None:
                g.create_dataset("image_size", data=np.asarray(ft.image_size, np.int64))
    return path


def feature_kinds_section(kinds) -> tuple:
    """``(b"LKND", body, 0)`` of user rows (docs/model-format.md, "A user's own
    feature"): u32 version 1, u32 count, per row u32 code, dim, flags (bit 0 binary),
    name length, then the name zero-padded to a multiple of 4."""
    kinds = list(kinds)
    body = struct.pack("<II", 1, len(kinds))
    for k in kinds:
        nb = k.name.encode()
        body += struct.pack("<IIII", int(k.code), int(k.dim), int(k.binary), len(nb)) + nb + b"\0" * (-len(nb) % 4)
    return FEATURE_KINDS_TAG, body, 0


def user_kind_of(row) -> UserKind:
    """The :class:`UserKind` of a row of ``_core.local_features(model)``."""
    return UserKind(row["name"], int(row["dim"]), bool(row["binary"]), int(row["code"]))


class UserLocalFeatures(LocalFeatures):
    """The local features of a model built on a user's kind, where the query path
    expects an extractor (``ImageDescriptor.local``, ``query_extractor``): it has the
    kind's name, D and binary flag, and refuses to extract, since sasse cannot compute
    a user's features (:func:`check_query_features`)."""

    def __init__(self, kind: UserKind, max_features: int = 1000):       # no OpenCV detector
        self.user_kind = kind
        self.kind = kind.name
        self.max_features = int(max_features)
        self.orb_levels = 8
        self.octaves = None
        self.downscale = 1
        self._detector = None

    @property
    def dim(self) -> int:
        return self.user_kind.dim

    @property
    def binary(self) -> bool:
        return self.user_kind.binary

    def params(self) -> dict:
        k = self.user_kind
        return {"user_kind": k.name, "code": k.code, "dim": k.dim, "binary": k.binary,
                "max_features": self.max_features}

    def __repr__(self):
        return f"UserLocalFeatures({self.user_kind!r})"

    def prepare(self, gray):
        check_query_features(self.user_kind, gray)

    def detect(self, gray):
        check_query_features(self.user_kind, gray)

    def compute_compact(self, image):
        check_query_features(self.user_kind, image)

    def compute(self, image):
        check_query_features(self.user_kind, image)

    def keypoints_and_descriptors(self, image):
        check_query_features(self.user_kind, image)


def check_query_features(stored_kind, features) -> None:
    """Refuse a query the map cannot match.  ``stored_kind``: the model's
    :class:`UserKind` (or a dict row of ``_core.local_features(model)``);
    ``features``: an image (path or array: refused, sasse cannot compute a user's
    features), or an object with ``descriptors`` (n, D) and optionally ``kind`` /
    ``name`` (another kind is refused) -- :class:`UserFeatures`, ``sasse.Features``.
    Raises :class:`UserFeatureError` in one line naming both kinds / dimensions."""
    if isinstance(stored_kind, dict):
        stored_kind = UserKind(stored_kind["name"], int(stored_kind["dim"]), bool(stored_kind["binary"]),
                               int(stored_kind["code"]))
    src = "query"
    if isinstance(features, (str, bytes, Path, os.PathLike)) or (
            isinstance(features, np.ndarray) and features.dtype.kind in "iu" and features.ndim in (2, 3)):
        raise UserFeatureError(src, f"this model's local features are the user's own kind {stored_kind.name!r} "
                                    f"(D = {stored_kind.dim}{', binary' if stored_kind.binary else ''}), which "
                                    f"sasse cannot compute from an image; give sasse.Features(keypoints, "
                                    f"descriptors, image_size) of that kind")
    desc = getattr(features, "descriptors", None)
    if desc is None:
        raise UserFeatureError(src, f"expected features (keypoints, descriptors) of kind {stored_kind.name!r}, got "
                                    f"{type(features).__name__}")
    qkind = getattr(features, "kind", None) or getattr(features, "name", None)
    if isinstance(qkind, UserKind):
        qkind = qkind.name
    if isinstance(qkind, str) and qkind != stored_kind.name:
        raise UserFeatureError(src, f"features of kind {qkind!r}, expected the model's {stored_kind.name!r}")
    desc = np.asarray(desc)
    D = desc.shape[1] if desc.ndim == 2 else None
    if stored_kind.binary and desc.dtype == np.uint8 and D is not None and not np.isin(desc, (0, 1)).all():
        D *= 8                                               # packed bytes
    if D != stored_kind.dim:
        raise UserFeatureError(src, f"descriptors must have D = {stored_kind.dim} "
                                    f"({stored_kind.name}{', bits' if stored_kind.binary else ''}), got shape "
                                    f"{desc.shape}")


def image_names(dataset) -> list:
    """The hloc group names of a dataset's images: paths relative to its root."""
    return [Path(p).resolve().relative_to(Path(dataset.root).resolve()).as_posix() for p in dataset.image_paths]


@dataclass
class UserFeatureModel:
    """What :func:`train_with_features` built: the fitted SASSE, the VLAD on the user's
    features, the landmark map, the kind and the file's size on disk."""

    estimator: object
    vlad: object
    landmarks: object
    kind: UserKind
    path: Path
    file_bytes: int


def _save_user_model(est, vlad, kind, lm, path, dataset_name=None) -> int:
    from sasse import model_io

    sections = [(vlad.tag, vlad.to_section(kind.code, 1000, 8), 0)] + lm.sections()
    model_io.save(est, path, descriptor="vlad", extra_sections=sections, dataset=dataset_name,
                  metadata={"descriptor": {"kind": "vlad", "local": kind.name, "n_clusters": vlad.n_clusters,
                                           "dim": int(vlad.dim)}})
    return Path(path).stat().st_size


def most_landmarks_within(budget: int, build, save, lo: int, hi: int) -> tuple:
    """(map, bytes) of the most landmarks n in [lo, hi] whose file fits ``budget`` bytes
    on disk: ``build(n)`` -> map, ``save(map)`` -> the file's size (the file is left as
    the last call wrote it: save the returned map again).  A bisection on n."""
    best = None
    while lo <= hi:
        mid = (lo + hi) // 2
        lm = build(mid)
        size = save(lm)
        if size <= budget:
            best, lo = (lm, size), mid + 1
        else:
            hi = mid - 1
    if best is None:
        raise ValueError(f"no landmark map fits {budget:,} bytes on disk with the rest of the file")
    save(best[0])
    return best


#: SASSE's configuration of a model on user features unless told otherwise: the small
#: one that leaves most of a 256 kB file to the landmark map (the refine study's "in all").
USER_SASSE = dict(encoding="thermometer", precision=32, r=5, n_clusters=1, decoder="sign")


def train_with_features(train, features, out, *, landmarks: str = "auto", budget: int | None = None,
                        n_landmarks: int = 2000, sasse_params: dict | None = None, n_clusters: int = 8,
                        name: str | None = None, binary: bool | None = None, seed: int = 0,
                        log=print) -> UserFeatureModel:
    """A model file from the user's own local features of a dataset's training frames.

    ``features``: an hloc ``features.h5`` (groups named by :func:`image_names`) or a
    list of :class:`UserFeatures` per training frame (with the kind as ``name`` /
    ``binary``, :func:`user_features`).  The VLAD (``n_clusters`` codewords) is fitted
    on those descriptors (binary ones as 0 / 1 floats), SASSE (``sasse_params``, default
    :data:`USER_SASSE`) on its
    encodings, and the landmark map (``landmarks``: a source of
    :func:`sasse.landmarks.build.dataset_sources`) keeps ``n_landmarks`` landmarks, or
    with ``budget`` the most whose whole file fits that many bytes on disk.  Binary
    descriptors are stored as raw bits, real-valued ones through PQ 16 x 6.  The file
    records the kind as a user row (``LKND``)."""
    from sasse.estimator import SASSE
    from sasse.features.vlad import VLAD
    from sasse.landmarks.build import dataset_sources, landmark_pool, map_from_pool

    if landmarks == "none":
        raise ValueError("a model of the user's own features needs its landmark map: --landmarks auto, depth, "
                         "sfm or triangulate")
    if isinstance(features, (str, bytes, Path, os.PathLike)):
        kind, feats = read_features(features, image_names(train), name=name, binary=binary)
    else:
        feats = list(features)
        if len(feats) != len(train):
            raise UserFeatureError("features", f"got features of {len(feats)} images for {len(train)} training frames")
        kind, feats = user_features([f.keypoints for f in feats], [f.descriptors for f in feats],
                                    name=name or "user", binary=binary)
    source, inputs = dataset_sources(train, landmarks)
    descs = [f.descriptors for f in feats]
    vlad = VLAD(n_clusters=n_clusters, random_state=seed).fit(descs)
    est = SASSE(**(USER_SASSE if sasse_params is None else sasse_params), random_state=seed).fit(
        vlad.transform(descs), train.poses)
    pool = landmark_pool([tuple(f) for f in feats], train.poses, train.sequences, train.intrinsics, source=source,
                         **inputs)

    def build(n):
        return map_from_pool(pool, len(train), train.intrinsics, n_landmarks=n, feature=kind, seed=seed)[0]

    out = Path(out)
    if budget is None:
        lm = build(n_landmarks)
        size = _save_user_model(est, vlad, kind, lm, out, train.name)
    else:
        try:
            lm, size = most_landmarks_within(budget, build, lambda m: _save_user_model(est, vlad, kind, m, out,
                                                                                       train.name),
                                             1 if kind.binary else 64, len(pool[0]))
        except ValueError:
            out.unlink(missing_ok=True)
            raise
    log(f"landmarks ({source}, {kind.name}{' bits' if kind.binary else ''}): {len(lm)} of {len(pool[0])} after "
        f"dedupe; {out}: {size:,} bytes on disk")
    return UserFeatureModel(est, vlad, lm, kind, out, size)
