"""An independent reader of the ``.sasse`` model file, for the mutation campaign.

Written from docs/model-format.md (format 1.2: the local-feature kind table, ``LKND``,
``LMKS`` version 2, reserved bytes by minor, ``STAT``, ``LMPL``) with ``struct``, ``zlib``, ``json``
and numpy only: it imports nothing from ``sasse``; every constant below is re-derived
from the doc.  :func:`parse` returns what a file holds or raises :class:`Refused` with
the rule that broke, the byte offset (in the file) and the reason.

One rule goes beyond the doc's explicit rules (``LMPQ.dim``: m dsub is the map
feature's dimension, which the doc implies with "descriptor d = m·dsub"); the campaign
lists the files it refuses that the library accepts (campaign.KNOWN_LAX).
"""
from __future__ import annotations

import json
import math
import struct
import zlib

import numpy as np

MAGIC = b"SASS"
HEADER_BYTES = 64
MAX_FILE_BYTES = 1 << 30
MAX_DIM = 1 << 20
MAX_PARTS = 1 << 16
#: The newest minor version this reader knows; reserved bytes are zero up to it.
KNOWN_MINOR = 2
REQUIRED = 1

#: encoding byte -> (name, allowed bits, label columns per component as a function of b)
ENCODINGS = {0: ("ieee", {16, 32, 64}), 1: ("gray", set(range(1, 33))), 2: ("continuous", {0}),
             3: ("thermometer", set(range(1, 65)))}
#: rotation byte -> (name, rotation components)
ROTATIONS = {0: ("quaternion", 4), 1: ("hemisphere", 4), 2: ("matrix", 9)}
STORAGE = {0: ("float16", "<f2", 2), 1: ("float32", "<f4", 4)}
DESCRIPTOR_KINDS = {0: "external", 1: "vlad", 2: "fisher"}
DECODERS = {0: "sign", 1: "range"}
CORE_TAGS = (b"ROUT", b"PART", b"META")
#: The optional sections the doc defines: a reader that knows a tag reads it whatever
#: its required flag says (the flag binds a reader that does not know the tag).
KNOWN_TAGS = (b"VLAD", b"FISH", b"LOCF", b"LKND", b"CAMK", b"LMPQ", b"LMKS", b"STAT", b"LMPL")

#: The built-in rows of the local-feature kind table: code -> (name, D once unpacked, binary)
LOCAL_KINDS = {0: ("sift", 128, False), 1: ("rootsift", 128, False), 2: ("orb", 256, True),
               3: ("akaze", 488, True), 4: ("brisk", 512, True), 5: ("rootsift-map", 128, False),
               6: ("rootsift-map-clahe", 128, False)}
ORB = 2
#: LOCF octaves: OpenCV's default, and the range of each kind (ORB has none: orb_levels).
DEFAULT_OCTAVES = 0xFFFFFFFF
OCTAVE_RANGE = {0: (1, 8), 1: (1, 8), 3: (1, 8), 4: (0, 8), 5: (1, 8), 6: (1, 8)}
DOWNSCALES = (1, 2, 4)
#: max_features of VLAD, FISH and LMKS, at most 2^24.
MAX_FEATURES = 1 << 24
MAX_CAMERA_SIDE = 1 << 20
#: LKND: user codes from 256, at most 256 rows, dim 1..65536, names 1..64 bytes of [a-z0-9_-].
FIRST_USER_CODE = 256
MAX_USER_ROWS = 256
MAX_USER_DIM = 1 << 16
MAX_USER_NAME = 64
NAME_CHARS = frozenset(b"abcdefghijklmnopqrstuvwxyz0123456789_-")
#: |centre| of LMKS: float32's largest value less float16's (positions are held as float32).
FLT_MAX = float(np.finfo(np.float32).max)
MAX_CENTRE = FLT_MAX - 65504.0
#: LMPL's integer JSON members: name -> (lowest, highest) (the doc's table; voxel and source apart).
POOL_INTS = {"n": (0, 2**32 - 1), "dim": (1, 1 << 16), "n_frames": (1, 2**32 - 1), "n_landmarks": (1, 2**32 - 1),
             "pq_m": (1, 4096), "pq_bits": (1, 8), "min_per_frame": (0, 2**32 - 1), "max_features": (1, 1 << 24),
             "seed": (0, 2**32 - 1), "observations": (0, 2**53), "map_bytes": (1, 2**40)}
POOL_SOURCES = ("depth", "sfm", "triangulate")
POOL_DTYPES = {"<f8": 8, "<f2": 2, "<u4": 4}
#: Each dimension of an array's shape, and each product of its first dimensions, at most 2^40.
MAX_ARRAY_ELEMENTS = 1 << 40
STAT_NAMES = ("mean_x", "mean_y", "Sxx", "Sxy", "Syy", "lo", "hi", "qq", "tsum")
ROTATION_TOL = 1e-6


class Refused(Exception):
    """The file breaks ``rule`` at byte ``offset`` of the file (None: not located)."""

    def __init__(self, rule: str, offset, why: str):
        self.rule, self.offset, self.why = rule, offset, why
        super().__init__(f"{rule} at byte {offset}: {why}")


def _refuse(rule, offset, why):
    raise Refused(rule, offset, why)


def _u32(b, o):
    return struct.unpack_from("<I", b, o)[0]


