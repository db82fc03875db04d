"""The model file's section table (cpp/include/sasse/sections.hpp): every known section
is parsed by the one C++ reader at load, its failures name the section, the field and
the absolute byte offset; the local-feature kind table; reserved bytes; the rewrite
without sections; saves that validate every section they write.

Inputs are built by hand (struct + zlib, as docs/model-format.md lays them out) and the
expected offsets found by an independent walk over the bytes, never by the reader."""
import hashlib
import json
import math
import struct
import zlib

import numpy as np
import pytest

import sasse
from sasse import _core, model_io
from sasse.estimator import SASSE
from sasse.model_io import ModelSaveError
from sasse.synthetic import make_scene

HDR = 64
D = 256          # a VLAD of 2 x 128 (SIFT) or a Fisher vector of 1 x 128 fits


# ------------------------------------------------------------------ helpers
def with_sections(base: bytes, extra, minor=None) -> bytes:
    """``base`` with sections ``extra`` = [(tag, body)] appended (flags 0), counts and
    CRCs fixed; ``minor`` rewrites the format's minor version."""
    head, payload = bytearray(base[:HDR]), bytearray(base[HDR:])
    for tag, body in extra:
        payload += struct.pack("<4sIQ", tag, 0, len(body)) + body + b"\0" * (-len(body) % 8)
    n = struct.unpack_from("<I", head, 28)[0]
    struct.pack_into("<IQI", head, 28, n + len(extra), len(payload), zlib.crc32(bytes(payload)))
    if minor is not None:
        struct.pack_into("<H", head, 6, minor)
    struct.pack_into("<I", head, 60, zlib.crc32(bytes(head[:60])))
    return bytes(head) + bytes(payload)


def refix(b: bytearray) -> bytes:
    struct.pack_into("<I", b, 40, zlib.crc32(bytes(b[HDR:])))
    struct.pack_into("<I", b, 60, zlib.crc32(bytes(b[:60])))
    return bytes(b)


def bodies(data: bytes) -> dict:
    """{tag: absolute offset of the body} by walking the section headers (first of a tag)."""
    out, off = {}, struct.unpack_from("<I", data, 8)[0]
    for _ in range(struct.unpack_from("<I", data, 28)[0]):
        tag, _, length = struct.unpack_from("<4sIQ", data, off)
        out.setdefault(tag, off + 16)
        off += 16 + length + (-length % 8)
    return out


def camk(w=640, h=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5):
    return struct.pack("<IIdddd", w, h, fx, fy, cx, cy)


def lmpq(m=2, ks=4, dsub=4, seed=0):
    c = np.random.default_rng(seed).normal(size=m * ks * dsub).astype("<f2")
    return struct.pack("<IIII", 1, m, ks, dsub) + c.tobytes()


def lmks(n=5, m=2, ks=4, version=2, feature=5, maxf=1000, centre=(1.0, 2.0, 3.0), seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-2, 2, (n, 3)).astype("<f2")
    codes = rng.integers(0, ks, (n, m), dtype=np.uint8)
    return struct.pack("<IIIIIddd", version, n, m, feature, maxf, *centre) + pos.tobytes() + codes.tobytes()


def vlad(K=2, Dl=128, local=0, maxf=0, levels=8, options=7):
    return struct.pack("<6I", K, Dl, options, local, maxf, levels) + np.linspace(0, 1, K * Dl, dtype="<f4").tobytes()


def fish(K=1, Dl=128, local=0):
    return (struct.pack("<6I", K, Dl, 3, local, 0, 8) + np.full(K, 1.0, "<f4").tobytes()
            + np.zeros(K * Dl, "<f4").tobytes() + np.ones(K * Dl, "<f4").tobytes())


def locf(local=0, octaves=0xFFFFFFFF, downscale=2):
    return struct.pack("<IIII", 1, local, octaves, downscale)


