"""The .sasse model file v1 (docs/model-format.md): golden file, round trips, and the
reader's refusal of every corrupt, truncated, inconsistent or unsupported input.

Corrupt inputs are built from real files; where a structural check must be the one
that fires, both CRC-32s (and the payload size) are recomputed with ``zlib.crc32`` as
the spec defines them, so the checksums do not mask the check under test.
"""
import errno
import json
import os
import re
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

import sasse
from sasse import _core, model_io
from sasse.estimator import SASSE
from sasse.evaluation import summarize
from sasse.synthetic import make_scene

DATA = Path(__file__).parent / "data"
GOLDEN = DATA / "golden_v1.sasse"
GOLDEN_EXPECTED = DATA / "golden_v1_expected.npz"
HDR = 64
SRC = "<test>"


# --------------------------------------------------------------------- helpers
def from_bytes(data, source=SRC):
    return _core.Model.from_bytes(bytes(data), source)


def refused(data, pattern, offset=None, source=SRC):
    """``from_bytes(data)`` raises exactly sasse.FormatError matching ``pattern``."""
    with pytest.raises(sasse.FormatError, match=pattern) as info:
        from_bytes(data, source)
    e = info.value
    assert type(e) is sasse.FormatError
    assert isinstance(e, ValueError)
    assert e.source == source
    assert str(e).startswith(f"{source}: byte {e.offset}: "), str(e)
    if offset is not None:
        assert e.offset == offset, str(e)
    return e


def fix_crcs(buf, payload_size=False):
    """Recompute the payload CRC (bytes [64, end)), then the header CRC (bytes [0, 60)).

    ``payload_size=True`` also rewrites the payload size field to ``len - 64``.
    """
    b = bytearray(buf)
    assert len(b) >= HDR
    if payload_size:
        struct.pack_into("<Q", b, 32, len(b) - HDR)
    struct.pack_into("<I", b, 40, zlib.crc32(bytes(b[HDR:])))
    struct.pack_into("<I", b, 60, zlib.crc32(bytes(b[:60])))
    return bytes(b)


def set_u(buf, offset, fmt, value, fix=True):
    b = bytearray(buf)
    struct.pack_into(fmt, b, offset, value)
    return fix_crcs(b) if fix else bytes(b)


def parse(buf):
    """(header bytes, [[tag, flags, body], ...], [section offsets]) of a valid file."""
    n = struct.unpack_from("<I", buf, 28)[0]
    pos, secs, offsets = HDR, [], []
    for _ in range(n):
        tag = bytes(buf[pos:pos + 4])
        flags, length = struct.unpack_from("<IQ", buf, pos + 4)
        secs.append([tag, flags, bytes(buf[pos + 16:pos + 16 + length])])
        offsets.append(pos)
        pos += 16 + length + (-length) % 8
    assert pos == len(buf)
    return bytes(buf[:HDR]), secs, offsets


def assemble(head, secs, *, num_sections=None, lengths=None, trailing=b""):
    """A file from a header and sections, with consistent counts, size and CRCs.

    ``lengths`` maps a section index to the length to declare (instead of the body's);
    ``num_sections`` overrides the section count.  Returns (bytes, section offsets).
    """
    lengths = lengths or {}
    payload, offsets = bytearray(), []
    for i, (tag, flags, body) in enumerate(secs):
        offsets.append(HDR + len(payload))
        payload += struct.pack("<4sIQ", tag, flags, lengths.get(i, len(body)))
        payload += body + b"\0" * ((-len(body)) % 8)
    payload += trailing
    h = bytearray(head)
    struct.pack_into("<I", h, 28, len(secs) if num_sections is None else num_sections)
    struct.pack_into("<Q", h, 32, len(payload))
    return fix_crcs(bytes(h) + bytes(payload)), offsets


def set_part_field(body, field, value):
    """PART body header fields: 0 index, 1 r, 2 L, 3 reserved."""
    b = bytearray(body)
    struct.pack_into("<I", b, 4 * field, value)
    return bytes(b)


def part_length(d, r, L, wbytes):
    return 16 + (d * r + r * L) * wbytes + 4 * (r + L) + 168


def assert_valid_poses(P, n):
    assert P.shape == (n, 7)
    assert np.isfinite(P).all()
    np.testing.assert_allclose(np.linalg.norm(P[:, :4], axis=1), 1.0, atol=1e-6)


@pytest.fixture(scope="module")
def golden():
    return GOLDEN.read_bytes()


@pytest.fixture(scope="module")
def fitted(small_scene):
    """fitted(encoding, bits, k) -> a SASSE fitted on the small scene (cached)."""
    cache = {}

    def get(encoding, bits, k):
        key = (encoding, bits, k)
        if key not in cache:
            cache[key] = SASSE(r=10, n_clusters=k, encoding=encoding, precision=bits,
                               random_state=0).fit(small_scene.X_train, small_scene.poses_train)
        return cache[key]

    return get


@pytest.fixture(scope="module")
def queries(small_scene):
    return np.ascontiguousarray(small_scene.X_test, dtype=np.float32)