def _strict_json(text: bytes, rule: str, at: int, max_depth: int | None):
    """A JSON object (RFC 8259: no NaN / Infinity, nothing after it) of UTF-8 bytes."""
    try:
        s = text.decode("utf-8")
    except UnicodeDecodeError as e:
        _refuse(rule, at + e.start, "not UTF-8")

    def no_constant(name):
        raise ValueError(f"{name} is not JSON")

    try:
        obj = json.loads(s, parse_constant=no_constant)
    except (ValueError, RecursionError) as e:
        _refuse(rule, at, f"not strict JSON: {e}")
    if not isinstance(obj, dict):
        _refuse(rule, at, f"expected a JSON object, found {type(obj).__name__}")
    if max_depth is not None:
        def depth(v):
            if isinstance(v, dict):
                return 1 + max((depth(x) for x in v.values()), default=0)
            if isinstance(v, list):
                return 1 + max((depth(x) for x in v), default=0)
            return 0
        if depth(obj) > max_depth:
            _refuse(rule, at, f"JSON nested deeper than {max_depth} levels")
    return obj


# --------------------------------------------------------------------------- header
def parse_header(data: bytes) -> dict:
    size = len(data)
    if size < HEADER_BYTES:
        _refuse("header.size", 0, f"{size} bytes, expected at least a {HEADER_BYTES}-byte header")
    if size > MAX_FILE_BYTES:
        _refuse("header.cap", 0, "file over 1 GiB")
    if data[:4] != MAGIC:
        _refuse("header.magic", 0, f"magic {data[:4]!r}")
    major, minor = struct.unpack_from("<HH", data, 4)
    if major != 1:
        _refuse("header.major", 4, f"major version {major}")
    if zlib.crc32(data[:60]) != _u32(data, 60):
        _refuse("header.crc", 60, "header CRC")
    hsize, d, k, b = struct.unpack_from("<IIII", data, 8)
    enc, sto, desc, dec = data[24], data[25], data[26], data[27]
    nsec, psize, pcrc = struct.unpack_from("<IQI", data, 28)
    rot = data[44]
    if not HEADER_BYTES <= hsize <= size:
        _refuse("header.header_size", 8, f"header size {hsize}")
    if psize != size - hsize:
        _refuse("header.payload_size", 32, f"payload size {psize}, file holds {size - hsize}")
    if zlib.crc32(data[hsize:]) != pcrc:
        _refuse("header.payload_crc", 40, "payload CRC")
    if not 1 <= d <= MAX_DIM:
        _refuse("header.d", 12, f"d = {d}")
    if not 1 <= k <= MAX_PARTS:
        _refuse("header.k", 16, f"k = {k}")
    if enc not in ENCODINGS:
        _refuse("header.encoding", 24, f"encoding {enc}")
    if sto not in STORAGE:
        _refuse("header.storage", 25, f"storage {sto}")
    if desc not in DESCRIPTOR_KINDS:
        _refuse("header.descriptor", 26, f"descriptor kind {desc}")
    if dec not in DECODERS:
        _refuse("header.decoder", 27, f"decoder {dec}")
    if rot not in ROTATIONS:
        _refuse("header.rotation", 44, f"rotation {rot}")
    if b not in ENCODINGS[enc][1]:
        _refuse("header.bits", 20, f"b = {b} for {ENCODINGS[enc][0]}")
    # Reserved bytes are zero where the file's own minor version says so (docs: byte 27
    # reserved in 1.0, byte 44 before 1.2, bytes 45..59 in every known minor).  A newer
    # minor may use them.  Today's C++ reader does not look at them.
    if minor <= KNOWN_MINOR:
        if minor == 0 and dec != 0:
            _refuse("reserved.header", 27, f"byte 27 = {dec} in a 1.0 file (reserved zero)")
        if minor < 2 and rot != 0:
            _refuse("reserved.header", 44, f"byte 44 = {rot} in a 1.{minor} file (reserved zero)")
        if any(data[45:60]):
            _refuse("reserved.header", 45 + next(i for i, x in enumerate(data[45:60]) if x),
                    "reserved header bytes 45..59 must be zero")
    C = 3 + ROTATIONS[rot][1]
    L = C if ENCODINGS[enc][0] == "continuous" else C * b
    return {"version": (major, minor), "header_size": hsize, "d": d, "k": k, "bits": b,
            "encoding": ENCODINGS[enc][0], "storage": STORAGE[sto][0], "descriptor": DESCRIPTOR_KINDS[desc],
            "decoder": DECODERS[dec], "rotation": ROTATIONS[rot][0], "num_sections": nsec, "C": C, "L": L,
            "nrot": ROTATIONS[rot][1], "_wdtype": STORAGE[sto][1], "_wsize": STORAGE[sto][2]}


# ------------------------------------------------------------------------ sections
def split_sections(data: bytes, h: dict) -> list:
    """``[(tag, flags, body, offset_of_section)]`` of the container, framing checked."""
    out = []
    pos = h["header_size"]
    for _ in range(h["num_sections"]):
        if len(data) - pos < 16:
            _refuse("section.header", pos, "truncated section header")
        tag = data[pos:pos + 4]
        if not all(0x21 <= c <= 0x7E for c in tag):
            _refuse("section.tag", pos, f"tag {tag!r} is not 4 printable ASCII characters")
        flags, length = struct.unpack_from("<IQ", data, pos + 4)
        body_at = pos + 16
        if length > len(data) - body_at:
            _refuse("section.length", pos + 8, f"{tag!r} length {length} beyond the file")
        pad = -length % 8
        end = body_at + length
        # The doc: "then zero padding to the next multiple of 8".  Today's C++ reader
        # accepts a last section whose padding is cut off, and never reads padding bytes.
        if len(data) - end < pad:
            _refuse("padding.missing", end, f"{tag!r}: {pad} padding bytes expected, {len(data) - end} left")
        if any(data[end:end + pad]):
            _refuse("padding.nonzero", end, f"{tag!r}: padding bytes must be zero")
        out.append((bytes(tag), flags, bytes(data[body_at:end]), pos))
        pos = end + pad
    if pos != len(data):
        _refuse("section.trailing", pos, f"{len(data) - pos} bytes after {h['num_sections']} sections")
    return out