def stat_body(k=1, d=D, L=112, drop=None, J_extra=0, shapes=None, values=None):
    """A STAT body laid out as docs/model-format.md and scale/incremental.py describe;
    ``shapes`` / ``values`` replace the shape / the values of named arrays."""
    arrays = [("centers", (k, d)), ("router", (0, d + 1)), ("labels", (10,))]
    for j in range(k):
        arrays += [(f"{j}.mean_x", (d,)), (f"{j}.mean_y", (L,)), (f"{j}.Sxx", (d * (d + 1) // 2,)),
                   (f"{j}.Sxy", (d, L)), (f"{j}.Syy", (L * (L + 1) // 2,)), (f"{j}.lo", (7,)), (f"{j}.hi", (7,)),
                   (f"{j}.qq", (4, 4)), (f"{j}.tsum", (3,))]
    arrays = [(n, (shapes or {}).get(n, sh)) for n, sh in arrays if n != drop]
    specs = [[n, "<u2" if n == "labels" else "<f8", list(s)] for n, s in arrays]
    head = json.dumps({"params": {"r": 4}, "part_seeds": [0] * k, "k": k, "d": d, "L": L, "n": [10] * k,
                       "arrays": specs}).encode()
    out = [struct.pack("<IIQ", 1, 0, len(head) + J_extra), head, b"\0" * (-len(head) % 8)]
    for (name, shape), (_, dt, _) in zip(arrays, specs):
        a = np.zeros(int(np.prod(shape)), dt) if name == "labels" else np.arange(int(np.prod(shape)), dtype=dt)
        if name in (values or {}):
            a = np.asarray(values[name], dt)
        out += [a.tobytes(), b"\0" * (-a.nbytes % 8)]
    return b"".join(out)


@pytest.fixture(scope="module")
def est():
    sc = make_scene(300, 5, d=D, seed=3)
    return SASSE(r=4, random_state=0).fit(sc.X_train, sc.poses_train)


@pytest.fixture(scope="module")
def plain(est):
    return model_io.encode_model(est.export_arrays("float16"), metadata=None)


def loads(data):
    return _core.Model.from_bytes(data, "t")


# ------------------------------------------------------------------ the table
def test_section_table_names_every_section_once():
    rows = _core.section_table()
    tags = [r["tag"] for r in rows]
    assert sorted(tags) == sorted(["ROUT", "PART", "META", "VLAD", "FISH", "LOCF", "LKND", "CAMK", "LMPQ",
                                   "LMKS", "STAT", "LMPL"])
    assert {r["tag"]: r["required"] for r in rows}["PART"] and not {r["tag"]: r["required"] for r in rows}["VLAD"]
    assert {r["tag"]: r["version"] for r in rows}["LMKS"] == 2


def test_local_feature_table_gives_each_extractor_setting_its_own_code():
    from sasse.features.local import DEFAULT_OCTAVES, LOCAL_CODES, LOCAL_DIMS, OCTAVE_RANGE, PACKED_BYTES
    from sasse.landmarks.build import CONTRAST_THRESHOLD

    rows = {r["name"]: r for r in _core.local_features()}
    assert len({r["code"] for r in rows.values()}) == len(rows)
    # the global descriptor's RootSIFT and the map's are two rows (contrast 0.04 / 0.01)
    assert rows["rootsift"]["code"] != rows["rootsift-map"]["code"]
    assert (rows["rootsift"]["contrast_threshold"], rows["rootsift-map"]["contrast_threshold"]) == (0.04, 0.01)
    assert CONTRAST_THRESHOLD == 0.01
    # Python's names are read from the table (the documented codes and OpenCV's sizes)
    assert LOCAL_CODES == {"sift": 0, "rootsift": 1, "orb": 2, "akaze": 3, "brisk": 4, "rootsift-map": 5,
                           "rootsift-map-clahe": 6}
    assert LOCAL_DIMS == {"sift": 128, "rootsift": 128, "orb": 256, "akaze": 488, "brisk": 512, "rootsift-map": 128,
                          "rootsift-map-clahe": 128}
    assert PACKED_BYTES == {"orb": 32, "akaze": 61, "brisk": 64}
    assert DEFAULT_OCTAVES == {"sift": 3, "rootsift": 3, "akaze": 4, "brisk": 3, "rootsift-map": 3,
                               "rootsift-map-clahe": 3}
    # the contrast-normalised map kind is a row of its own; no other row normalises
    assert {n: r["contrast"] for n, r in rows.items() if r["contrast"] != "none"} == {"rootsift-map-clahe": "clahe"}
    assert OCTAVE_RANGE["brisk"] == (0, 8) and "orb" not in OCTAVE_RANGE


def lknd(rows):
    """An LKND body: u32 version 1, u32 count, per row u32 code, dim, flags, name length, name (padded to 4)."""
    out = struct.pack("<II", 1, len(rows))
    for code, dim, binary, name in rows:
        nb = name.encode()
        out += struct.pack("<IIII", code, dim, int(binary), len(nb)) + nb + b"\0" * (-len(nb) % 4)
    return out


def test_a_user_feature_row_is_read_from_the_file(plain):
    m = loads(with_sections(plain, [(b"LKND", lknd([(256, 128, False, "my-desc")])), (b"VLAD", vlad(local=256))]))
    row = [r for r in _core.local_features(m) if r["user"]]
    assert row == [{"code": 256, "name": "my-desc", "dim": 128, "binary": False, "contrast_threshold": 0.0,
                    "user": True, "contrast": "none", "default_octaves": None, "octave_range": None}]
    assert _core.VladEncoder.from_model(m).local == 256
    # without the row, code 256 names nothing
    with pytest.raises(sasse.FormatError, match=r"'VLAD' section: local feature kind: expected 0 \(sift\)"):
        loads(with_sections(plain, [(b"VLAD", vlad(local=256))]))


@pytest.mark.parametrize("rows, at, msg", [
    ([(5, 8, False, "x")], 8, r"code: expected >= 256 \(below: built-in kinds\), found 5"),
    ([(256, 8, False, "SIFT!")], 24, r"name: expected lower-case letters, digits"),
    ([(256, 8, False, "sift")], 24, r"name: expected a name no built-in kind has, found 'sift'"),
    ([(256, 0, False, "a")], 12, r"dim: expected 1 <= dim <= 65536, found 0"),
    ([(256, 8, False, "a"), (256, 8, False, "b")], 28, r"code: expected each code once, found 256 twice"),
])
def test_bad_user_feature_rows_are_refused(plain, rows, at, msg):
    data = with_sections(plain, [(b"LKND", lknd(rows))])
    with pytest.raises(sasse.FormatError, match=rf"t: byte {bodies(data)[b'LKND'] + at}: 'LKND' section: {msg}"):
        loads(data)


# ------------------------------------------------------------------ landmark sections
def test_landmark_sections_round_trip_against_struct(plain):
    from sasse.landmarks import LandmarkMapData
    from sasse.landmarks.pq import encode_pq, train_pq

    rng = np.random.default_rng(5)
    P = rng.uniform(-3, 3, size=(50, 3))
    Dsc = rng.normal(size=(50, 16)).astype(np.float32)
    C = train_pq(Dsc, 4, 4)
    intr = {"fx": 525.0, "fy": 520.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}
    data = LandmarkMapData.from_arrays(P, encode_pq(C, Dsc), C, intr)
    secs = {t: b for t, b, _ in data.sections()}
    # the writer's bytes, read with struct (independent of both readers)
    # CAMK version 2: version, COLMAP model id (1: PINHOLE), width, height, count, parameters
    assert struct.unpack("<5I4d", secs[b"CAMK"]) == (2, 1, 640, 480, 4, 525.0, 520.0, 319.5, 239.5)
    ver, n, m, feature, maxf = struct.unpack_from("<IIIII", secs[b"LMKS"])
    centre = np.array(struct.unpack_from("<ddd", secs[b"LMKS"], 20))
    assert (ver, n, m, feature, maxf) == (2, 50, 4, 5, 1000)
    pos16 = np.frombuffer(secs[b"LMKS"], "<f2", 150, 44).reshape(50, 3)
    codes = np.frombuffer(secs[b"LMKS"], np.uint8, offset=44 + 300).reshape(50, 4)
    model = loads(with_sections(plain, [(t, b) for t, b, _ in data.sections()]))
    back = LandmarkMapData.from_model(model)
    np.testing.assert_array_equal(back.codes, codes)
    np.testing.assert_array_equal(back.positions16, pos16)
    np.testing.assert_array_equal(back.centre, centre)
    np.testing.assert_array_equal(back.codebook, np.frombuffer(secs[b"LMPQ"], "<f2", offset=16).reshape(C.shape))
    assert {k: back.intrinsics[k] for k in intr} == intr and back.camera.model == "PINHOLE"
    assert back.feature == "rootsift-map" and back.max_features == 1000
    assert np.abs(back.positions - P).max() < 2 ** -9       # float16 within 4 m of the centre
    core = _core.landmarks.from_model(model)                  # the C++ user's path
    np.testing.assert_array_equal(core["map"].positions, (pos16.astype(np.float64) + centre).astype(np.float32))
    np.testing.assert_array_equal(core["map"].codes, codes)
    assert core["feature_kind"] == 5
    assert LandmarkMapData.from_model(loads(plain)) is None


def test_version_1_landmarks_keep_their_meaning(plain):
    """A version-1 LMKS wrote feature 1 for the map's RootSIFT (contrast 0.01): it loads as rootsift-map."""
    from sasse.landmarks import LandmarkMapData

    m = loads(with_sections(plain, [(b"CAMK", camk()), (b"LMPQ", lmpq()), (b"LMKS", lmks(version=1, feature=1))]))
    assert _core.landmark_sections(m)["feature"] == 5
    assert LandmarkMapData.from_model(m).feature == "rootsift-map"
    data = with_sections(plain, [(b"CAMK", camk()), (b"LMPQ", lmpq()), (b"LMKS", lmks(version=1, feature=2))])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'LMKS'] + 12}: 'LMKS' section: feature: "
                                                r"expected 1 \(RootSIFT\) in a version-1 section, found 2"):
        loads(data)


def _mutated(tag, at, value):
    """The good landmark / descriptor sections with ``value`` packed into ``tag``'s body at ``at``."""
    secs = {b"CAMK": camk(), b"LMPQ": lmpq(), b"LMKS": lmks()}
    body = bytearray(secs[tag])
    fmt = "<d" if isinstance(value, float) else "<I"
    struct.pack_into(fmt, body, at, value)
    secs[tag] = bytes(body)
    return list(secs.items())


# The rule-by-rule agreement: each value the Python side accepted and C++ refused (or
# both accepted, then localize failed) is refused at load, naming the field.
@pytest.mark.parametrize("tag, at, value, msg", [
    (b"CAMK", 8, math.nan, r"fx: expected a finite positive value, found nan"),
    (b"CAMK", 8, math.inf, r"fx: expected a finite positive value, found inf"),
    (b"CAMK", 16, -1.0, r"fy: expected a finite positive value, found -1"),
    (b"CAMK", 24, math.inf, r"cx: expected a finite value, found inf"),
    (b"CAMK", 32, math.nan, r"cy: expected a finite value, found nan"),
    (b"CAMK", 0, 0, r"width: expected 1 <= width <= 1048575, found 0"),
    (b"CAMK", 0, 2 ** 31, r"width: expected 1 <= width <= 1048575, found 2147483648"),
    (b"CAMK", 4, 2 ** 20, r"height: expected 1 <= height <= 1048575, found 1048576"),
    (b"LMKS", 16, 0, r"max_features: expected 1 <= max_features <= 16777216, found 0"),
    (b"LMKS", 16, 2 ** 24 + 1, r"max_features: expected 1 <= max_features <= 16777216, found 16777217"),
    (b"LMKS", 16, 2 ** 31, r"max_features: expected 1 <= max_features <= 16777216, found 2147483648"),
    (b"LMKS", 20, 1e39, r"centre x: expected \|centre\| within float32's range, found 1e\+39"),
    (b"LMKS", 28, math.nan, r"centre y: expected a finite value, found nan"),
    (b"LMKS", 12, 2, r"feature: expected a real-valued kind"),
    (b"LMKS", 12, 99, r"feature: expected a real-valued kind"),
    (b"LMKS", 8, 3, r"m: expected 2 \(the 'LMPQ' codebook's\), found 3"),
    (b"LMKS", 0, 3, r"version: expected 1 <= version <= 2, found 3"),
    (b"LMPQ", 8, 0, r"ks: expected 1 <= ks <= 256, found 0"),
    (b"LMPQ", 0, 2, r"version: expected 1 <= version <= 1, found 2"),
])
def test_landmark_rules_are_refused_at_load_with_the_field(plain, tag, at, value, msg):
    data = with_sections(plain, _mutated(tag, at, value))
    where = bodies(data)[tag] + at
    with pytest.raises(sasse.FormatError, match=rf"^t: byte {where}: '{tag.decode()}' section: {msg}") as e:
        loads(data)
    assert e.value.offset == where


def test_landmark_values_are_checked_one_by_one(plain):
    body = bytearray(lmks())
    struct.pack_into("<e", body, 44 + 2 * 7, math.inf)               # landmark 2, y
    data = with_sections(plain, [(b"CAMK", camk()), (b"LMPQ", lmpq()), (b"LMKS", bytes(body))])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'LMKS'] + 58}: 'LMKS' section: position 2: "
                                                r"expected a finite float16"):
        loads(data)
    body = bytearray(lmks())
    body[-1] = 4                                                      # ks = 4
    data = with_sections(plain, [(b"CAMK", camk()), (b"LMPQ", lmpq()), (b"LMKS", bytes(body))])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'LMKS'] + len(body) - 1}: 'LMKS' section: code "
                                                r"of landmark 4: expected a code < ks = 4, found 4"):
        loads(data)
    pq = bytearray(lmpq())
    struct.pack_into("<e", pq, 16 + 2 * 3, math.nan)
    data = with_sections(plain, [(b"LMPQ", bytes(pq))])              # checked without an LMKS too
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'LMPQ'] + 22}: 'LMPQ' section: centroid value 3"):
        loads(data)
    data = with_sections(plain, [(b"LMPQ", lmpq()), (b"LMKS", lmks())])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'LMKS'] - 16}: 'LMKS' section: expected a "
                                                r"'CAMK' section beside it, found none"):
        loads(data)
    data = with_sections(plain, [(b"CAMK", camk()[:-1])])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'CAMK'] - 8}: 'CAMK' section length: expected 40 "
                                                r"bytes \(version 1\) or 20 \+ 8 p bytes \(version 2\), found 39"):
        loads(data)