@pytest.fixture(scope="module")
def gray3(fitted):
    """A k = 3, gray-8, float32 model file (d = 64, L = 56, r = 10)."""
    est = fitted("gray", 8, 3)
    return est, model_io.encode_model(est.export_arrays("float32"), {"note": "gray3"})


@pytest.fixture(scope="module")
def cont1(fitted):
    """A k = 1, continuous, float16 model file (d = 64, L = 7, r = 7)."""
    est = fitted("continuous", 16, 1)
    return est, model_io.encode_model(est.export_arrays("float16"), {"note": "cont1"})


# ---------------------------------------------------------------- 1. golden file
def test_golden_v1_still_loads_and_predicts(golden):
    expected = np.load(GOLDEN_EXPECTED)
    X, poses = expected["X"], expected["poses"]
    model = sasse.Model.load(GOLDEN)
    assert (model.encoding, model.bits, model.storage, model.num_parts, model.dim) == \
        ("ieee", 16, "float16", 2, X.shape[1])
    np.testing.assert_array_equal(model.predict_batch(X), poses)
    np.testing.assert_array_equal(from_bytes(golden).predict_batch(X), poses)
    meta = model.metadata
    assert meta["library"] == "sasse"
    assert meta["dataset"] == "synthetic-seed7"
    assert json.loads(model.metadata_json) == meta
    assert model.extra_sections == {}


# ---------------------------------------------------------------- 2. round trips
@pytest.mark.parametrize("dtype", ["float32", "float16"])
@pytest.mark.parametrize("k", [1, 3])
@pytest.mark.parametrize("encoding,bits", [("ieee", 16), ("gray", 8), ("continuous", 0), ("thermometer", 24)],
                         ids=["ieee16", "gray8", "continuous", "thermometer24"])
def test_round_trip_is_exact(fitted, queries, tmp_path, encoding, bits, k, dtype):
    est = fitted(encoding, bits or 16, k)
    path = est.save(tmp_path / "m.sasse", dtype=dtype)
    model = sasse.Model.load(path)
    assert (model.encoding, model.bits, model.storage, model.num_parts, model.dim) == \
        (encoding, bits, dtype, k, queries.shape[1])

    ref = est.core_model(dtype)
    parts, scores = model.decision_batch(queries)
    ref_parts, ref_scores = ref.decision_batch(queries)
    if k > 1:
        assert np.unique(ref_parts).size > 1  # the router really routes
    np.testing.assert_array_equal(parts, ref_parts)
    np.testing.assert_array_equal(scores, ref_scores)
    np.testing.assert_array_equal(model.predict_batch(queries), ref.predict_batch(queries))
    assert model.storage_bytes() == ref.storage_bytes()

    data = path.read_bytes()
    _, secs, _ = parse(data)
    (meta_body,) = [body for tag, _, body in secs if tag == b"META"]
    meta_section = 16 + len(meta_body) + (-len(meta_body)) % 8
    overhead = len(data) - (est.storage_bytes(dtype)["total"] + meta_section)
    assert 0 <= overhead <= 1024, overhead


# ------------------------------------------------------ 3. float16 vs float32
@pytest.mark.slow
def test_float16_file_is_as_accurate_as_float32(scene, tmp_path):
    est = SASSE(r=50, n_clusters=4, random_state=0).fit(scene.X_train, scene.poses_train)
    X = np.ascontiguousarray(scene.X_test, dtype=np.float32)
    res, size = {}, {}
    for dtype in ("float32", "float16"):
        path = est.save(tmp_path / f"{dtype}.sasse", dtype=dtype)
        size[dtype] = path.stat().st_size
        res[dtype] = summarize(sasse.Model.load(path).predict_batch(X), scene.poses_test)
    print()
    for dtype in ("float32", "float16"):
        print(f"{dtype}: median {res[dtype]['median_t_m']:.4f} m, "
              f"{res[dtype]['median_r_deg']:.3f} deg, file {size[dtype]} bytes")
    assert size["float16"] < size["float32"]
    for key in ("median_t_m", "median_r_deg"):
        a, b = res["float32"][key], res["float16"][key]
        rel = abs(a - b) / a
        print(f"{key}: relative difference {rel:.4%}")
        assert rel < 0.05, (key, a, b)


# ---------------------------------------------------------------- 4. truncation
def test_every_truncation_is_refused(golden):
    n = len(golden)
    payload = n - HDR
    refused(golden[:0], r"^<test>: byte 0: empty file: expected a 64-byte header$", 0)
    for size in range(1, n):
        if size < 4:
            pattern, at = rf"truncated magic: expected 4 bytes, found {size}$", 0
        elif size < 8:
            at = 4 if size < 6 else 6
            pattern = rf"truncated header \(format version\): expected 2 bytes, found {size - at}$"
        elif size < HDR:
            pattern, at = rf"truncated header: expected 56 bytes, found {size - 8}$", 8
        else:
            pattern = (rf"payload size: header says {payload} bytes, file holds {size - HDR} "
                       r"\(truncated file\)$")
            at = 32
        refused(golden[:size], pattern, at)


# ------------------------------------------- 5. magic, version, sections, CRCs
@pytest.mark.parametrize("magic,shown", [(b"SASX", "SASX"), (b"sass", "sass"),
                                         (b"\x00ASS", r"\\x00ASS"), (b"PK\x03\x04", r"PK\\x03\\x04")])