def _weights(body, off, n, h, what, at):
    a = np.frombuffer(body, h["_wdtype"], count=n, offset=off).astype(np.float32)
    if not np.isfinite(a).all():
        _refuse("value.finite", at + off, f"{what} must be finite")
    return a


def parse_router(body, h, at):
    k, d = h["k"], h["d"]
    if k == 1:
        _refuse("rout.k1", at, "ROUT in a model with one part")
    n = (k - 1) * (d + 1)
    if len(body) != n * h["_wsize"]:
        _refuse("rout.length", at + 8, f"ROUT length {len(body)}, expected {n * h['_wsize']}")
    return _weights(body, 0, n, h, "router", at + 16).reshape(k - 1, d + 1)


def parse_part(body, h, at):
    if len(body) < 16:
        _refuse("part.length", at + 8, f"PART of {len(body)} bytes")
    index, r, L, reserved = struct.unpack_from("<IIII", body, 0)
    b = at + 16
    if index >= h["k"]:
        _refuse("part.index", b, f"part index {index} >= k = {h['k']}")
    if L != h["L"]:
        _refuse("part.L", b + 8, f"L = {L}, expected {h['L']}")
    if not 1 <= r <= L:
        _refuse("part.r", b + 4, f"r = {r}")
    d, C, ws = h["d"], h["C"], h["_wsize"]
    want = 16 + (d * r + r * L) * ws + 4 * (r + L) + 24 * C
    if len(body) != want:
        _refuse("part.length", at + 8, f"PART length {len(body)}, expected {want}")
    if reserved and h["version"][1] <= KNOWN_MINOR:
        _refuse("reserved.part", b + 12, f"reserved PART field = {reserved}")
    o = 16
    W = _weights(body, o, d * r, h, "W", b).reshape(d, r)
    o += d * r * ws
    Z = _weights(body, o, r * L, h, "Z", b).reshape(r, L)
    o += r * L * ws
    c = np.frombuffer(body, "<f4", r, o).astype(np.float32)
    o += 4 * r
    mu = np.frombuffer(body, "<f4", L, o).astype(np.float32)
    o += 4 * L
    lo, hi, center = (np.frombuffer(body, "<f8", C, o + 8 * C * i).astype(np.float64) for i in range(3))
    for name, v in (("c", c), ("mu", mu), ("lo", lo), ("hi", hi), ("center", center)):
        if not np.isfinite(v).all():
            _refuse("value.finite", b, f"part {index}: {name} must be finite")
    nr = h["nrot"]
    if (lo > hi).any():
        _refuse("value.bounds", b, f"part {index}: lo > hi")
    if (lo[:nr] < -1 - ROTATION_TOL).any() or (hi[:nr] > 1 + ROTATION_TOL).any():
        _refuse("value.rotation_bounds", b, f"part {index}: rotation bounds outside [-1, 1]")
    if nr == 4 and abs(math.sqrt(float(center[:4] @ center[:4])) - 1.0) > ROTATION_TOL:
        _refuse("value.centre", b, f"part {index}: centre quaternion of norm != 1")
    if nr == 9:
        R = center[:9].reshape(3, 3)
        if not (np.abs(R.T @ R - np.eye(3)).max() <= ROTATION_TOL and np.linalg.det(R) > 0):
            _refuse("value.centre", b, f"part {index}: centre is not a rotation")
    return index, {"W": W, "Z": Z, "c": c, "mu": mu, "lo": lo, "hi": hi, "center": center}


# ----------------------------------------------------------------- descriptor sections
def _aggregator_head(body, tag, at, kinds):
    if len(body) < 24:
        _refuse(f"{tag}.length", at, f"{tag} of {len(body)} bytes, expected at least 24")
    K, D, opts, local, maxf, levels = struct.unpack_from("<IIIIII", body)
    if not (1 <= K <= 65536 and 1 <= D <= 65536):
        _refuse(f"{tag}.K_D", at, f"K = {K}, D = {D}")
    if local not in kinds:
        _refuse(f"{tag}.local", at + 12, f"local kind {local} (neither built-in nor a row of LKND)")
    if not 1 <= levels <= 32:
        _refuse(f"{tag}.orb_levels", at + 20, f"orb_levels {levels}")
    # orb_levels is 8 for every kind but ORB; ORB needs max_features > 0.
    if local != ORB and levels != 8:
        _refuse(f"{tag}.orb_levels", at + 20, f"orb_levels {levels} for a non-ORB kind (must be 8)")
    if maxf > MAX_FEATURES:
        _refuse(f"{tag}.max_features", at + 16, f"max_features {maxf} > 2^24")
    if local == ORB and maxf == 0:
        _refuse(f"{tag}.max_features", at + 16, "max_features 0 for ORB")
    # D is the local kind's dimension (a user row's dim).
    if D != kinds[local][1]:
        _refuse(f"{tag}.D_local", at + 4, f"D = {D} for {kinds[local][0]} (D = {kinds[local][1]})")
    return K, D, opts, local, maxf, levels