# ------------------------------------------------------------------ descriptor sections
@pytest.mark.parametrize("tag, body, at, msg", [
    (b"VLAD", vlad(maxf=2 ** 24 + 1), 16, r"max_features: expected 0 <= max_features <= 16777216, found 16777217"),
    (b"VLAD", vlad(local=7), 12, r"local feature kind: expected 0 \(sift\)"),
    (b"VLAD", vlad(), -8, r"length: expected 24 \+ 4 K D = 1048 bytes, found 56"),
    (b"VLAD", vlad(K=1, Dl=128, local=2, maxf=10), 4, r"D: expected 256 \(the length of local feature orb\), "
                                                      r"found 128"),
    (b"FISH", fish(Dl=128, local=3), 4, r"D: expected 488 \(the length of local feature akaze\), found 128"),
    (b"VLAD", vlad(levels=0), 20, r"orb_levels: expected 1 <= orb_levels <= 32, found 0"),
    (b"VLAD", vlad(K=1, Dl=256, local=2, maxf=0, levels=8), 16, r"max_features: expected >= 1 for orb, found 0"),
    (b"VLAD", vlad(local=1, maxf=100, levels=4), 20, r"orb_levels: expected 8 for rootsift \(it applies to orb "
                                                    r"only\), found 4"),
    (b"FISH", fish()[:24] + struct.pack("<f", 0.0) + fish()[28:], 24, r"weight 0: expected a finite positive float32"),
    (b"FISH", fish()[:-4] + struct.pack("<f", -1.0), 24 + 4 * 257 - 4, r"variance 127: expected a finite positive"),
])
def test_descriptor_rules_are_refused_at_load(plain, tag, body, at, msg):
    if tag == b"VLAD" and at == -8:
        body = body[:56]
    data = with_sections(plain, [(tag, body)])
    sep = " " if at == -8 else ": "
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[tag] + at}: '{tag.decode()}' section{sep}{msg}"):
        loads(data)