def test_bad_magic(golden, magic, shown):
    refused(magic + golden[4:], rf'^<test>: byte 0: bad magic: expected "SASS", found "{shown}"$', 0)


@pytest.mark.parametrize("major", [0, 2, 65535])
def test_other_major_version_is_refused(golden, major):
    # The reader checks the major version before the header CRC (format.cpp and the
    # spec's order): with the CRC fixed the version check is the only possible failure,
    # and with a stale CRC it still fires first.
    pattern = rf"^<test>: byte 4: unsupported format version {major}\.0: this reader supports 1\.x$"
    refused(set_u(golden, 4, "<H", major), pattern, 4)
    refused(set_u(golden, 4, "<H", major, fix=False), pattern, 4)


def test_newer_minor_with_unknown_optional_section_loads(fitted, queries, golden):
    est = fitted("gray", 8, 3)
    body = bytes(range(37))
    data = model_io.encode_model(est.export_arrays("float32"), {"x": 1},
                                 extra_sections=[(b"XTRA", body, 0)], version=(1, 7))
    assert struct.unpack_from("<HH", data, 4) == (1, 7)
    model = from_bytes(data)
    assert model.extra_sections == {"XTRA": body}
    assert model.metadata == {"x": 1}
    np.testing.assert_array_equal(model.predict_batch(queries),
                                  est.core_model("float32").predict_batch(queries))
    # A bare minor bump of the golden file also loads and predicts the same.
    expected = np.load(GOLDEN_EXPECTED)
    np.testing.assert_array_equal(from_bytes(set_u(golden, 6, "<H", 3)).predict_batch(expected["X"]),
                                  expected["poses"])


@pytest.mark.parametrize("flags", [1, 3, 0xFFFFFFFF])
def test_unknown_required_section_is_refused(fitted, flags):
    est = fitted("gray", 8, 3)
    data = model_io.encode_model(est.export_arrays("float32"), None,
                                 extra_sections=[(b"NEW!", b"\1" * 12, flags)], version=(1, 1))
    _, secs, offsets = parse(data)
    assert secs[-1][0] == b"NEW!"
    refused(data, rf"^<test>: byte {offsets[-1]}: unknown required section 'NEW!' \(flags {flags}\): "
            r"written by a newer sasse$", offsets[-1])


@pytest.mark.slow
def test_flipped_payload_byte_fails_the_payload_checksum(golden):
    stored = struct.unpack_from("<I", golden, 40)[0]
    for i in range(HDR, len(golden)):
        b = bytearray(golden)
        b[i] ^= 0x01 << (i % 8)
        computed = zlib.crc32(bytes(b[HDR:]))
        refused(b, rf"^<test>: byte 40: payload checksum mismatch: expected 0x{stored:08x} \(stored\), "
                rf"computed 0x{computed:08x}$", 40)


def test_flipped_header_byte_fails_the_header_checksum(golden):
    for i in range(HDR):
        b = bytearray(golden)
        b[i] ^= 0x10
        if i < 4:
            refused(b, r"bad magic", 0)
        elif i < 6:
            refused(b, r"unsupported format version", 4)
        else:
            stored = struct.unpack_from("<I", b, 60)[0]
            computed = zlib.crc32(bytes(b[:60]))
            refused(b, rf"^<test>: byte 60: header checksum mismatch: expected 0x{stored:08x} "
                    rf"\(stored\), computed 0x{computed:08x}$", 60)


# ------------------------------------------------- 6. every single-byte error
def test_every_single_byte_error_is_detected(golden):
    masks = (0x01, 0x80, 0xFF)
    mutations = raised = 0
    for i in range(len(golden)):
        for mask in masks:
            b = bytearray(golden)
            b[i] ^= mask
            mutations += 1
            try:
                from_bytes(b)
            except sasse.FormatError:
                raised += 1
    assert mutations == 3 * len(golden)
    assert raised == mutations


# --------------------------------------- 7. dimensions against section sizes
def test_helpers_rebuild_a_valid_file(gray3, cont1):
    for est, data in (gray3, cont1):
        head, secs, _ = parse(data)
        assert assemble(head, secs)[0] == data
        assert fix_crcs(data, payload_size=True) == data
        from_bytes(data)


def test_part_length_must_match_d_r_L(gray3, cont1):
    for (est, data), d, L, w in ((gray3, 64, 56, 4), (cont1, 64, 7, 2)):
        head, secs, _ = parse(data)
        j = [t for t, _, _ in secs].index(b"PART")
        r = struct.unpack_from("<I", secs[j][2], 4)[0]
        want = part_length(d, r, L, w)
        assert len(secs[j][2]) == want
        for delta in (-8, -1, 4, 8):
            s = [list(x) for x in secs]
            s[j][2] = s[j][2] + b"\0" * delta if delta > 0 else s[j][2][:delta]
            bad, off = assemble(head, s)
            refused(bad, rf"^<test>: byte {off[j] + 8}: section 'PART' length: expected {want} bytes "
                    rf"for d = {d}, r = {r}, L = {L}, found {want + delta}$", off[j] + 8)
        # An r that is in range but disagrees with the body is a length error too.
        s = [list(x) for x in secs]
        s[j][2] = set_part_field(s[j][2], 1, r - 1)
        bad, off = assemble(head, s)
        refused(bad, rf"section 'PART' length: expected {part_length(d, r - 1, L, w)} bytes for "
                rf"d = {d}, r = {r - 1}, L = {L}, found {want}$", off[j] + 8)


