"""Seeded mutations of a model file, one section type at a time.

:func:`mutations` yields ``Mutation(seed, op, data)``: ``seed`` rebuilds it alone
(``mutate(base, seed)``), ``op`` says what was done.  The container is split with its
own small reader (the writer's layout: 64-byte header, then ``tag flags length body
padding``) and rebuilt with the header counts and both CRCs recomputed, so a mutation
reaches the section parsers; a share of them keep the stale CRCs instead.
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

U32_VALUES = (0, 1, 2, 3, 4, 5, 7, 8, 9, 16, 32, 33, 64, 65, 127, 128, 255, 256, 257, 258, 65535, 65536, 65537,
              1 << 20, 1 << 24, (1 << 24) + 1, 2**31 - 1, 2**31, 2**32 - 1)
F64_VALUES = (float("nan"), float("inf"), float("-inf"), 1e300, -1e300, 1e30, -1.0, 0.0, -0.0, 1e-300, 2.0, 1.5)
F32_VALUES = (float("nan"), float("inf"), float("-inf"), 3e38, -3e38, 1e30, -1.0, 0.0, -0.0, 1e-45, 2.0)
F16_VALUES = (float("nan"), float("inf"), float("-inf"), 65504.0, -65504.0, -1.0, 0.0, 6e-8, 2.0)

#: Field tables per section: (offset in the body, kind); "+" after a kind marks the
#: start of an array of that kind running to the end of its region (``arrays``).
FIELDS = {
    b"HEAD": [(4, "u16"), (6, "u16"), (8, "u32"), (12, "u32"), (16, "u32"), (20, "u32"), (24, "u8"), (25, "u8"),
              (26, "u8"), (27, "u8"), (28, "u32"), (32, "u64"), (40, "u32"), (44, "u8"), (45, "u8"), (50, "u8"),
              (59, "u8")],
    b"PART": [(0, "u32"), (4, "u32"), (8, "u32"), (12, "u32")],
    b"VLAD": [(0, "u32"), (4, "u32"), (8, "u32"), (12, "u32"), (16, "u32"), (20, "u32")],
    b"FISH": [(0, "u32"), (4, "u32"), (8, "u32"), (12, "u32"), (16, "u32"), (20, "u32")],
    b"LOCF": [(0, "u32"), (4, "u32"), (8, "u32"), (12, "u32")],
    # version 2: version, model, width, height, count, then the parameters (4 for a pinhole)
    b"CAMK": [(0, "u32"), (4, "u32"), (8, "u32"), (12, "u32"), (16, "u32"), (20, "f64"), (28, "f64"), (36, "f64"),
              (44, "f64")],
    b"LMPQ": [(0, "u32"), (4, "u32"), (8, "u32"), (12, "u32")],
    b"LMKS": [(0, "u32"), (4, "u32"), (8, "u32"), (12, "u32"), (16, "u32"), (20, "f64"), (28, "f64"), (36, "f64")],
    b"STAT": [(0, "u32"), (4, "u32"), (8, "u64")],
    b"LMPL": [(0, "u32"), (4, "u32"), (8, "u64")],      # STAT's framing: version, reserved, JSON length
    # version, count, then the first two rows' code, dim, flags, name length
    b"LKND": [(0, "u32"), (4, "u32"), (8, "u32"), (12, "u32"), (16, "u32"), (20, "u32"), (32, "u32"), (36, "u32"),
              (40, "u32"), (44, "u32")],
}
SIZES = {"u8": 1, "u16": 2, "u32": 4, "u64": 8, "f16": 2, "f32": 4, "f64": 8}


@dataclass
class Container:
    head: bytes
    sections: list          # [tag, flags, body]

    @classmethod
    def split(cls, data: bytes) -> "Container":
        hsize = struct.unpack_from("<I", data, 8)[0]
        n = struct.unpack_from("<I", data, 28)[0]
        pos, secs = hsize, []
        for _ in range(n):
            tag, flags, length = struct.unpack_from("<4sIQ", data, pos)
            secs.append([tag, flags, data[pos + 16:pos + 16 + length]])
            pos += 16 + length + (-length % 8)
        return cls(bytes(data[:hsize]), secs)

    def join(self, fix=True, count=True) -> bytes:
        payload = b"".join(t + struct.pack("<IQ", f, len(b)) + b + b"\0" * (-len(b) % 8) for t, f, b in self.sections)
        head = bytearray(self.head)
        if count:
            struct.pack_into("<I", head, 28, len(self.sections))
        if fix:
            struct.pack_into("<QI", head, 32, len(payload), zlib.crc32(payload))
            struct.pack_into("<I", head, 60, zlib.crc32(bytes(head[:60])))
        return bytes(head) + payload


def fix_crcs(data: bytes, payload_size=True) -> bytes:
    """Both CRCs (and the payload size) recomputed over the bytes as they are."""
    b = bytearray(data)
    if len(b) < 64:
        return bytes(b)
    hsize = min(struct.unpack_from("<I", b, 8)[0], len(b))
    if payload_size:
        struct.pack_into("<Q", b, 32, len(b) - hsize)
    struct.pack_into("<I", b, 40, zlib.crc32(bytes(b[hsize:])))
    struct.pack_into("<I", b, 60, zlib.crc32(bytes(b[:60])))
    return bytes(b)


def _arrays(tag: bytes, body: bytes, header: bytes):
    """(start, end, kind) float regions of a section body, for element overwrites."""
    d, k = struct.unpack_from("<II", header, 12)
    wk = "f16" if header[25] == 0 else "f32"
    if tag == b"ROUT":
        return [(0, len(body), wk)]
    if tag == b"PART" and len(body) >= 16:
        _, r, L, _ = struct.unpack_from("<IIII", body)
        ws = SIZES[wk]
        o1 = 16 + d * r * ws
        o2 = o1 + r * L * ws
        o3 = o2 + 4 * (r + L)
        return [(16, o1, wk), (o1, o2, wk), (o2, o3, "f32"), (o3, len(body), "f64")]
    if tag in (b"VLAD", b"FISH"):
        return [(24, len(body), "f32")]
    if tag == b"LMPQ":
        return [(16, len(body), "f16")]
    if tag == b"LMKS" and len(body) >= 44:
        n = struct.unpack_from("<I", body, 4)[0]
        return [(44, 44 + 6 * n, "f16"), (44 + 6 * n, len(body), "u8")]
    if tag == b"LKND":
        return [(8, len(body), "u8")]          # the rows, names included, byte by byte
    if tag == b"STAT" and len(body) >= 16:
        J = struct.unpack_from("<Q", body, 8)[0]
        return [(16 + J + (-J % 8), len(body), "f64")]
    if tag == b"LMPL" and len(body) >= 16:
        return _pool_regions(body)
    return []


def _pool_regions(body: bytes) -> list:
    """The arrays of an LMPL body as its JSON head lists them (``[]`` when it does not
    parse), each with the kind of its dtype."""
    import json

    J = struct.unpack_from("<Q", body, 8)[0]
    try:
        specs = json.loads(body[16:16 + J])["arrays"]
    except (ValueError, KeyError, TypeError):
        return []
    kinds = {"<f8": "f64", "<f2": "f16", "<u4": "u32"}
    out, off = [], 16 + J + (-J % 8)
    for _, dt, shape in specs:
        n = SIZES[kinds[dt]] * int(np.prod(shape))
        out.append((off, min(off + n, len(body)), kinds[dt]))
        off += n + (-n % 8)
    return out


def _value(rng, kind, old: int | float):
    if kind in ("u8", "u16", "u32", "u64"):
        bits = 8 * SIZES[kind]
        pool = [v for v in U32_VALUES if v < 1 << bits] + [(int(old) + 1) % (1 << bits), (int(old) - 1) % (1 << bits),
                                                           (1 << bits) - 1]
        return int(pool[rng.integers(len(pool))])
    pool = {"f64": F64_VALUES, "f32": F32_VALUES, "f16": F16_VALUES}[kind]
    pool = list(pool) + [float(old) * 2, -float(old)]
    return float(pool[rng.integers(len(pool))])


def _pack(kind, v):
    fmt = {"u8": "<B", "u16": "<H", "u32": "<I", "u64": "<Q", "f16": "<e", "f32": "<f", "f64": "<d"}[kind]
    if kind == "f16":
        return np.array([v], "<f2").tobytes()
    if kind == "f32":
        return np.array([v], "<f4").tobytes()
    return struct.pack(fmt, v)


def _unpack(kind, b, o):
    if kind == "f16":
        return float(np.frombuffer(b, "<f2", 1, o)[0])
    fmt = {"u8": "<B", "u16": "<H", "u32": "<I", "u64": "<Q", "f32": "<f", "f64": "<d"}[kind]
    return struct.unpack_from(fmt, b, o)[0]


def _overwrite(rng, body: bytes, off, kind):
    old = _unpack(kind, body, off)
    v = _value(rng, kind, old)
    return body[:off] + _pack(kind, v) + body[off + SIZES[kind]:], f"{kind}@{off}: {old!r} -> {v!r}"


@dataclass
class Mutation:
    seed: tuple
    op: str
    data: bytes

    def __str__(self):
        return f"seed {self.seed}: {self.op}"


def _stat_json_op(rng, body):
    """Re-serialize the STAT JSON head with one value changed (k, d, L, n, a shape)."""
    import json

    J = struct.unpack_from("<Q", body, 8)[0]
    try:
        head = json.loads(body[16:16 + J])
    except ValueError:
        return body, "STAT json unparsable (unchanged)"
    rest = body[16 + J + (-J % 8):]
    what = rng.integers(6)
    if what == 0:
        key = ("k", "d", "L")[rng.integers(3)]
        head[key] = int((0, 1, head[key] + 1, head[key] - 1, 2**31, -1, 10**9)[rng.integers(7)])
        op = f"json {key} = {head[key]}"
    elif what == 1:
        head["n"] = head["n"][:-1] if rng.integers(2) else head["n"] + [5]
        op = f"json n = {head['n']}"
    elif what == 2:
        i = int(rng.integers(len(head["arrays"])))
        shape = head["arrays"][i][2]
        if shape:
            shape[int(rng.integers(len(shape)))] = int((0, -1, 10**12, 2**31, 1)[rng.integers(5)])
        op = f"json array {head['arrays'][i][0]} shape = {shape}"
    elif what == 3:
        i = int(rng.integers(len(head["arrays"])))
        head["arrays"][i][1] = ("<f4", "<i8", "|O", "<U3", "<u8", ">f8")[rng.integers(6)]
        op = f"json array {head['arrays'][i][0]} dtype = {head['arrays'][i][1]}"
    elif what == 4:
        key = ("k", "d", "L", "n", "arrays", "params", "part_seeds")[rng.integers(7)]
        head.pop(key)
        op = f"json without {key}"
    else:
        i = int(rng.integers(len(head["arrays"])))
        del head["arrays"][i]
        op = f"json array {i} dropped"
    text = json.dumps(head).encode()
    return struct.pack("<IIQ", 1, 0, len(text)) + text + b"\0" * (-len(text) % 8) + rest, op


#: Values an LMPL JSON member is set to: each member's edges and wrong types.
POOL_MEMBER_VALUES = (0, 1, -1, 2, 7, 8, 9, 16, 128, 4096, 4097, 65536, 65537, 2**24, 2**24 + 1, 2**31, 2**32 - 1,
                      2**32, 2**40, 2**40 + 1, 2**53, 2**53 + 1, 10**30, 1.5, 0.5, -0.02, 1e308, 3.0, True, None, "8",
                      "depth", "sfm", "lidar", [], {})


def _pool_json_op(rng, body):
    """Re-serialize the LMPL JSON head with one change: a member set to another value,
    a member dropped, or an array's shape, dtype or place in the list changed."""
    import json

    J = struct.unpack_from("<Q", body, 8)[0]
    try:
        head = json.loads(body[16:16 + J])
        specs = head["arrays"]
    except (ValueError, KeyError):
        return body, "LMPL json unparsable (unchanged)"
    rest = body[16 + J + (-J % 8):]
    what = rng.integers(6)
    keys = sorted(k for k in head if k != "arrays")
    if what <= 1:
        key = keys[rng.integers(len(keys))]
        head[key] = POOL_MEMBER_VALUES[rng.integers(len(POOL_MEMBER_VALUES))]
        op = f"json {key} = {head[key]!r}"
    elif what == 2:
        key = (keys + ["arrays"])[rng.integers(len(keys) + 1)]
        head.pop(key)
        op = f"json without {key}"
    elif what == 3:
        i = int(rng.integers(len(specs)))
        shape = specs[i][2]
        if shape:
            shape[int(rng.integers(len(shape)))] = int((0, 1, -1, 2**31, 10**12, shape[0] + 1, shape[0] - 1)
                                                       [rng.integers(7)])
        else:
            shape.append(1)
        op = f"json array {specs[i][0]} shape = {shape}"
    elif what == 4:
        i = int(rng.integers(len(specs)))
        specs[i][1] = ("<f4", "<f8", "<f2", "<u4", "<u2", ">f8", "|O")[rng.integers(7)]
        op = f"json array {specs[i][0]} dtype = {specs[i][1]}"
    else:
        i, j = (int(x) for x in rng.choice(len(specs), 2, replace=False))
        specs[i], specs[j] = specs[j], specs[i]
        op = f"json arrays {specs[j][0]} and {specs[i][0]} swapped in the list"
    text = json.dumps(head, sort_keys=bool(rng.integers(2))).encode()
    return struct.pack("<IIQ", 1, 0, len(text)) + text + b"\0" * (-len(text) % 8) + rest, op