def test_descriptor_sections_agree_with_the_header(plain):
    data = with_sections(plain, [(b"VLAD", vlad(K=3))])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'VLAD']}: 'VLAD' section: K D: expected the "
                                                r"model's d = 256, found 384"):
        loads(data)
    data = with_sections(plain, [(b"VLAD", vlad()), (b"FISH", fish())])
    with pytest.raises(sasse.FormatError, match=r"'FISH' section: expected one descriptor section, found 'VLAD' too"):
        loads(data)
    b = bytearray(plain)
    b[26] = 1                                                         # descriptor kind vlad, no VLAD section
    with pytest.raises(sasse.FormatError, match=r"byte 26: descriptor kind: expected a 'VLAD' section for kind 1"):
        loads(refix(b))
    data = with_sections(plain, [(b"VLAD", vlad(K=1, Dl=256, local=2, maxf=100)), (b"LOCF", locf(local=0))])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'LOCF'] + 4}: 'LOCF' section: local: expected the "
                                                r"descriptor section's kind 2, found 0"):
        loads(data)
    data = with_sections(plain, [(b"VLAD", vlad()), (b"LOCF", locf(octaves=9))])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'LOCF'] + 8}: 'LOCF' section: octaves: expected "
                                                r"1 <= octaves <= 8 for sift"):
        loads(data)
    loads(with_sections(plain, [(b"VLAD", vlad()), (b"LOCF", locf(octaves=5))]))