@pytest.mark.parametrize("r_bad", ["zero", "L+1", "huge"])
def test_part_r_out_of_range(gray3, r_bad):
    head, secs, _ = parse(gray3[1])
    j = [t for t, _, _ in secs].index(b"PART")
    r = {"zero": 0, "L+1": 57, "huge": 0xFFFFFFFF}[r_bad]
    secs[j][2] = set_part_field(secs[j][2], 1, r)
    bad, off = assemble(head, secs)
    refused(bad, rf"^<test>: byte {off[j] + 16 + 4}: part r: expected 1 <= r <= 56, found {r}$",
            off[j] + 20)


def test_part_label_dim_must_match_header(gray3):
    head, secs, _ = parse(gray3[1])
    j = [t for t, _, _ in secs].index(b"PART")
    secs[j][2] = set_part_field(secs[j][2], 2, 63)
    bad, off = assemble(head, secs)
    refused(bad, r"part label dim: expected 56, found 63$", off[j] + 24)


@pytest.mark.parametrize("index", [3, 4, 0xFFFFFFFF])
def test_part_index_out_of_range(gray3, index):
    head, secs, _ = parse(gray3[1])
    j = [t for t, _, _ in secs].index(b"PART") + 1
    secs[j][2] = set_part_field(secs[j][2], 0, index)
    bad, off = assemble(head, secs)
    refused(bad, rf"^<test>: byte {off[j] + 16}: part index: expected < 3, found {index}$", off[j] + 16)


def test_duplicate_part(gray3):
    head, secs, _ = parse(gray3[1])
    tags = [t for t, _, _ in secs]
    first = tags.index(b"PART")
    secs[first + 2][2] = set_part_field(secs[first + 2][2], 0, 1)  # parts 0, 1, 1
    bad, off = assemble(head, secs)
    refused(bad, rf"^<test>: byte {off[first + 2] + 16}: duplicate part 1$", off[first + 2] + 16)


@pytest.mark.parametrize("drop", [0, 1, 2])
def test_missing_part(gray3, drop):
    head, secs, _ = parse(gray3[1])
    first = [t for t, _, _ in secs].index(b"PART")
    del secs[first + drop]
    bad, _ = assemble(head, secs)
    refused(bad, rf"^<test>: byte {len(bad)}: missing 'PART' section for part {drop}$", len(bad))


def test_missing_only_part_of_k1_model(cont1):
    head, secs, _ = parse(cont1[1])
    secs = [s for s in secs if s[0] != b"PART"]
    bad, _ = assemble(head, secs)
    refused(bad, r"missing 'PART' section for part 0$", len(bad))


def test_router_in_k1_model_is_refused(cont1):
    head, secs, _ = parse(cont1[1])
    rout = [b"ROUT", 1, b"\0" * (65 * 2)]
    for at in (0, len(secs)):
        s = [list(x) for x in secs]
        s.insert(at, list(rout))
        bad, off = assemble(head, s)
        refused(bad, rf"^<test>: byte {off[at]}: 'ROUT' section in a model with one part$", off[at])


def test_missing_router_for_k3(gray3):
    head, secs, _ = parse(gray3[1])
    assert secs[0][0] == b"ROUT"
    bad, _ = assemble(head, secs[1:])
    refused(bad, rf"^<test>: byte {len(bad)}: missing 'ROUT' section for 3 parts$", len(bad))


def test_router_length_and_duplicate(gray3):
    head, secs, _ = parse(gray3[1])
    want = 2 * 65 * 4
    assert len(secs[0][2]) == want
    s = [list(x) for x in secs]
    s[0][2] = s[0][2][:-4]
    bad, off = assemble(head, s)
    refused(bad, rf"^<test>: byte {off[0] + 8}: section 'ROUT' length: expected {want} bytes for "
            rf"\(k-1\) x \(d\+1\) = 2 x 65 weights, found {want - 4}$", off[0] + 8)
    s = [list(x) for x in secs]
    s.insert(2, list(secs[0]))
    bad, off = assemble(head, s)
    refused(bad, rf"^<test>: byte {off[2]}: duplicate 'ROUT' section$", off[2])


@pytest.mark.parametrize("extra", [1, 8, 40])
def test_trailing_bytes_after_last_section(gray3, extra):
    head, secs, _ = parse(gray3[1])
    bad, _ = assemble(head, secs, trailing=b"\0" * extra)
    refused(bad, rf"^<test>: byte {len(bad) - extra}: trailing bytes after {len(secs)} sections: "
            rf"found {extra}$", len(bad) - extra)