def parse_vlad(body, h, at, kinds):
    K, D, opts, local, maxf, levels = _aggregator_head(body, "VLAD", at, kinds)
    if opts & ~7:
        _refuse("VLAD.options", at + 8, f"option bits 0x{opts:x}")
    if len(body) != 24 + 4 * K * D:
        _refuse("VLAD.length", at, f"VLAD length {len(body)}, expected {24 + 4 * K * D}")
    if K * D != h["d"]:
        _refuse("VLAD.dim", at, f"K D = {K * D}, d = {h['d']}")
    C = np.frombuffer(body, "<f4", K * D, 24).reshape(K, D)
    if not np.isfinite(C).all():
        _refuse("VLAD.finite", at + 24, "codebook must be finite")
    return {"kind": "vlad", "K": K, "D": D, "options": opts, "local": local, "max_features": maxf,
            "orb_levels": levels, "codebook": C.astype(np.float32)}


def parse_fisher(body, h, at, kinds):
    K, D, opts, local, maxf, levels = _aggregator_head(body, "FISH", at, kinds)
    if opts & ~3:
        _refuse("FISH.options", at + 8, f"option bits 0x{opts:x}")
    if len(body) != 24 + 4 * K * (1 + 2 * D):
        _refuse("FISH.length", at, f"FISH length {len(body)}")
    if 2 * K * D != h["d"]:
        _refuse("FISH.dim", at, f"2 K D = {2 * K * D}, d = {h['d']}")
    a = np.frombuffer(body, "<f4", K * (1 + 2 * D), 24).astype(np.float32)
    w, mu, var = a[:K], a[K:K + K * D].reshape(K, D), a[K + K * D:].reshape(K, D)
    # A GMM: positive finite weights and variances, finite means.
    if not (np.isfinite(a).all() and (w > 0).all() and (var > 0).all()):
        _refuse("FISH.gmm", at + 24, "weights and variances must be positive and finite, means finite")
    return {"kind": "fisher", "K": K, "D": D, "options": opts, "local": local, "max_features": maxf,
            "orb_levels": levels, "weights": w, "means": mu, "variances": var}


def parse_locf(body, local, at):
    if len(body) != 16:
        _refuse("LOCF.length", at, f"LOCF of {len(body)} bytes")
    version, code, octaves, downscale = struct.unpack("<IIII", body)
    if version != 1:
        _refuse("LOCF.version", at, f"version {version}")
    # The octave ranges are the built-in rows' (a user row has none): a built-in code.
    if code not in LOCAL_KINDS:
        _refuse("LOCF.local", at + 4, f"local {code} is not a built-in kind")
    if code != local:
        _refuse("LOCF.local", at + 4, f"local {code}, the descriptor's {local}")
    if octaves != DEFAULT_OCTAVES:
        if local == ORB:
            _refuse("LOCF.octaves", at + 8, "octaves given for ORB")
        lo, hi = OCTAVE_RANGE[local]
        if not lo <= octaves <= hi:
            _refuse("LOCF.octaves", at + 8, f"octaves {octaves} outside [{lo}, {hi}]")
    if downscale not in DOWNSCALES:
        _refuse("LOCF.downscale", at + 12, f"downscale {downscale}")
    return {"octaves": None if octaves == DEFAULT_OCTAVES else octaves, "downscale": downscale}


# ------------------------------------------------------------------- LKND
def parse_kinds(body, at):
    """``LKND``: the user's rows, ``[{code, name, dim, binary}]``."""
    if len(body) < 8:
        _refuse("LKND.length", at, f"LKND of {len(body)} bytes")
    version, count = struct.unpack_from("<II", body)
    if version != 1:
        _refuse("LKND.version", at, f"version {version}")
    if not 1 <= count <= MAX_USER_ROWS:
        _refuse("LKND.count", at + 4, f"count {count}")
    rows, o = [], 8
    for _ in range(count):
        if len(body) - o < 16:
            _refuse("LKND.length", at + o, "a row runs past the section")
        code, dim, flags, n = struct.unpack_from("<IIII", body, o)
        if code < FIRST_USER_CODE or any(r["code"] == code for r in rows):
            _refuse("LKND.code", at + o, f"code {code} (>= 256, each once)")
        if not 1 <= dim <= MAX_USER_DIM:
            _refuse("LKND.dim", at + o + 4, f"dim {dim}")
        if flags & ~1:
            _refuse("LKND.flags", at + o + 8, f"flags 0x{flags:x}")
        if not 1 <= n <= MAX_USER_NAME:
            _refuse("LKND.name", at + o + 12, f"name length {n}")
        o += 16
        padded = n + (-n % 4)
        if len(body) - o < padded:
            _refuse("LKND.length", at + o, "a name runs past the section")
        raw = body[o:o + n]
        if not set(raw) <= NAME_CHARS:
            _refuse("LKND.name", at + o, f"name {raw!r} outside [a-z0-9_-]")
        name = raw.decode()
        if name in {v[0] for v in LOCAL_KINDS.values()} or any(r["name"] == name for r in rows):
            _refuse("LKND.name", at + o, f"name {name!r} is built-in or repeated")
        # The doc says zero-padded (as the section padding); the reader skips the bytes.
        o += padded
        rows.append({"code": code, "name": name, "dim": dim, "binary": bool(flags & 1)})
    if o != len(body):
        _refuse("LKND.length", at + o, f"{len(body) - o} bytes after the last row")
    return rows