# ------------------------------------------------------------------ STAT
def test_stat_section_is_parsed_in_cpp(plain, est):
    L = est.label_dim_
    m = loads(with_sections(plain, [(b"STAT", stat_body(L=L))]))
    st = _core.stat_section(m)
    assert st["header"]["params"] == {"r": 4} and st["header"]["n"] == [10] and st["header"]["k"] == 1
    np.testing.assert_array_equal(st["arrays"]["0.Sxy"], np.arange(D * L, dtype="<f8").reshape(D, L))
    assert st["arrays"]["labels"].dtype == np.dtype("<u2")
    data = with_sections(plain, [(b"STAT", stat_body(L=L, drop="0.qq"))])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'STAT'] + 16}: 'STAT' section: JSON header: "
                                                r"arrays: expected an array '0.qq', found none"):
        loads(data)
    data = with_sections(plain, [(b"STAT", stat_body(L=L, J_extra=10 ** 9))])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'STAT'] + 8}: 'STAT' section: JSON length"):
        loads(data)
    data = with_sections(plain, [(b"STAT", stat_body(L=L, shapes={"0.mean_x": (16, 16)}))])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'STAT'] + 16}: 'STAT' section: JSON header: "
                                                r"array 0.mean_x: expected shape \(256\), found \(16, 16\)"):
        loads(data)
    sxx = np.arange(D * (D + 1) // 2, dtype=float)
    sxx[3] = np.nan
    body = stat_body(L=L, values={"0.Sxx": sxx})
    data = with_sections(plain, [(b"STAT", body)])
    head_end = 16 + struct.unpack_from("<Q", body, 8)[0]
    names = [a[0] for a in json.loads(body[16:head_end])["arrays"]]
    sizes = {"centers": 8 * D, "router": 0, "labels": 24, "0.mean_x": 8 * D, "0.mean_y": 8 * L}
    at = head_end + (-head_end % 8) + sum(sizes[n] for n in names[:names.index("0.Sxx")]) + 8 * 3
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'STAT'] + at}: 'STAT' section: array 0.Sxx "
                                                r"value 3: expected a finite float64"):
        loads(data)
    labels = np.zeros(10)
    labels[6] = 1                                                     # k = 1
    data = with_sections(plain, [(b"STAT", stat_body(L=L, values={"labels": labels}))])
    with pytest.raises(sasse.FormatError, match=r"'STAT' section: label 6: expected a part < k = 1, found 1"):
        loads(data)
    data = with_sections(plain, [(b"STAT", stat_body(d=D + 1, L=L))])
    with pytest.raises(sasse.FormatError, match=rf"byte {bodies(data)[b'STAT'] + 16}: 'STAT' section: k, d: expected "
                                                r"the model's 1, 256, found 1, 257"):
        loads(data)


