"""The landmark map and its optional model-file sections (docs/model-format.md,
"Landmark map"): the writer.  The reader is C++ (the section table's parsers, run by
``Model.load``; :meth:`LandmarkMapData.from_model` builds this object from
``sasse._core.landmark_sections``).

Three sections, all flags 0 (a reader that does not know them skips them, so older
readers still load the SASSE part):

* ``CAMK`` (version 2, ``20 + 8 p`` bytes): ``<IIIII`` version (2), COLMAP model id,
  width, height (pixels), p, then the model's ``p`` parameters ``<d`` in COLMAP's order:
  the whole mapping camera, validated by the C++ camera table.  Version 1 (40 bytes,
  ``<IIdddd`` width, height, fx, fy, cx, cy) still reads, as PINHOLE.
* ``LMPQ``: ``<IIII`` version (1), m, ks, dsub, then the codebook ``m * ks * dsub``
  little-endian float16, sub-space-major (``centroid[j, c, :]``).
* ``LMKS``: ``<IIIII`` version (2), n, m, feature (a code of the C++ local-feature table;
  version 1 wrote 1 for the map's RootSIFT, read as ``rootsift-map``), max_features;
  ``<ddd`` the scene centre (metres); ``n * 3`` float16 positions relative to the centre;
  ``n * m`` uint8 codes (row-major).

A map of a **binary** kind (a built-in binary row or a user's, ``LKND``) stores each
landmark's raw bits instead: m = D / 8 bytes per landmark (numpy.packbits order) in
the codes, and no ``LMPQ`` section; it is matched by Hamming 2-NN.  A map of a user's
kind (:class:`sasse.features.hloc.UserKind`) writes its ``LKND`` row first.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from sasse import _core

__all__ = ["LandmarkMapData", "camera_dict", "CAMERA_TAG", "LANDMARKS_TAG", "CODEBOOK_TAG", "MAP_FEATURES"]

CAMERA_TAG, LANDMARKS_TAG, CODEBOOK_TAG = b"CAMK", b"LMKS", b"LMPQ"
#: The kinds of the C++ local-feature table that this package extracts for a map
#: (sasse.landmarks.build.rootsift), name -> code.  The C++ reader accepts any real-valued row.
MAP_FEATURES = {row["name"]: row["code"] for row in _core.local_features()
                if row["name"] in ("rootsift-map", "rootsift-map-clahe")}
#: CAMK version 2: the 20-byte head, then p float64 parameters.  ``_CAM`` is the whole
#: body of a pinhole camera (p = 4, 52 bytes), what ``budget.map_bytes`` counts.
_CAM_HEAD = struct.Struct("<IIIII")
_CAM = struct.Struct("<IIIII4d")
_CAM_VERSION = 2
_PQ = struct.Struct("<IIII")
_LM = struct.Struct("<IIIIIddd")
_PQ_VERSION = 1
_LM_VERSION = 2


@dataclass
class LandmarkMapData:
    """A landmark map as stored: float16 positions relative to ``centre``, PQ codes and
    the float16 codebook, the camera and the local-feature settings."""

    centre: np.ndarray          # (3,) float64, metres
    positions16: np.ndarray     # (n, 3) float16, metres relative to centre
    codes: np.ndarray           # (n, m) uint8
    codebook: np.ndarray        # (m, ks, dsub) float16
    intrinsics: dict            # model, width, height, params, fx, fy, cx, cy (camera_intrinsics)
    feature: str = "rootsift-map"
    max_features: int = 1000
    #: A user's kind (sasse.features.hloc.UserKind) when ``feature`` names one; its row
    #: is written to the file's LKND section.
    user_kind: object = None

    @classmethod
    def from_arrays(cls, positions, codes, codebook, intrinsics, *, feature="rootsift-map", max_features=1000):
        """``feature``: a name of :data:`MAP_FEATURES` or a user's kind
        (:class:`sasse.features.hloc.UserKind`); a binary user kind takes ``codebook``
        None and ``codes`` (n, D / 8) of packed bits.  ``intrinsics``: the mapping
        camera, a ``sasse._core.camera.Camera``, its string ``"MODEL W H PARAMS..."`` or
        an intrinsics dict (:func:`sasse.datasets.camera.camera_of`); ValueError when it
        does not validate."""
        from sasse.features.hloc import UserKind

        positions = np.asarray(positions, float)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise ValueError(f"positions must have shape (n, 3), got {positions.shape}")
        lo, hi = positions.min(0), positions.max(0)
        centre = (lo + hi) / 2 if len(positions) else np.zeros(3)
        user = feature if isinstance(feature, UserKind) else None
        if user is None and feature not in MAP_FEATURES:
            raise ValueError(f"feature must be one of {tuple(MAP_FEATURES)} or a UserKind, got {feature!r}")
        codes = np.asarray(codes, np.uint8)
        if user is not None and user.binary:
            if codebook is not None:
                raise ValueError(f"a binary kind ({user.name}) stores raw bits: codebook must be None")
            if codes.ndim != 2 or codes.shape[1] != user.packed_bytes:
                raise ValueError(f"codes of binary kind {user.name} must have shape (n, {user.packed_bytes}) "
                                 f"(D = {user.dim} bits packed), got {codes.shape}")
        elif codebook is None:
            raise ValueError("a real-valued kind needs its PQ codebook (m, ks, dsub)")
        return cls(centre, (positions - centre).astype(np.float16), codes,
                   None if codebook is None else np.asarray(codebook, np.float16), camera_dict(intrinsics),
                   user.name if user else feature, int(max_features), user)

    @property
    def binary(self) -> bool:
        """True for raw bits (Hamming matching, no PQ codebook)."""
        return self.codebook is None

    @property
    def feature_code(self) -> int:
        return int(self.user_kind.code) if self.user_kind is not None else MAP_FEATURES[self.feature]

    @property
    def positions(self) -> np.ndarray:
        """(n, 3) float64 world positions as stored (float16 rounding included)."""
        return self.positions16.astype(np.float64) + self.centre

    @property
    def camera(self) -> "_core.camera.Camera":
        """The whole mapping camera (model, size, distortion), validated."""
        from sasse.datasets.camera import camera_of

        return camera_of(self.intrinsics, "landmark map camera")

    @property
    def K(self) -> np.ndarray:
        """(3, 3) the camera's pinhole part (the matcher's K)."""
        i = self.intrinsics
        return np.array([[i["fx"], 0, i["cx"]], [0, i["fy"], i["cy"]], [0, 0, 1.0]])

    def __len__(self) -> int:
        return len(self.codes)

    def core(self) -> "_core.landmarks.LandmarkMap":
        """The C++ map (float32 positions, float32 codebook decoded from float16)."""
        if self.binary:
            return _core.landmarks.LandmarkMap.binary(self.positions.astype(np.float32), self.codes)
        cb = _core.landmarks.PqCodebook(self.codebook.astype(np.float32))
        return _core.landmarks.LandmarkMap(self.positions.astype(np.float32), self.codes, cb)

    # --------------------------------------------------------------- sections
    def sections(self) -> list:
        """``(tag, body, flags)`` triples for ``model_io.save(extra_sections=...)``."""
        # Packed as given: the C++ reader validates it (check(), and every save's read-back).
        i = self.intrinsics
        params = [float(v) for v in i["params"]]
        w, h = int(i["width"]), int(i["height"])
        if not (0 <= w < 2 ** 32 and 0 <= h < 2 ** 32):
            raise ValueError(f"landmark map camera: width and height must be pixels in [1, 2^20), got {w} x {h}")
        cam = _CAM_HEAD.pack(_CAM_VERSION, int(_core.camera.camera_model(i["model"])["id"]), w, h, len(params)) \
            + struct.pack(f"<{len(params)}d", *params)
        n, m = self.codes.shape
        lm = (_LM.pack(_LM_VERSION, n, m, self.feature_code, self.max_features, *map(float, self.centre))
              + np.ascontiguousarray(self.positions16, "<f2").tobytes()
              + np.ascontiguousarray(self.codes, np.uint8).tobytes())
        out = []
        if self.user_kind is not None:
            from sasse.features.hloc import feature_kinds_section

            out.append(feature_kinds_section([self.user_kind]))
        out.append((CAMERA_TAG, cam, 0))
        if not self.binary:
            mq, ks, dsub = self.codebook.shape
            out.append((CODEBOOK_TAG, _PQ.pack(_PQ_VERSION, mq, ks, dsub)
                        + np.ascontiguousarray(self.codebook, "<f2").tobytes(), 0))
        return out + [(LANDMARKS_TAG, lm, 0)]

    def storage_bytes(self) -> dict:
        """Bytes of the section bodies (without the 16-byte section headers)."""
        s = {t.decode(): len(b) for t, b, _ in self.sections()}
        s["total"] = sum(s.values())
        return s

    def check(self) -> None:
        """Validate the sections this map writes through the C++ reader (the rules a load
        applies); raises :class:`sasse.FormatError` naming the section, field and offset."""
        _core.validate_sections({t.decode(): b for t, b, _ in self.sections()}, source="landmark map")

    @classmethod
    def from_model(cls, model) -> "LandmarkMapData | None":
        """The map of a loaded model (``sasse._core.Model``), None without an LMKS section;
        parsed by the C++ reader (``_core.landmark_sections``)."""
        d = _core.landmark_sections(model)
        if d is None:
            return None
        names = {code: name for name, code in MAP_FEATURES.items()}
        user = None
        if d["feature"] not in names:
            row = next((r for r in _core.local_features(model) if r["code"] == d["feature"] and r["user"]), None)
            if row is None:
                raise ValueError(f"landmark map: feature kind {d['feature']} has no extractor here")
            from sasse.features.hloc import UserKind

            user = UserKind(row["name"], int(row["dim"]), bool(row["binary"]), int(row["code"]))
        return cls(np.array(d["centre"], float), d["positions16"], d["codes"], d["codebook"],
                   camera_dict(d["camera"]), user.name if user else names[d["feature"]], int(d["max_features"]), user)


def camera_dict(camera) -> dict:
    """The intrinsics dict (:func:`sasse.datasets.camera.camera_intrinsics`: model, width,
    height, params, fx fy cx cy) of a Camera, a camera string (ValueError naming the field
    when the camera table refuses it) or an intrinsics dict (a dict without ``model`` is
    the PINHOLE camera of its fx fy cx cy; its values are checked where the sections are,
    by the C++ reader: :meth:`LandmarkMapData.check`)."""
    from sasse.datasets.camera import camera_intrinsics

    if isinstance(camera, str):
        try:
            camera = _core.camera.Camera.parse(camera)
        except _core.camera.CameraError as e:
            raise ValueError(f"landmark map camera: {e}") from None
    elif isinstance(camera, dict):
        d = dict(camera)
        need = ("width", "height") + (("params",) if "model" in d else ("fx", "fy", "cx", "cy"))
        if any(k not in d for k in need):
            raise ValueError(f"landmark map camera: an intrinsics dict needs {', '.join(need)}, got keys {sorted(d)}")
        if "model" not in d:
            d.update(model="PINHOLE", params=[d[k] for k in ("fx", "fy", "cx", "cy")])
        return d
    elif not isinstance(camera, _core.camera.Camera):
        raise TypeError(f"the landmark map camera must be a Camera, a camera string or an intrinsics dict, "
                        f"got {type(camera).__name__}")
    return camera_intrinsics(camera)