# ------------------------------------------------------------------- landmark sections
#: CAMK version 2's camera models (docs/model-format.md: COLMAP's ids and parameter
#: orders): id -> (name, parameter names).  fx, fy: "f" for the one-focal models.
CAMERA_MODELS = {0: ("SIMPLE_PINHOLE", ("f", "cx", "cy")), 1: ("PINHOLE", ("fx", "fy", "cx", "cy")),
                 2: ("SIMPLE_RADIAL", ("f", "cx", "cy", "k")), 3: ("RADIAL", ("f", "cx", "cy", "k1", "k2")),
                 4: ("OPENCV", ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"))}
#: Focal lengths within [1e-3, 1e3] times the larger image side.
FOCAL_RATIO = (1e-3, 1e3)


def _check_camera(w, hgt, names, params, cam_at, params_at):
    """The camera rules of both CAMK versions: finite parameters, focal lengths > 0 and
    plausible for the size, the principal point in [0, w] x [0, h]."""
    if not (w > 0 and hgt > 0):
        _refuse("CAMK.size", cam_at, f"width {w}, height {hgt}")
    if not (w < MAX_CAMERA_SIDE and hgt < MAX_CAMERA_SIDE):
        _refuse("CAMK.side_cap", cam_at, f"width {w}, height {hgt} >= 2^20")
    for i, (n, v) in enumerate(zip(names, params)):
        if not math.isfinite(v):
            _refuse("CAMK.finite", params_at + 8 * i, f"{n} = {v}")
        if n in ("f", "fx", "fy") and not v > 0:
            _refuse("CAMK.focal", params_at + 8 * i, f"{n} = {v}")
        if n in ("f", "fx", "fy") and not FOCAL_RATIO[0] * max(w, hgt) <= v <= FOCAL_RATIO[1] * max(w, hgt):
            _refuse("CAMK.focal_ratio", params_at + 8 * i, f"{n} = {v} for {w} x {hgt}")
        if (n == "cx" and not 0 <= v <= w) or (n == "cy" and not 0 <= v <= hgt):
            _refuse("CAMK.principal_point", params_at + 8 * i, f"{n} = {v} outside {w} x {hgt}")
    p = dict(zip(names, params))
    f = p.get("f")
    return {"width": w, "height": hgt, "fx": p.get("fx", f), "fy": p.get("fy", f), "cx": p["cx"], "cy": p["cy"]}


def parse_camera(cam, cam_at):
    if len(cam) == 40:                     # version 1: no version field, a pinhole camera
        w, hgt, fx, fy, cx, cy = struct.unpack("<IIdddd", cam)
        return _check_camera(w, hgt, ("fx", "fy", "cx", "cy"), (fx, fy, cx, cy), cam_at, cam_at + 8)
    if len(cam) < 20:
        _refuse("CAMK.length", cam_at, f"CAMK of {len(cam)} bytes")
    ver, model, w, hgt, count = struct.unpack_from("<5I", cam)
    if ver != 2:
        _refuse("CAMK.version", cam_at, f"version {ver}")
    if model not in CAMERA_MODELS:
        _refuse("CAMK.model", cam_at + 4, f"model id {model}")
    if not (w > 0 and hgt > 0 and w < MAX_CAMERA_SIDE and hgt < MAX_CAMERA_SIDE):
        _refuse("CAMK.size", cam_at + 8, f"width {w}, height {hgt}")
    names = CAMERA_MODELS[model][1]
    if count != len(names):
        _refuse("CAMK.count", cam_at + 16, f"{count} parameters for {CAMERA_MODELS[model][0]}")
    if len(cam) != 20 + 8 * count:
        _refuse("CAMK.length", cam_at, f"CAMK of {len(cam)} bytes for {count} parameters")
    params = struct.unpack_from(f"<{count}d", cam, 20)
    return _check_camera(w, hgt, names, params, cam_at, cam_at + 20)


def parse_pq(pq, pq_at):
    if len(pq) < 16:
        _refuse("LMPQ.length", pq_at, f"LMPQ of {len(pq)} bytes")
    ver, m, ks, dsub = struct.unpack_from("<IIII", pq)
    if ver != 1:
        _refuse("LMPQ.version", pq_at, f"version {ver}")
    if not (1 <= m <= 4096 and 1 <= ks <= 256 and 1 <= dsub <= 4096):
        _refuse("LMPQ.shape", pq_at + 4, f"m {m}, ks {ks}, dsub {dsub}")
    if len(pq) != 16 + 2 * m * ks * dsub:
        _refuse("LMPQ.length", pq_at, f"LMPQ length {len(pq)}")
    cb = np.frombuffer(pq, "<f2", m * ks * dsub, 16).reshape(m, ks, dsub).astype(np.float16)
    if not np.isfinite(cb).all():
        _refuse("LMPQ.finite", pq_at + 16, "centroids must be finite")
    return {"m": m, "ks": ks, "dsub": dsub, "codebook": cb, "at": pq_at}


def parse_landmarks(lm, lm_at, cam, pq, kinds):
    """``LMKS`` beside the parsed ``CAMK`` (``cam``) and ``LMPQ`` (``pq``)."""
    m, ks, dsub, cb, pq_at = pq["m"], pq["ks"], pq["dsub"], pq["codebook"], pq["at"]
    if len(lm) < 44:
        _refuse("LMKS.length", lm_at, f"LMKS of {len(lm)} bytes")
    ver, n, m2, kind, maxf = struct.unpack_from("<IIIII", lm)
    centre = np.array(struct.unpack_from("<ddd", lm, 20))
    if ver not in (1, 2):
        _refuse("LMKS.version", lm_at, f"version {ver}")
    if m2 != m:
        _refuse("LMKS.m", lm_at + 8, f"m {m2}, LMPQ's {m}")
    # Version 1 wrote 1 for the map's RootSIFT: read as 5; version 2 names a real-valued kind.
    if ver == 1:
        if kind != 1:
            _refuse("LMKS.feature", lm_at + 12, f"feature kind {kind} in a version-1 LMKS (only 1)")
        kind = 5
    elif kind not in kinds or kinds[kind][2]:
        _refuse("LMKS.feature", lm_at + 12, f"feature kind {kind} (a real-valued kind of the table)")
    if not 1 <= maxf <= MAX_FEATURES:
        _refuse("LMKS.max_features", lm_at + 16, f"max_features {maxf} outside 1..2^24")
    if len(lm) != 44 + 6 * n + m * n:
        _refuse("LMKS.length", lm_at, f"LMKS length {len(lm)} for n = {n}")
    if not np.isfinite(centre).all():
        _refuse("LMKS.finite", lm_at + 20, "centre must be finite")
    if (np.abs(centre) > MAX_CENTRE).any():
        _refuse("LMKS.centre", lm_at + 20, "|centre| beyond FLT_MAX - 65504")
    # Beyond the doc's explicit rules: "descriptor d = m dsub" is the feature's dimension.
    if m * dsub != kinds[kind][1]:
        _refuse("LMPQ.dim", pq_at + 4, f"m dsub = {m * dsub}, the feature {kinds[kind][0]} has {kinds[kind][1]}")
    pos = np.frombuffer(lm, "<f2", 3 * n, 44).reshape(n, 3).astype(np.float16)
    if not np.isfinite(pos).all():
        _refuse("LMKS.finite", lm_at + 44, "positions must be finite")
    codes = np.frombuffer(lm, np.uint8, n * m, 44 + 6 * n).reshape(n, m).copy()
    if n and codes.max() >= ks:
        _refuse("LMKS.codes", lm_at + 44 + 6 * n, f"a code >= ks = {ks}")
    return {**cam, "max_features": maxf, "feature": kind, "centre": centre, "positions16": pos, "codes": codes, "codebook": cb}


# --------------------------------------------------------------------------- STAT
def _array_framing(body, tag, at):
    """``(J, JSON head)`` of the framing STAT and LMPL share: u32 version (1), u32 zero,
    u64 J, then J bytes of a strict JSON object (META's parser: nesting at most 64)."""
    if len(body) < 16:
        _refuse(f"{tag}.length", at, f"{tag} of {len(body)} bytes")
    ver, zero, J = struct.unpack_from("<IIQ", body)
    if ver != 1:
        _refuse(f"{tag}.version", at, f"version {ver}")
    if zero:
        _refuse(f"{tag}.reserved", at + 4, f"reserved u32 = {zero}")
    if J > len(body) - 16:
        _refuse(f"{tag}.json_length", at + 8, f"JSON length {J} in a body of {len(body)}")
    return J, _strict_json(body[16:16 + J], f"{tag}.json", at + 16, 64)


def parse_stat(body, h, at):
    """``STAT`` (layout: the docstring of sasse.scale.incremental): checks the framing
    and that the arrays are the documented ones for this model's d, k and L."""
    J, head = _array_framing(body, "STAT", at)
    try:
        k, d, L = (head[x] for x in ("k", "d", "L"))
        ns, specs, seeds, params = head["n"], head["arrays"], head["part_seeds"], head["params"]
    except KeyError as e:
        _refuse("STAT.json_keys", at + 16, f"missing {e}")
    ints = lambda v: isinstance(v, int) and not isinstance(v, bool)   # noqa: E731
    if not (ints(k) and ints(d) and ints(L) and isinstance(ns, list) and all(ints(x) and x >= 0 for x in ns)
            and isinstance(seeds, list) and all(ints(x) for x in seeds) and isinstance(params, dict)
            and isinstance(specs, list)):
        _refuse("STAT.json_types", at + 16, "k, d, L, n, part_seeds, params or arrays of the wrong type")
    if (k, d, L) != (h["k"], h["d"], h["L"]) or len(ns) != k:
        _refuse("STAT.model", at + 16, f"k, d, L = {k}, {d}, {L}; the model's {h['k']}, {h['d']}, {h['L']}")
    centers_cols = 3 if params.get("cluster_on") == "positions" else d
    want = [("centers", "<f8", [k, centers_cols]), ("router", "<f8", [k - 1, d + 1]),
            ("labels", "<u2" if k <= 65535 else "<u4", [sum(ns)])]
    for j in range(k):
        want += [(f"{j}.mean_x", "<f8", [d]), (f"{j}.mean_y", "<f8", [L]), (f"{j}.Sxx", "<f8", [d * (d + 1) // 2]),
                 (f"{j}.Sxy", "<f8", [d, L]), (f"{j}.Syy", "<f8", [L * (L + 1) // 2]), (f"{j}.lo", "<f8", [7]),
                 (f"{j}.hi", "<f8", [7]), (f"{j}.qq", "<f8", [4, 4]), (f"{j}.tsum", "<f8", [3])]
    if [list(s) if isinstance(s, list) else s for s in specs] != [list(w) for w in want]:
        _refuse("STAT.arrays", at + 16, "the array list is not the documented one for this d, k, L")
    off = 16 + J
    if any(body[off:off + (-J % 8)]):
        _refuse("STAT.padding", at + off, "padding after the JSON must be zero")
    off += -J % 8
    arrays = {}
    for name, dt, shape in want:
        n = int(np.prod(shape))
        nbytes = np.dtype(dt).itemsize * n
        if off + nbytes + (-nbytes % 8) > len(body):
            _refuse("STAT.truncated", at + off, f"array {name} runs past the section")
        a = np.frombuffer(body, dt, n, off).reshape(shape)
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            _refuse("STAT.finite", at + off, f"array {name} must be finite")
        arrays[name] = a.copy()
        if any(body[off + nbytes:off + nbytes + (-nbytes % 8)]):
            _refuse("STAT.padding", at + off + nbytes, "padding after an array must be zero")
        off += nbytes + (-nbytes % 8)
    if off != len(body):
        _refuse("STAT.trailing", at + off, f"{len(body) - off} bytes after the arrays")
    if len(arrays["labels"]) and int(arrays["labels"].max()) >= k:
        _refuse("STAT.labels", at, "a label >= k")
    return {"k": k, "d": d, "L": L, "n": list(ns), "part_seeds": list(seeds), "params": params,
            "arrays": arrays}


# --------------------------------------------------------------------------- LMPL
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def parse_pool(body, at, pq, have_map):
    """``LMPL`` (docs/model-format.md, "LMPL — landmark pool"): STAT's framing, the JSON
    members of the doc's table, the five arrays and their values, and the rules against
    the map beside it (``pq``: the parsed LMPQ, ``have_map``: an LMKS is there)."""
    J, head = _array_framing(body, "LMPL", at)
    for key, (lo, hi) in POOL_INTS.items():
        v = head.get(key)
        if not (_is_int(v) and lo <= v <= hi):
            _refuse("LMPL.member", at + 16, f"{key} = {v!r}: expected an integer in [{lo}, {hi}]")
    voxel = head.get("voxel")
    if not (isinstance(voxel, (int, float)) and not isinstance(voxel, bool) and math.isfinite(voxel) and voxel > 0):
        _refuse("LMPL.member", at + 16, f"voxel = {voxel!r}: expected a finite number > 0")
    if not (isinstance(head.get("source"), str) and head["source"] in POOL_SOURCES):
        _refuse("LMPL.member", at + 16, f"source = {head.get('source')!r}")
    specs = head.get("arrays")
    if not isinstance(specs, list):
        _refuse("LMPL.member", at + 16, "arrays: expected a list")
    # Each array where the previous ends, padded to 8 with zeros; the last ends the body.
    off = 16 + J
    pad = -J % 8
    if off + pad > len(body) or any(body[off:off + pad]):
        _refuse("LMPL.padding", at + off, "the JSON's padding to 8 must be there and zero")
    off += pad
    arrays = {}
    for spec in specs:
        if not (isinstance(spec, list) and len(spec) == 3 and isinstance(spec[0], str) and isinstance(spec[1], str)
                and isinstance(spec[2], list)):
            _refuse("LMPL.arrays", at + 16, f"array entry {spec!r}: expected [name, dtype, shape]")
        name, dt, shape = spec
        if dt not in POOL_DTYPES:
            _refuse("LMPL.dtype", at + 16, f"array {name}: dtype {dt!r}")
        if not all(_is_int(e) and e >= 0 for e in shape):
            _refuse("LMPL.shape", at + 16, f"array {name}: shape {shape!r}")
        count = 1
        for e in shape:                    # the product so far, dimension by dimension
            count *= e
            if e > MAX_ARRAY_ELEMENTS or count > MAX_ARRAY_ELEMENTS:
                _refuse("LMPL.shape", at + 16, f"array {name}: shape {shape!r} beyond 2^40 elements")
        if name in arrays:
            _refuse("LMPL.arrays", at + 16, f"array {name} listed twice")
        nbytes = count * POOL_DTYPES[dt]
        apad = -nbytes % 8
        if off + nbytes + apad > len(body):
            _refuse("LMPL.truncated", at + off, f"array {name} (and its padding) runs past the section")
        if any(body[off + nbytes:off + nbytes + apad]):
            _refuse("LMPL.padding", at + off + nbytes, f"padding after array {name} must be zero")
        arrays[name] = np.frombuffer(body, dt, count, off).reshape(shape).copy()
        off += nbytes + apad
    if off != len(body):
        _refuse("LMPL.trailing", at + off, f"{len(body) - off} bytes after the arrays")
    n, dim = head["n"], head["dim"]
    want = {"positions": ("<f8", (n, 3)), "descriptors": ("<f2", (n, dim)), "counts": ("<u4", (n,)),
            "frame_offsets": ("<u4", (n + 1,)), "frames": ("<u4", None)}
    for name, (dt, shape) in want.items():
        a = arrays.get(name)
        if a is None:
            _refuse("LMPL.missing", at + 16, f"no array {name}")
        if a.dtype.str != dt or (shape is not None and a.shape != shape) or (shape is None and a.ndim != 1):
            _refuse("LMPL.array_shape", at + 16, f"array {name}: {a.dtype.str} {a.shape}")
    P, D, C, off_, fr = (arrays[k] for k in want)
    if not np.isfinite(P).all():
        _refuse("LMPL.finite", at, "positions must be finite")
    if not np.isfinite(D).all():
        _refuse("LMPL.finite", at, "descriptors must be finite")
    if (C == 0).any():
        _refuse("LMPL.counts", at, "a landmark of zero observations")
    o = off_.astype(np.int64)
    if o[0] != 0 or (np.diff(o) <= 0).any() or o[-1] != len(fr):
        _refuse("LMPL.offsets", at, "frame offsets: 0 first, strictly increasing, the last the frames' length")
    for i in range(n):
        f = fr[o[i]:o[i + 1]].astype(np.int64)
        if (f >= head["n_frames"]).any() or (np.diff(f) <= 0).any():
            _refuse("LMPL.frames", at, f"frames of landmark {i}: strictly increasing and < n_frames")
    if pq is None or not have_map:
        _refuse("LMPL.companions", at - 16, "LMPL without the LMKS and LMPQ of its map")
    if dim != pq["m"] * pq["dsub"]:
        _refuse("LMPL.dim", at + 16, f"dim {dim}, the map's m dsub = {pq['m'] * pq['dsub']}")
    if head["pq_m"] != pq["m"] or 2 ** head["pq_bits"] != pq["ks"]:
        _refuse("LMPL.pq", at + 16, f"pq_m, pq_bits = {head['pq_m']}, {head['pq_bits']}; the map's m {pq['m']}, "
                                    f"ks {pq['ks']}")
    members = {k: head[k] for k in POOL_INTS} | {"voxel": float(voxel), "source": head["source"]}
    return {"header": members, "arrays": {k: arrays[k] for k in want}}


# ------------------------------------------------------------------------------ all
def parse(data: bytes) -> dict:
    """Everything the file holds, or :class:`Refused`."""
    with np.errstate(all="ignore"):          # huge values are judged, not warned about
        return _parse(bytes(data))


def _parse(data: bytes) -> dict:
    h = parse_header(data)
    secs = split_sections(data, h)
    router, parts, meta, extra, where = None, {}, None, {}, {}
    kinds = dict(LOCAL_KINDS)
    seen = set()
    for tag, flags, body, at in secs:
        key = tag
        if tag == b"PART" and len(body) >= 4:
            key = (tag, _u32(body, 0))
        if key in seen:
            _refuse("section.duplicate", at, f"duplicate {tag!r}")
        seen.add(key)
        if tag == b"ROUT":
            router = parse_router(body, h, at)
        elif tag == b"PART":
            j, p = parse_part(body, h, at)
            parts[j] = p
        elif tag == b"META":
            meta = _strict_json(body, "META.json", at + 16, 64)
        elif flags & REQUIRED and tag not in KNOWN_TAGS:
            _refuse("section.required", at, f"unknown required section {tag!r}")
        else:
            extra[tag] = body
            where[tag] = at
    if h["k"] > 1 and router is None:
        _refuse("rout.missing", len(data), "no ROUT for k > 1")
    missing = [j for j in range(h["k"]) if j not in parts]
    if missing:
        _refuse("part.missing", len(data), f"missing parts {missing[:5]}")
    out = {"header": h, "router": router, "parts": [parts[j] for j in range(h["k"])], "meta": meta,
           "extra": extra, "descriptor": None, "locf": None, "landmarks": None, "stat": None, "pool": None,
           "kinds": []}
    # LKND first: the other sections may name its rows.
    if b"LKND" in extra:
        out["kinds"] = parse_kinds(extra[b"LKND"], where[b"LKND"] + 16)
        kinds.update({r["code"]: (r["name"], r["dim"], r["binary"]) for r in out["kinds"]})
    # At most one of VLAD / FISH, parsed whatever the header's kind; the header's
    # kind (not external) needs its own.
    found = [t for t in (b"VLAD", b"FISH") if t in extra]
    if len(found) > 1:
        _refuse("descriptor.sections", where[b"FISH"], "both VLAD and FISH")
    if found:
        tag = found[0]
        parse_agg = parse_vlad if tag == b"VLAD" else parse_fisher
        out["descriptor"] = parse_agg(extra[tag], h, where[tag], kinds)
    if h["descriptor"] != "external" and {"vlad": b"VLAD", "fisher": b"FISH"}[h["descriptor"]] not in found:
        _refuse("descriptor.kind", 26, f"descriptor kind {h['descriptor']} without its section")
    if b"LOCF" in extra:
        if out["descriptor"] is None:
            _refuse("LOCF.alone", where[b"LOCF"], "LOCF without VLAD or FISH")
        out["locf"] = parse_locf(extra[b"LOCF"], out["descriptor"]["local"], where[b"LOCF"] + 16)
    # CAMK and LMPQ are checked wherever they are; LMKS needs both.
    cam = parse_camera(extra[b"CAMK"], where[b"CAMK"] + 16) if b"CAMK" in extra else None
    pq = parse_pq(extra[b"LMPQ"], where[b"LMPQ"] + 16) if b"LMPQ" in extra else None
    if b"LMKS" in extra:
        if cam is None or pq is None:
            _refuse("LMKS.companions", where[b"LMKS"], "LMKS without CAMK and LMPQ")
        out["landmarks"] = parse_landmarks(extra[b"LMKS"], where[b"LMKS"] + 16, cam, pq, kinds)
    if b"STAT" in extra:
        out["stat"] = parse_stat(extra[b"STAT"], h, where[b"STAT"] + 16)
    if b"LMPL" in extra:
        out["pool"] = parse_pool(extra[b"LMPL"], where[b"LMPL"] + 16, pq, b"LMKS" in extra)
    return out