def test_section_count_disagreeing_with_sections(gray3):
    head, secs, _ = parse(gray3[1])
    bad, off = assemble(head, secs, num_sections=len(secs) - 1)      # last section is "trailing"
    refused(bad, rf"trailing bytes after {len(secs) - 1} sections: found {len(bad) - off[-1]}$", off[-1])
    bad, _ = assemble(head, secs, num_sections=len(secs) + 1)
    refused(bad, rf"^<test>: byte {len(bad)}: truncated section header: expected 16 bytes, "
            r"found 0$", len(bad))
    bad, _ = assemble(head, secs, num_sections=0xFFFFFFFF)
    refused(bad, r"truncated section header", len(bad))


@pytest.mark.parametrize("length", [2**40, 2**64 - 1, "remaining+1"])
@pytest.mark.parametrize("which", ["ROUT", "PART", "META"])
def test_section_length_larger_than_file(gray3, which, length):
    head, secs, _ = parse(gray3[1])
    j = [t for t, _, _ in secs].index(which.encode())
    good, off = assemble(head, secs)
    remaining = len(good) - (off[j] + 16)
    declared = remaining + 1 if length == "remaining+1" else length
    bad, off = assemble(head, secs, lengths={j: declared})
    refused(bad, rf"^<test>: byte {off[j] + 8}: section '{which}' length: expected at most {remaining} "
            rf"bytes, found {declared}$", off[j] + 8)


@pytest.mark.parametrize("what,pattern", [
    ("nan W", r"invalid model content: part 0: W must be finite"),
    ("lo > hi", r"invalid model content: part 0: lo must be <= hi"),
    ("centre not unit", r"invalid model content: part 0: center quaternion must have unit norm"),
    ("nan router", r"invalid model content: router must be finite"),
])
def test_invalid_values_in_well_formed_sections(fitted, what, pattern):
    est = fitted("gray", 8, 3)
    a = est.export_arrays("float32")
    p = a["parts"][0]
    if what == "nan W":
        p["W"][3, 2] = np.nan
    elif what == "lo > hi":
        p["lo"][5] = p["hi"][5] + 1.0
    elif what == "centre not unit":
        p["center"][0] += 0.01
    else:
        a["router"][1, 7] = np.nan
    refused(model_io.encode_model(a, None), "^<test>: byte 64: " + pattern, 64)



@pytest.mark.parametrize("value", [np.inf, -np.inf, np.nan])
@pytest.mark.parametrize("row", [0, "last"])
def test_non_finite_float16_W_is_refused(fitted, value, row):
    """float16 W is widened straight into the model's rows: a non-finite half in any
    row (the first, the last) is refused with the same message as float32."""
    est = fitted("gray", 8, 3)
    a = est.export_arrays("float16")
    W = a["parts"][1]["W"]
    i = 0 if row == 0 else W.shape[0] - 1
    W[i, W.shape[1] - 1] = value
    data = model_io.encode_model(a, None)
    assert data[25] == 0                                            # storage byte: float16
    refused(data, r"^<test>: byte 64: invalid model content: part 1: W must be finite$", 64)


def test_float16_W_loads_as_numpy_widens_it(fitted):
    """The reader's widening of W, against numpy's float16 -> float32 conversion."""
    est = fitted("gray", 8, 3)
    a = est.export_arrays("float16")
    m = _core.Model.from_bytes(model_io.encode_model(a, None))
    assert len(m.parts) == len(a["parts"]) == 3
    for p, q in zip(a["parts"], m.parts):
        want = p["W"].astype(np.float16).astype(np.float32)     # numpy's widening
        np.testing.assert_array_equal(q.W, want)


# ----------------------------------------------------------- 8. absurd dims
@pytest.mark.parametrize("field,offset,value,pattern", [
    ("d", 12, 2**31, r"dim: expected 1 <= d <= 1048576, found 2147483648$"),
    ("d", 12, 2**32 - 1, r"dim: expected 1 <= d <= 1048576, found 4294967295$"),
    ("d", 12, 2**20 + 1, r"dim: expected 1 <= d <= 1048576, found 1048577$"),
    ("d", 12, 0, r"dim: expected 1 <= d <= 1048576, found 0$"),
    ("k", 16, 2**31, r"num_parts: expected 1 <= k <= 65536, found 2147483648$"),
    ("k", 16, 2**32 - 1, r"num_parts: expected 1 <= k <= 65536, found 4294967295$"),
    ("k", 16, 2**16 + 1, r"num_parts: expected 1 <= k <= 65536, found 65537$"),
    ("k", 16, 0, r"num_parts: expected 1 <= k <= 65536, found 0$"),
])
def test_absurd_dimensions_are_refused_before_allocating(golden, field, offset, value, pattern, tmp_path):
    assert (_core.MAX_DIM, _core.MAX_PARTS) == (2**20, 2**16)
    bad = set_u(golden, offset, "<I", value)
    refused(bad, rf"^<test>: byte {offset}: " + pattern, offset)
    _refused_under_a_memory_cap(bad, rf"byte {offset}: " + pattern, tmp_path)