def mutate(base: bytes, seed: tuple, tag: bytes) -> Mutation:
    """One mutation of ``base`` aimed at the ``tag`` sections (``b"HEAD"``: the header),
    chosen by ``seed`` alone."""
    rng = np.random.default_rng(list(seed))
    c = Container.split(base)
    idx = [i for i, s in enumerate(c.sections) if s[0] == tag]
    stale = rng.random() < 0.1
    ops = ["field"] * 5 + ["array"] * 2 + ["bitflip", "byte", "truncate", "extend", "length_lie", "tag", "flags",
                                           "duplicate", "reorder", "drop", "file_truncate", "file_extend"]
    if tag == b"STAT":
        ops += ["stat_json"] * 3
    if tag == b"LMPL":
        ops += ["pool_json"] * 4
    if tag == b"HEAD":
        ops = ["field"] * 6 + ["bitflip", "byte", "file_truncate", "file_extend", "reorder"]
    op = ops[rng.integers(len(ops))]
    i = idx[rng.integers(len(idx))] if idx else None
    desc = f"{tag.decode()} {op}"
    raw = None
    if op == "field" and tag == b"HEAD":
        off, kind = FIELDS[b"HEAD"][rng.integers(len(FIELDS[b"HEAD"]))]
        head, what = _overwrite(rng, c.head, off, kind)
        c.head = head
        desc += f" header {what}"
        # A lie about the count, the payload size or its CRC is kept; the header CRC
        # is recomputed over it (unless stale), so the lie reaches the reader.
        raw = bytearray(c.join(fix=not stale, count=off != 28))
        if off in (32, 40) and not stale:
            raw[off:off + SIZES[kind]] = head[off:off + SIZES[kind]]
            struct.pack_into("<I", raw, 60, zlib.crc32(bytes(raw[:60])))
        raw = bytes(raw)
        return Mutation(seed, desc, raw)
    if tag == b"HEAD" and op in ("bitflip", "byte"):
        raw = bytearray(c.join())
        off = int(rng.integers(60))
        old = raw[off]
        raw[off] = old ^ (1 << int(rng.integers(8))) if op == "bitflip" else int(rng.integers(256))
        desc += f" header byte {off}: {old} -> {raw[off]}"
        if not stale:
            struct.pack_into("<I", raw, 60, zlib.crc32(bytes(raw[:60])))
        return Mutation(seed, desc, bytes(raw))
    if i is None:
        i = int(rng.integers(len(c.sections)))
    t, flags, body = c.sections[i]
    fields = FIELDS.get(tag, [])
    if op == "field" and fields:
        off, kind = fields[rng.integers(len(fields))]
        if off + SIZES[kind] <= len(body):
            body, what = _overwrite(rng, body, off, kind)
            desc += f" {what}"
    elif op in ("array", "field"):
        regs = [r for r in _arrays(tag, body, c.head) if r[1] > r[0]]
        if regs:
            s, e, kind = regs[rng.integers(len(regs))]
            n = (e - s) // SIZES[kind]
            if n:
                off = s + SIZES[kind] * int(rng.integers(n))
                body, what = _overwrite(rng, body, off, kind)
                desc += f" element {what}"
    if op in ("field", "array") and body == c.sections[i][2] and body:
        op = "bitflip"                     # a section without fields or arrays (META)
    if op == "bitflip" and body:
        off = int(rng.integers(len(body)))
        bit = int(rng.integers(8))
        body = body[:off] + bytes([body[off] ^ (1 << bit)]) + body[off + 1:]
        desc += f" bit {bit} of body byte {off}"
    elif op == "byte" and body:
        off = int(rng.integers(len(body)))
        v = int(rng.integers(256))
        body = body[:off] + bytes([v]) + body[off + 1:]
        desc += f" body byte {off} = {v}"
    elif op == "truncate" and body:
        cut = int(rng.integers(1, min(len(body), 64) + 1)) if rng.random() < 0.7 else int(rng.integers(len(body)))
        body = body[:len(body) - cut]
        desc += f" body cut by {cut}"
    elif op == "extend":
        n = int((1, 2, 4, 8, 16, 100)[rng.integers(6)])
        body = body + bytes(rng.integers(0, 256, n, dtype=np.uint8)) if rng.random() < 0.5 else body + b"\0" * n
        desc += f" body extended by {n}"
    elif op == "length_lie":
        data = bytearray(c.join())
        off = len(c.head) + sum(16 + len(s[2]) + (-len(s[2]) % 8) for s in c.sections[:i]) + 8
        delta = int((1, -1, 8, -8, 2**32, 2**63, -len(body))[rng.integers(7)])
        struct.pack_into("<Q", data, off, (len(body) + delta) % 2**64)
        desc += f" length field {len(body)} -> {(len(body) + delta) % 2**64}"
        return Mutation(seed, desc, data if stale else fix_crcs(bytes(data), payload_size=False))
    elif op == "tag":
        others = [b"VLAD", b"FISH", b"LOCF", b"CAMK", b"LMPQ", b"LMKS", b"STAT", b"LKND", b"META", b"ROUT", b"PART",
                  b"vlad", b"V\x00AD", b"V AD", b"ZZZZ"]
        t = others[rng.integers(len(others))]
        desc += f" renamed {t!r}"
    elif op == "flags":
        flags = int((1, 2, 3, 0x80000000, 2**32 - 1)[rng.integers(5)])
        desc += f" flags = {flags}"
    elif op == "duplicate":
        c.sections.insert(int(rng.integers(len(c.sections) + 1)), [t, flags, body])
        desc += " duplicated"
        return Mutation(seed, desc, c.join(fix=not stale))
    elif op == "reorder":
        order = rng.permutation(len(c.sections))
        c.sections = [c.sections[j] for j in order]
        desc += f" sections in order {order.tolist()}"
        return Mutation(seed, desc, c.join(fix=not stale))
    elif op == "drop":
        del c.sections[i]
        desc += " dropped"
        return Mutation(seed, desc, c.join(fix=not stale))
    elif op == "stat_json":
        body, what = _stat_json_op(rng, body)
        desc += f" {what}"
    elif op == "pool_json":
        body, what = _pool_json_op(rng, body)
        desc += f" {what}"
    elif op in ("file_truncate", "file_extend"):
        data = c.join()
        if op == "file_truncate":
            cut = int(rng.integers(1, 9)) if rng.random() < 0.5 else int(rng.integers(1, len(data)))
            data = data[:len(data) - cut]
            desc += f" file cut by {cut}"
        else:
            n = int((1, 7, 8, 16, 24)[rng.integers(5)])
            data = data + b"\0" * n
            desc += f" file extended by {n} zero bytes"
        return Mutation(seed, desc, data if stale else fix_crcs(data, payload_size=bool(rng.integers(2))))
    c.sections[i] = [t, flags, body]
    if stale:
        desc += " (CRCs stale)"
    return Mutation(seed, desc, c.join(fix=not stale))


def mutations(base: bytes, tag: bytes, n: int, root):
    """``n`` mutations of ``base`` aimed at ``tag``, seeds ``(*root, tag as u32, i)``
    (``root``: an int or a tuple of ints)."""
    root = tuple(root) if isinstance(root, tuple) else (root,)
    code = int.from_bytes(tag, "little")
    for i in range(n):
        yield mutate(base, root + (code, i), tag)