# ------------------------------------------------------------------ reserved bytes
@pytest.mark.parametrize("at", [45, 52, 59])
def test_reserved_header_bytes_are_refused_where_the_minor_says_zero(plain, at):
    b = bytearray(plain)
    b[at] = 7
    with pytest.raises(sasse.FormatError, match=rf"^t: byte {at}: reserved header byte {at}: expected 0 in format "
                                                r"1\.2, found 7"):
        loads(refix(b))
    struct.pack_into("<H", b, 6, 3)                                   # a newer minor may use them
    m = loads(refix(b))
    np.testing.assert_array_equal(m.predict_batch(np.eye(3, D, dtype=np.float32)),
                                  loads(plain).predict_batch(np.eye(3, D, dtype=np.float32)))


@pytest.mark.parametrize("minor, at", [(0, 27), (0, 44), (1, 44)])
def test_bytes_reserved_in_older_minors_are_refused_there(plain, minor, at):
    """Byte 27 (the decoder from 1.1 on) is reserved in 1.0, byte 44 (the rotation from
    1.2 on) up to 1.1: nonzero there is refused, not read as a decoder or a rotation."""
    b = bytearray(plain)
    b[at] = 1
    struct.pack_into("<H", b, 6, minor)
    with pytest.raises(sasse.FormatError, match=rf"^t: byte {at}: reserved header byte {at}: expected 0 in format "
                                                rf"1\.{minor}, found 1"):
        loads(refix(b))
    struct.pack_into("<H", b, 6, 2)                                   # 1.2 reads both bytes
    assert loads(refix(b)).num_parts == 1


def test_part_reserved_field_is_refused_where_the_minor_says_zero(plain):
    b = bytearray(plain)
    at = bodies(plain)[b"PART"] + 12
    struct.pack_into("<I", b, at, 1)
    with pytest.raises(sasse.FormatError, match=rf"^t: byte {at}: part reserved field: expected 0 in format 1\.2, "
                                                r"found 1"):
        loads(refix(b))
    struct.pack_into("<H", b, 6, 3)
    assert loads(refix(b)).num_parts == 1