def _refused_under_a_memory_cap(data, pattern, tmp_path, cap=3 << 30):
    """The same refusal in a child process whose address space is capped at ``cap``: a
    reader that allocated what the header claims (gigabytes) before checking would fail
    there with a memory error instead (not a timing: the cap decides)."""
    import subprocess
    import sys

    f = tmp_path / "bad.sasse"
    f.write_bytes(data)
    code = ("import resource, sys\n"
            f"resource.setrlimit(resource.RLIMIT_AS, ({cap}, {cap}))\n"
            "import sasse\n"
            "try:\n"
            f"    sasse.Model.load({str(f)!r})\n"
            "except sasse.FormatError as e:\n"
            "    print('FormatError', e)\n"
            "except MemoryError as e:\n"
            "    print('MemoryError', e)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0 and res.stdout.startswith("FormatError"), (res.stdout, res.stderr[-2000:])
    assert re.search(pattern.rstrip("$"), res.stdout), res.stdout


def test_dimensions_at_the_caps_fail_on_lengths_before_allocating(golden, tmp_path):
    # d and k at their caps pass the header checks; the first section's length then
    # disagrees with them, which must be found before (k-1)(d+1) weights are allocated.
    bad = set_u(golden, 12, "<I", 2**20)
    refused(bad, rf"^<test>: byte 72: section 'ROUT' length: expected {(2**20 + 1) * 2} bytes for "
            rf"\(k-1\) x \(d\+1\) = 1 x 1048577 weights, found 34$", 72)
    bad = set_u(golden, 16, "<I", 2**16)
    refused(bad, rf"^<test>: byte 72: section 'ROUT' length: expected {65535 * 17 * 2} bytes", 72)
    _refused_under_a_memory_cap(bad, rf"byte 72: section 'ROUT' length: expected {65535 * 17 * 2} bytes", tmp_path)


@pytest.mark.parametrize("offset,value,pattern", [
    (8, 63, r"header size: expected 64 <= size <= 5048, found 63$"),
    (8, 5049, r"header size: expected 64 <= size <= 5048, found 5049$"),
    (20, 17, r"bits: expected 16, 32 or 64 for this encoding, found 17$"),
    (32, 4985, r"payload size: header says 4985 bytes, file holds 4984 \(truncated file\)$"),
    (32, 4983, r"payload size: header says 4983 bytes, file holds 4984 \(trailing bytes\)$"),
])
def test_other_header_fields_are_checked(golden, offset, value, pattern):
    refused(set_u(golden, offset, "<I" if offset != 32 else "<Q", value), pattern, offset)


@pytest.mark.parametrize("offset,value,pattern", [
    (24, 4, r"encoding: expected 0, 1, 2 or 3, found 4$"),
    (25, 2, r"storage dtype: expected 0 \(float16\) or 1 \(float32\), found 2$"),
    (26, 3, r"descriptor kind: expected 0, 1 or 2, found 3$"),
])
def test_header_enums_are_checked(golden, offset, value, pattern):
    refused(set_u(golden, offset, "<B", value), pattern, offset)


# --------------------------------------------------------- 9. paths on disk
def test_empty_file_on_disk(tmp_path):
    p = tmp_path / "empty.sasse"
    p.write_bytes(b"")
    with pytest.raises(sasse.FormatError, match=r"empty file: expected a 64-byte header$") as info:
        sasse.load(p)
    assert info.value.source == str(p)
    assert info.value.offset == 0
    assert str(info.value).startswith(f"{p}: byte 0: ")


def test_directory_path(tmp_path):
    with pytest.raises(IsADirectoryError, match=r"Is a directory \(EISDIR\)") as info:
        sasse.load(tmp_path)
    assert (info.value.errno, info.value.filename) == (errno.EISDIR, str(tmp_path))


def test_missing_path(tmp_path):
    p = tmp_path / "no" / "such.sasse"
    with pytest.raises(FileNotFoundError, match=r"No such file or directory \(ENOENT\)") as info:
        sasse.load(p)
    assert (info.value.errno, info.value.filename) == (errno.ENOENT, str(p))
    assert "byte 0" not in str(info.value)
    with pytest.raises(FileNotFoundError, match=re.escape(str(p))):
        _core.Model.load(str(p))


def test_corrupt_file_on_disk_names_the_path(tmp_path, golden):
    p = tmp_path / "bad.sasse"
    p.write_bytes(golden[:100])
    e = pytest.raises(sasse.FormatError, sasse.load, p).value
    assert (e.source, e.offset) == (str(p), 32)


# --------------------------------------------- 10. a failed save keeps the file
@pytest.mark.parametrize("fail_in", ["fsync", "replace"])
def test_failed_save_keeps_existing_file(fitted, queries, tmp_path, monkeypatch, fail_in):
    good, other = fitted("gray", 8, 1), fitted("ieee", 16, 3)
    p = good.save(tmp_path / "m.sasse", dtype="float32")
    before = p.read_bytes()
    expected = sasse.Model.load(p).predict_batch(queries)

    def boom(*args, **kwargs):
        raise OSError(28, "No space left on device (test)")

    monkeypatch.setattr(model_io.os, fail_in, boom)
    with pytest.raises(OSError, match="test"):
        other.save(p, dtype="float16")
    monkeypatch.undo()

    assert p.read_bytes() == before
    np.testing.assert_array_equal(sasse.Model.load(p).predict_batch(queries), expected)
    assert sorted(os.listdir(tmp_path)) == ["m.sasse"]


def test_save_with_bad_dtype_keeps_existing_file(fitted, queries, tmp_path):
    good, other = fitted("gray", 8, 1), fitted("ieee", 16, 3)
    p = good.save(tmp_path / "m.sasse", dtype="float16")
    before = p.read_bytes()
    for dtype in ("float64", "f16", ""):
        with pytest.raises(ValueError, match="dtype must be one of"):
            other.save(p, dtype=dtype)
    assert p.read_bytes() == before
    assert sasse.Model.load(p).num_parts == 1
    assert sorted(os.listdir(tmp_path)) == ["m.sasse"]


# ------------------------------------------------------- 11. mutation fuzzing
def _hot_offsets(data):
    """Header, section headers, part headers and pose bounds: the fields a byte of
    noise is most likely to turn into a structural or validation case."""
    _, secs, offsets = parse(data)
    hot = list(range(HDR))
    for (tag, _, body), at in zip(secs, offsets):
        hot += range(at, at + 16)
        if tag == b"PART":
            hot += range(at + 16, at + 32)
            end = at + 16 + len(body)
            hot += range(end - 168, end)
    return np.array(hot)


def _mutate(data, rng, hot):
    """One random mutation that really changes ``data``."""
    while True:
        out = _mutate_once(data, rng, hot)
        if out != data:
            return out


def _mutate_once(data, rng, hot):
    b = bytearray(data)
    n = len(b)

    def pos(extra=0):
        if rng.random() < 0.5:
            return int(hot[rng.integers(hot.size)])
        return int(rng.integers(n + extra))

    op = int(rng.integers(6))
    if op == 0:                                        # flip bits of one byte
        i = pos()
        b[i] ^= int(rng.integers(1, 256))
    elif op == 1:                                      # truncate
        del b[int(rng.integers(n)):]
    elif op == 2:                                      # insert 1..16 random bytes
        i = pos(1)
        b[i:i] = rng.integers(0, 256, int(rng.integers(1, 17)), dtype=np.uint8).tobytes()
    elif op == 3:                                      # delete 1..16 bytes
        i = pos()
        del b[i:i + int(rng.integers(1, 17))]
    elif op == 4:                                      # overwrite 1..8 bytes
        i = pos()
        m = int(rng.integers(1, 9))
        b[i:i + m] = rng.integers(0, 256, m, dtype=np.uint8).tobytes()[:max(0, n - i)]
    else:                                              # duplicate a slice
        i = int(rng.integers(n))
        j = min(n, i + int(rng.integers(1, 257)))
        at = pos(1)
        b[at:at] = b[i:j]
    return bytes(b)


@pytest.mark.parametrize("fix", ["raw", "crc-fixed"])
def test_mutation_fuzz(golden, gray3, cont1, fix):
    rng = np.random.default_rng(2024 if fix == "raw" else 4202)
    bases = [golden, gray3[1], cont1[1]]
    hots = [_hot_offsets(b) for b in bases]
    per_base = 1000
    raised = loaded = 0
    bad_poses = []
    for name, base, hot in zip(("golden", "gray3", "cont1"), bases, hots):
        for it in range(per_base):
            data = _mutate(base, rng, hot)
            if fix == "crc-fixed" and len(data) >= HDR:
                # Recompute both CRCs (and, half the time, the payload size) so the
                # mutation reaches the structural checks and the section parser.
                data = fix_crcs(data, payload_size=bool(rng.integers(2)))
            try:
                model = from_bytes(data)
            except sasse.FormatError as e:
                assert e.source == SRC
                assert str(e).startswith(f"{SRC}: byte {e.offset}: ")
                raised += 1
                continue
            loaded += 1
            X = rng.standard_normal((4, model.dim)).astype(np.float32)
            P = model.predict_batch(X)
            assert P.shape == (4, 7)
            norms = np.linalg.norm(P[:, :4], axis=1)
            if not (np.isfinite(P).all() and np.all(np.abs(norms - 1.0) <= 1e-6)):
                bad_poses.append(f"{name} mutation {it}: quaternion norms {norms.tolist()}, "
                                 f"part bounds lo {[p.lo[:4].tolist() for p in model.parts]}, "
                                 f"hi {[p.hi[:4].tolist() for p in model.parts]}")
    assert raised + loaded == 3 * per_base
    print(f"\n{fix}: {raised} refused, {loaded} loaded, {len(bad_poses)} bad predictions")
    assert not bad_poses, "\n".join(bad_poses)
    if fix == "raw":
        assert loaded == 0    # without fixed CRCs every mutation is caught by a checksum
    else:
        assert raised > 0 and loaded > 0


def test_one_byte_in_a_quaternion_bound_keeps_predictions_unit(gray3, queries):
    # Found while fuzzing: one byte of a part's hi[qw] (0x3f -> 0x7f: 0.9999 becomes
    # 1.8e308), CRCs recomputed.  The file passes every documented check (finite,
    # lo <= hi); the prediction must still be a unit quaternion.
    _, secs, offsets = parse(gray3[1])
    j = [t for t, _, _ in secs].index(b"PART")
    hi_qw = offsets[j] + 16 + len(secs[j][2]) - 168 + 7 * 8
    b = bytearray(gray3[1])
    assert b[hi_qw + 7] == 0x3F
    b[hi_qw + 7] = 0x7F
    data = fix_crcs(b)
    try:
        model = from_bytes(data)
    except sasse.FormatError:
        return  # refusing such bounds is a fine answer too
    assert_valid_poses(model.predict_batch(queries), len(queries))


def _with_meta(golden_bytes: bytes, extra_meta: bytes):
    """The golden file with one more META section appended (CRCs and counts rebuilt)."""
    import struct as _struct
    import zlib as _zlib
    head, payload = bytearray(golden_bytes[:64]), golden_bytes[64:]
    pad = (-len(extra_meta)) % 8
    payload += b"META" + _struct.pack("<IQ", 0, len(extra_meta)) + extra_meta + b"\0" * pad
    n = _struct.unpack_from("<I", head, 28)[0]
    _struct.pack_into("<IQI", head, 28, n + 1, len(payload), _zlib.crc32(payload))
    _struct.pack_into("<I", head, 60, _zlib.crc32(bytes(head[:60])))
    return bytes(head) + payload


def test_duplicate_and_invalid_utf8_metadata_are_refused():
    data = (Path(__file__).parent / "data" / "golden_v1.sasse").read_bytes()
    with pytest.raises(sasse.FormatError, match="duplicate 'META' section"):
        _core.Model.from_bytes(_with_meta(data, b"{}"), "dup")
    # strip the golden META first: build a fresh model without metadata, then add bad bytes
    sc = make_scene(300, 5, d=8, seed=3)
    est = sasse.SASSE(r=4, random_state=0).fit(sc.X_train, sc.poses_train)
    plain = model_io.encode_model(est.export_arrays("float16"), metadata=None)
    for bad in (b'{"a": "\xff"}', b'{"a": "\xc0\xaf"}', b'{"a": "\xed\xa0\x80"}', b'{"a": "\xe2\x82"}'):
        with pytest.raises(sasse.FormatError, match="expected UTF-8 JSON"):
            _core.Model.from_bytes(_with_meta(plain, bad), "utf8")
    ok = _core.Model.from_bytes(_with_meta(plain, '{"name": "café ☕ 𝄞"}'.encode()), "ok")
    assert ok.metadata == {"name": "café ☕ 𝄞"}


# ------------------------------------------------------------------ CRC-32
@pytest.mark.parametrize("seed", [0, 1])
def test_crc32_matches_zlib_at_every_length_and_alignment(seed):
    """The table path (short tails, < 64 bytes) and the carry-less multiplication path
    (CPUID-dispatched; 64 bytes and up in 16-byte steps) against zlib.crc32, over lengths
    0..300 and larger, at 16 start alignments, continuing from a previous value."""
    rng = np.random.default_rng(seed)
    buf = bytearray(rng.integers(0, 256, 70_000, dtype=np.uint8).tobytes())
    mv = memoryview(buf)
    lengths = list(range(0, 301)) + [511, 512, 513, 1023, 4096 + 7, 65_536, 69_000]
    for off in range(16):
        for n in lengths:
            chunk = mv[off:off + n]
            assert _core.crc32(chunk) == zlib.crc32(chunk), (off, n)
        start = int(rng.integers(0, 2**32))
        assert _core.crc32(mv[off:off + 1000], start) == zlib.crc32(mv[off:off + 1000], start)
    assert _core.crc32(b"") == 0 and _core.crc32(bytes(buf)) == zlib.crc32(buf)


def test_crc32_of_special_patterns():
    for data in (bytes(4096), b"\xff" * 4096, bytes(range(256)) * 9):
        for n in (63, 64, 65, 79, 80, 127, 128, 129, len(data)):
            assert _core.crc32(data[:n]) == zlib.crc32(data[:n])


def test_crc32_refuses_a_strided_buffer():
    with pytest.raises(ValueError, match="C-contiguous"):
        _core.crc32(memoryview(bytes(100))[::2])


@pytest.mark.slow
def test_a_copied_model_predicts_as_the_original():
    """Model's C++ copy constructor: the padded weight rows are laid out again from the
    copy's own 32-byte boundary.  Copies made while other buffers of varying sizes are
    alive land at varying alignments; each must predict exactly as the original."""
    import copy

    from sasse import SASSE
    from sasse.synthetic import make_scene

    s = make_scene(600, 16, d=1024, n_regions=2, seed=0)       # W of 1024 x 24 floats: 100 KB a part
    est = SASSE(r=20, n_clusters=2, random_state=0).fit(s.X_train, s.poses_train)
    m = _core.Model.from_bytes(model_io.encode_model(est.export_arrays("float32"), None))
    X = np.ascontiguousarray(s.X_test, np.float32)
    want = m.predict_batch(X)
    keep = []
    for i in range(40):
        keep.append(np.empty(1 + 3 * i, np.float32))        # shifts the allocator's next block
        c = copy.deepcopy(m) if i % 2 else copy.copy(m)
        np.testing.assert_array_equal(c.predict_batch(X), want)
        for p, q in zip(c.parts, m.parts):
            np.testing.assert_array_equal(p.W, q.W)
        keep.append(c)
