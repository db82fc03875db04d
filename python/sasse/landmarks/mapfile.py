"""The landmark map and its optional model-file sections (docs/model-format.md,
"Landmark map").

Three sections, all flags 0 (a reader that does not know them skips them, so older
readers still load the SASSE part):

* ``CAMK`` (40 bytes): ``<IIdddd`` width, height (pixels), fx, fy, cx, cy.
* ``LMPQ``: ``<IIII`` version (1), m, ks, dsub, then the codebook ``m * ks * dsub``
  little-endian float16, sub-space-major (``centroid[j, c, :]``).
* ``LMKS``: ``<IIIII`` version (1), n, m, feature kind (1 = RootSIFT), max_features;
  ``<ddd`` the scene centre (metres); ``n * 3`` float16 positions relative to the centre;
  ``n * m`` uint8 codes (row-major).

Each length is checked before anything is read; a bad section is a
:class:`LandmarkSectionError` (a ValueError) naming the tag, the byte offset in the
section body, what was expected and what was found.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from sasse import _core

__all__ = ["LandmarkMapData", "LandmarkSectionError", "CAMERA_TAG", "LANDMARKS_TAG", "CODEBOOK_TAG",
           "FEATURE_KINDS"]

CAMERA_TAG, LANDMARKS_TAG, CODEBOOK_TAG = b"CAMK", b"LMKS", b"LMPQ"
FEATURE_KINDS = {"rootsift": 1}
_CAM = struct.Struct("<IIdddd")
_PQ = struct.Struct("<IIII")
_LM = struct.Struct("<IIIIIddd")
_VERSION = 1


class LandmarkSectionError(ValueError):
    """A malformed landmark-map section: ``tag``, byte ``offset`` in its body,
    ``expected`` and ``found``."""

    def __init__(self, tag: bytes, offset: int, expected: str, found: str):
        self.tag, self.offset, self.expected, self.found = tag, offset, expected, found
        super().__init__(f"{tag.decode()} section, byte {offset}: expected {expected}, found {found}")


@dataclass
class LandmarkMapData:
    """A landmark map as stored: float16 positions relative to ``centre``, PQ codes and
    the float16 codebook, the camera and the local-feature settings."""

    centre: np.ndarray          # (3,) float64, metres
    positions16: np.ndarray     # (n, 3) float16, metres relative to centre
    codes: np.ndarray           # (n, m) uint8
    codebook: np.ndarray        # (m, ks, dsub) float16
    intrinsics: dict            # fx, fy, cx, cy, width, height
    feature: str = "rootsift"
    max_features: int = 1000

    @classmethod
    def from_arrays(cls, positions, codes, codebook, intrinsics, *, feature="rootsift", max_features=1000):
        positions = np.asarray(positions, float)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise ValueError(f"positions must have shape (n, 3), got {positions.shape}")
        lo, hi = positions.min(0), positions.max(0)
        centre = (lo + hi) / 2 if len(positions) else np.zeros(3)
        if feature not in FEATURE_KINDS:
            raise ValueError(f"feature must be one of {tuple(FEATURE_KINDS)}, got {feature!r}")
        return cls(centre, (positions - centre).astype(np.float16), np.asarray(codes, np.uint8),
                   np.asarray(codebook, np.float16), dict(intrinsics), feature, int(max_features))

    @property
    def positions(self) -> np.ndarray:
        """(n, 3) float64 world positions as stored (float16 rounding included)."""
        return self.positions16.astype(np.float64) + self.centre

    @property
    def K(self) -> np.ndarray:
        i = self.intrinsics
        return np.array([[i["fx"], 0, i["cx"]], [0, i["fy"], i["cy"]], [0, 0, 1.0]])

    def __len__(self) -> int:
        return len(self.codes)

    def core(self) -> "_core.landmarks.LandmarkMap":
        """The C++ map (float32 positions, float32 codebook decoded from float16)."""
        cb = _core.landmarks.PqCodebook(self.codebook.astype(np.float32))
        return _core.landmarks.LandmarkMap(self.positions.astype(np.float32), self.codes, cb)

    # --------------------------------------------------------------- sections
    def sections(self) -> list:
        """``(tag, body, flags)`` triples for ``model_io.save(extra_sections=...)``."""
        i = self.intrinsics
        cam = _CAM.pack(int(i["width"]), int(i["height"]), float(i["fx"]), float(i["fy"]),
                        float(i["cx"]), float(i["cy"]))
        m, ks, dsub = self.codebook.shape
        pq = _PQ.pack(_VERSION, m, ks, dsub) + np.ascontiguousarray(self.codebook, "<f2").tobytes()
        n = len(self.codes)
        lm = (_LM.pack(_VERSION, n, m, FEATURE_KINDS[self.feature], self.max_features, *map(float, self.centre))
              + np.ascontiguousarray(self.positions16, "<f2").tobytes()
              + np.ascontiguousarray(self.codes, np.uint8).tobytes())
        return [(CAMERA_TAG, cam, 0), (CODEBOOK_TAG, pq, 0), (LANDMARKS_TAG, lm, 0)]

    def storage_bytes(self) -> dict:
        """Bytes of the three section bodies (without the 16-byte section headers)."""
        s = {t.decode(): len(b) for t, b, _ in self.sections()}
        s["total"] = sum(s.values())
        return s

    @classmethod
    def from_sections(cls, sections: dict) -> "LandmarkMapData | None":
        """The map of a model's extra sections (tag -> body), None without an LMKS section.
        Tags may be bytes or str (``sasse._core.Model.extra_sections`` uses str).
        Raises LandmarkSectionError on a malformed or missing companion section."""
        sections = {(t.encode() if isinstance(t, str) else bytes(t)): b for t, b in sections.items()}
        if LANDMARKS_TAG not in sections:
            return None
        for tag in (CAMERA_TAG, CODEBOOK_TAG):
            if tag not in sections:
                raise LandmarkSectionError(tag, 0, "a section (LMKS needs CAMK and LMPQ)", "none")
        cam = bytes(sections[CAMERA_TAG])
        if len(cam) != _CAM.size:
            raise LandmarkSectionError(CAMERA_TAG, 0, f"{_CAM.size} bytes", f"{len(cam)}")
        w, h, fx, fy, cx, cy = _CAM.unpack(cam)
        if not (w > 0 and h > 0 and fx > 0 and fy > 0 and np.isfinite([cx, cy]).all()):
            raise LandmarkSectionError(CAMERA_TAG, 0, "width, height, fx, fy > 0 and finite cx, cy",
                                       f"{w}, {h}, {fx}, {fy}, {cx}, {cy}")
        pq = bytes(sections[CODEBOOK_TAG])
        if len(pq) < _PQ.size:
            raise LandmarkSectionError(CODEBOOK_TAG, 0, f">= {_PQ.size} bytes", f"{len(pq)}")
        ver, m, ks, dsub = _PQ.unpack_from(pq)
        if ver != _VERSION:
            raise LandmarkSectionError(CODEBOOK_TAG, 0, f"version {_VERSION}", f"{ver}")
        if not (1 <= m <= 4096 and 1 <= ks <= 256 and 1 <= dsub <= 4096):
            raise LandmarkSectionError(CODEBOOK_TAG, 4, "m, dsub in [1, 4096] and ks in [1, 256]",
                                       f"m={m}, ks={ks}, dsub={dsub}")
        need = _PQ.size + 2 * m * ks * dsub
        if len(pq) != need:
            raise LandmarkSectionError(CODEBOOK_TAG, _PQ.size, f"{need} bytes in all", f"{len(pq)}")
        codebook = np.frombuffer(pq, "<f2", offset=_PQ.size).reshape(m, ks, dsub).astype(np.float16)
        if not np.isfinite(codebook).all():
            raise LandmarkSectionError(CODEBOOK_TAG, _PQ.size, "finite float16 centroids", "NaN or Inf")
        lm = bytes(sections[LANDMARKS_TAG])
        if len(lm) < _LM.size:
            raise LandmarkSectionError(LANDMARKS_TAG, 0, f">= {_LM.size} bytes", f"{len(lm)}")
        ver, n, m2, kind, max_features, *centre = _LM.unpack_from(lm)
        if ver != _VERSION:
            raise LandmarkSectionError(LANDMARKS_TAG, 0, f"version {_VERSION}", f"{ver}")
        if m2 != m:
            raise LandmarkSectionError(LANDMARKS_TAG, 8, f"m = {m} (the LMPQ codebook's)", f"{m2}")
        names = {v: k for k, v in FEATURE_KINDS.items()}
        if kind not in names:
            raise LandmarkSectionError(LANDMARKS_TAG, 12, f"feature kind in {sorted(names)}", f"{kind}")
        need = _LM.size + 6 * n + m * n
        if len(lm) != need:
            raise LandmarkSectionError(LANDMARKS_TAG, _LM.size, f"{need} bytes in all for n = {n}", f"{len(lm)}")
        pos = np.frombuffer(lm, "<f2", count=3 * n, offset=_LM.size).reshape(n, 3).astype(np.float16)
        codes = np.frombuffer(lm, np.uint8, offset=_LM.size + 6 * n).reshape(n, m).copy()
        if not (np.isfinite(centre).all() and np.isfinite(pos).all()):
            raise LandmarkSectionError(LANDMARKS_TAG, 20, "finite centre and positions", "NaN or Inf")
        if n and codes.max() >= ks:
            bad = int(np.argmax(codes.ravel() >= ks))
            raise LandmarkSectionError(LANDMARKS_TAG, _LM.size + 6 * n + bad, f"a code < ks = {ks}",
                                       f"{int(codes.ravel()[bad])}")
        return cls(np.array(centre, float), pos, codes, codebook,
                   {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": w, "height": h},
                   names[kind], int(max_features))