# ------------------------------------------------------------------ rewrite without sections
def test_without_sections_keeps_every_other_byte(plain):
    data = with_sections(plain, [(b"ABCD", b"a" * 5), (b"WXYZ", b"w" * 8)])
    got = _core.without_sections(data, ["ABCD"])
    assert got == with_sections(plain, [(b"WXYZ", b"w" * 8)])        # the independent writer's file
    assert [t for t, *_ in _core.list_sections(data)] == ["PART", "ABCD", "WXYZ"]
    assert _core.list_sections(data)[1][2] == bodies(data)[b"ABCD"] - 16
    with pytest.raises(ValueError, match="cannot drop section 'PART'"):
        _core.without_sections(data, ["PART"])
    with pytest.raises(sasse.FormatError, match="payload checksum mismatch"):
        _core.without_sections(data[:-1] + b"\1", ["ABCD"])


def test_without_sections_removes_a_body_its_parser_refuses(plain, est):
    """STAT and LMPL bodies the reader refuses (NaN statistics, a version 2, garbage, an
    LMPL without its map) are removed by their framing alone, every other byte kept; a
    kept section's damage is the load's error, and the result is loaded whole."""
    L = est.label_dim_
    nan = np.arange(D * (D + 1) // 2, dtype=float)
    nan[0] = np.nan
    for stat, pool in ((stat_body(L=L, values={"0.Sxx": nan}), b"\1\0\0\0" * 5),
                       (b"\2" + stat_body(L=L)[1:], bytes(range(40)))):
        data = with_sections(plain, [(b"STAT", stat), (b"LMPL", pool)])
        with pytest.raises(sasse.FormatError, match="'STAT' section"):
            loads(data)
        assert _core.without_sections(data, ["STAT", "LMPL"], "t") == plain
    with pytest.raises(sasse.FormatError) as alone:
        loads(with_sections(plain, [(b"CAMK", camk(w=0))]))
    with pytest.raises(sasse.FormatError) as e:
        _core.without_sections(with_sections(plain, [(b"CAMK", camk(w=0)), (b"LMPL", b"junk")]), ["LMPL"], "t")
    assert str(e.value) == str(alone.value) and "'CAMK' section" in str(e.value)
    mapped = with_sections(plain, [(b"CAMK", camk()), (b"LMPQ", lmpq()), (b"LMKS", lmks())])
    loads(mapped)
    with pytest.raises(sasse.FormatError, match=r"^t: byte \d+: 'LMKS' section"):
        _core.without_sections(mapped, ["LMPQ"], "t")       # the map without its codebook


def test_the_padding_inside_stat_is_there_and_zero(plain, est):
    """After the JSON header and after each array (the labels: 10 u2, 4 bytes of padding)."""
    body = bytearray(stat_body(L=est.label_dim_))
    head_end = 16 + struct.unpack_from("<Q", body, 8)[0]
    at = head_end + (-head_end % 8) + 8 * D + 20                   # centers (1, D), router (0, D + 1), labels
    body[at + 1] = 7
    data = with_sections(plain, [(b"STAT", bytes(body))])
    with pytest.raises(sasse.FormatError, match=rf"^t: byte {bodies(data)[b'STAT'] + at + 1}: 'STAT' section: "
                                                r"padding byte after array labels: expected 0, found 7"):
        loads(data)


# ------------------------------------------------------------------ saves validate every section
def _md5(p):
    return hashlib.md5(p.read_bytes()).hexdigest()


@pytest.mark.parametrize("extra", [
    [(b"VLAD", vlad(levels=0))],
    [(b"FISH", fish()[:-4] + struct.pack("<f", -1.0))],
    [(b"VLAD", vlad()), (b"LOCF", locf(downscale=3))],
    [(b"LKND", lknd([(5, 8, False, "x")]))],
    [(b"CAMK", camk(fx=math.nan)), (b"LMPQ", lmpq()), (b"LMKS", lmks())],
    [(b"CAMK", camk()), (b"LMPQ", lmpq()[:-2]), (b"LMKS", lmks())],
    [(b"CAMK", camk()), (b"LMPQ", lmpq()), (b"LMKS", lmks(maxf=0))],
    [(b"STAT", stat_body(drop="router"))],
], ids=["VLAD", "FISH", "LOCF", "LKND", "CAMK", "LMPQ", "LMKS", "STAT"])
def test_a_bad_section_never_replaces_a_good_file(tmp_path, est, extra):
    path = tmp_path / "m.sasse"
    model_io.save(est, path)
    before = _md5(path)
    with pytest.raises(ModelSaveError, match=r"not saved: the encoded file would not load: .*byte \d+: '[A-Z]{4}' "
                                             r"section") as e:
        model_io.save(est, path, extra_sections=[(t, b, 0) for t, b in extra])
    assert e.value.cause == "unloadable"
    assert _md5(path) == before and model_io.load(path).num_parts == 1


def _good_map(rng, fx=525.0, width=640):
    from sasse.landmarks import LandmarkMapData
    from sasse.landmarks.pq import encode_pq, train_pq

    P = rng.uniform(-3, 3, size=(30, 3))
    Dsc = rng.normal(size=(30, 16)).astype(np.float32)
    C = train_pq(Dsc, 4, 4)
    return LandmarkMapData.from_arrays(P, encode_pq(C, Dsc), C, {"fx": fx, "fy": 525.0, "cx": 319.5, "cy": 239.5,
                                                                  "width": width, "height": 480})


@pytest.mark.parametrize("bad, msg", [
    ({"fx": math.nan}, r"'CAMK' section: camera fx: PINHOLE parameter fx must be finite, got nan"),
    ({"width": 0}, r"'CAMK' section: width: expected 1 <= width <= 1048575, found 0"),
])
def test_set_landmarks_that_raises_leaves_the_localizer_as_it_was(tmp_path, est, bad, msg):
    from sasse import Localizer

    loc = Localizer(est)
    rng = np.random.default_rng(1)
    good = _good_map(rng)
    loc.set_landmarks(good)
    core = loc._landmark_core
    path = loc.save(tmp_path / "m.sasse")
    with pytest.raises(sasse.FormatError, match=msg):
        loc.set_landmarks(_good_map(rng, **bad))
    assert loc.landmarks is good and loc._landmark_core is core      # nothing attached
    loc.save(path)                                                   # the next save writes the good map
    np.testing.assert_array_equal(Localizer.load(path).landmarks.codes, good.codes)
    # a bad map put in place by hand is stopped by the save's read-back
    loc.landmarks = _good_map(rng, **bad)
    after = _md5(path)
    with pytest.raises(ModelSaveError, match=msg):
        loc.save(path)
    assert _md5(path) == after and len(Localizer.load(path).landmarks) == 30


def test_vlad_encoder_refuses_the_settings_the_reader_refuses():
    C = np.ones((2, 256), np.float32)
    with pytest.raises(ValueError, match=r"max_features: expected >= 1 for orb, found 0"):
        _core.VladEncoder(C, local=2)
    with pytest.raises(ValueError, match=r"orb_levels: expected 8 for sift \(it applies to orb only\), found 4"):
        _core.VladEncoder(C, local=0, orb_levels=4)
    enc = _core.VladEncoder(C, local=2, max_features=50, orb_levels=4)
    assert _core.VladEncoder.from_section(enc.to_section()).orb_levels == 4


def test_set_codebook_that_raises_keeps_the_previous_codebook():
    from sasse.features import VLAD

    v = VLAD().set_codebook(np.ones((2, 4)))
    bad = np.ones((2, 4))
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"codebook must be finite"):
        v.set_codebook(bad)
    with pytest.raises(ValueError, match=r"codebook must have shape \(K, D\) with K, D in \[1, 65536\], got \(0, 4\)"):
        v.set_codebook(np.ones((0, 4)))
    np.testing.assert_array_equal(v.codebook_, np.ones((2, 4), np.float32))
    with pytest.raises(ValueError, match=r"codebook must be finite"), np.errstate(over="ignore"):
        VLAD().set_codebook(np.full((1, 2), 1e39))                 # overflows float32


def test_section_padding_is_zero_and_present_where_the_minor_says_so(plain):
    data = with_sections(plain, [(b"ABCD", b"abc")])                 # 5 bytes of padding
    at = bodies(data)[b"ABCD"] + 3
    b = bytearray(data)
    b[at + 2] = 9
    with pytest.raises(sasse.FormatError, match=rf"^t: byte {at + 2}: section 'ABCD' padding byte: expected 0, found 9$"):
        loads(refix(b))
    cut = bytearray(data[:-5])                                       # the last section without its padding
    struct.pack_into("<Q", cut, 32, len(cut) - HDR)
    with pytest.raises(sasse.FormatError, match=rf"^t: byte {at}: section 'ABCD' padding: expected 5 zero bytes to the "
                                                r"next multiple of 8, found 0$"):
        loads(refix(cut))
    for f in (b, cut):                                               # a newer minor may use them
        struct.pack_into("<H", f, 6, 3)
        assert loads(refix(f)).extra_sections["ABCD"] == b"abc"
