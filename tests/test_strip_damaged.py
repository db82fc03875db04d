"""`sasse strip` of a model whose sections kept for updates (STAT, LMPL) are damaged: a
model trained with --keep-stats and a landmark map (the rendered hall, 12 frames) has
its LMPL or STAT body truncated, given a bad count, a newer version or garbage; strip
removes them by their framing and writes the model that predicts what the undamaged
file's SASSE part predicts.  Damage anywhere else is refused as the load refuses it, in
one line, and the file keeps its bytes.

References: the container is split and rebuilt here from docs/model-format.md (64-byte
header, ``tag flags length body`` padded to 8, zlib's CRC-32), nothing of the library's
framing; the expected file is the undamaged one rebuilt without STAT and LMPL; poses
are compared with the undamaged model's, bit for bit."""
import json
import re
import struct
import zlib

import numpy as np
import pytest

from sasse import _core, model_io
from sasse.cli import main

CAMERA = "PINHOLE 320 240 262.5 262.5 159.5 119.5"
UPDATE = (b"STAT", b"LMPL")


# ------------------------------------------------------------------ the container, by hand
def split(data: bytes):
    """``(header, [[tag, flags, body], ...])`` of a model file."""
    hsize, = struct.unpack_from("<I", data, 8)
    n, = struct.unpack_from("<I", data, 28)
    pos, secs = hsize, []
    for _ in range(n):
        tag, flags, length = struct.unpack_from("<4sIQ", data, pos)
        secs.append([tag, flags, data[pos + 16:pos + 16 + length]])
        pos += 16 + length + (-length % 8)
    assert pos == len(data)
    return data[:hsize], secs


def join(head: bytes, secs, crc=True) -> bytes:
    """The file of these sections: the count, the payload size and both CRCs rewritten
    (``crc=False``: the payload CRC left as it was)."""
    payload = b"".join(t + struct.pack("<IQ", f, len(b)) + b + b"\0" * (-len(b) % 8) for t, f, b in secs)
    h = bytearray(head)
    struct.pack_into("<IQ", h, 28, len(secs), len(payload))
    if crc:
        struct.pack_into("<I", h, 40, zlib.crc32(payload))
    struct.pack_into("<I", h, 60, zlib.crc32(bytes(h[:60])))
    return bytes(h) + payload


def damaged(data: bytes, tag: bytes, fn, crc=True) -> bytes:
    head, secs = split(data)
    for s in secs:
        if s[0] == tag:
            s[2] = fn(s[2])
    return join(head, secs, crc)


def json_head(body: bytes, fn) -> bytes:
    """An LMPL / STAT body (u32 version, u32 zero, u64 J, JSON, padding, arrays) with its
    JSON head replaced by ``fn(head)``, the arrays as they were."""
    J, = struct.unpack_from("<Q", body, 8)
    head = json.loads(body[16:16 + J])
    fn(head)
    text = json.dumps(head).encode()
    return struct.pack("<IIQ", 1, 0, len(text)) + text + b"\0" * (-len(text) % 8) + body[16 + J + (-J % 8):]


def garbage(body: bytes) -> bytes:
    return body[:16] + np.random.default_rng(5).integers(0, 256, len(body) - 16, dtype=np.uint8).tobytes()


def set_at(off, fmt, value):
    def fn(body):
        b = bytearray(body)
        struct.pack_into(fmt, b, off, value)
        return bytes(b)
    return fn


def counts_at(body: bytes) -> int:
    """Where LMPL's counts array starts, from the JSON head's list (each array padded to 8)."""
    J, = struct.unpack_from("<Q", body, 8)
    off = 16 + J + (-J % 8)
    for name, dt, shape in json.loads(body[16:16 + J])["arrays"]:
        if name == "counts":
            return off
        n = int(np.prod(shape)) * int(dt[2])
        off += n + (-n % 8)
    raise AssertionError("no counts array")


# ------------------------------------------------------------------ one small model
@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from sasse.datasets.render import render_dataset

    root = tmp_path_factory.mktemp("strip")
    scene = render_dataset(root / "hall", n_sequences=2, frames_per_sequence=12, seed=2, depth=True, scene="hall",
                           camera=CAMERA)
    m = root / "m.sasse"
    assert main(["train", str(scene), "-o", str(m), "--scheduler", "none", "--keep-stats", "--r", "4", "--clusters",
                 "1", "--rotation", "quaternion", "--landmarks", "depth", "-q"]) == 0
    data = m.read_bytes()
    head, secs = split(data)
    assert {b"STAT", b"LMPL", b"LMKS", b"LMPQ", b"CAMK"} <= {s[0] for s in secs}
    X = np.random.default_rng(0).standard_normal((32, model_io.load(m).dim)).astype(np.float32)
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    return {"data": data, "X": X, "poses": model_io.load(m).predict_batch(X),
            "stripped": join(head, [s for s in secs if s[0] not in UPDATE])}


def _strip(args, capsys):
    capsys.readouterr()
    rc = main(["strip", *map(str, args)])
    out, err = capsys.readouterr()
    return rc, out, err


LMPL_DAMAGE = {
    "truncated by 100 bytes": lambda b: b[:-100],
    "n one more than its arrays": lambda b: json_head(b, lambda h: h.update(n=h["n"] + 1)),
    "a count of 0": lambda b: set_at(counts_at(b), "<I", 0)(b),
    "garbage after the first 16 bytes": garbage,
    "version 2 (a newer writer's)": set_at(0, "<I", 2),
    "a JSON length beyond the body": set_at(8, "<Q", 10**9),
}


@pytest.mark.parametrize("name", LMPL_DAMAGE)
def test_a_damaged_pool_is_stripped_to_the_model_it_was(model, tmp_path, capsys, name):
    m, s = tmp_path / "m.sasse", tmp_path / "s.sasse"
    m.write_bytes(damaged(model["data"], b"LMPL", LMPL_DAMAGE[name]))
    with pytest.raises(_core.FormatError, match=r"'LMPL' section"):
        model_io.load(m)
    rc, out, err = _strip([m, "-o", s], capsys)
    assert rc == 0 and err == "", err
    assert out.count("\n") == 1 and "the file did not load with them: " in out and "'LMPL' section" in out, out
    assert s.read_bytes() == model["stripped"]           # every other section as it was, STAT and LMPL gone
    assert np.array_equal(model_io.load(s).predict_batch(model["X"]), model["poses"])
    assert m.read_bytes() == damaged(model["data"], b"LMPL", LMPL_DAMAGE[name])   # -o: the input untouched


def test_damaged_statistics_and_a_repeated_pool_are_stripped_in_place(model, tmp_path, capsys):
    head, secs = split(model["data"])
    lmpl = next(s for s in secs if s[0] == b"LMPL")
    cases = {
        "STAT garbage": damaged(model["data"], b"STAT", garbage),
        "STAT of another d": damaged(model["data"], b"STAT", lambda b: json_head(b, lambda h: h.update(d=h["d"] + 1))),
        "both damaged": damaged(damaged(model["data"], b"STAT", garbage), b"LMPL", garbage),
        "two LMPL sections": join(head, secs + [list(lmpl)]),
    }
    for name, data in cases.items():
        m = tmp_path / f"{name}.sasse"
        m.write_bytes(data)
        with pytest.raises(_core.FormatError):
            model_io.load(m)
        rc, out, err = _strip([m], capsys)
        assert rc == 0 and out.count("\n") == 1 and err == "", (name, out, err)
        assert m.read_bytes() == model["stripped"], name
        assert np.array_equal(model_io.load(m).predict_batch(model["X"]), model["poses"]), name


def _refused(model_file, capsys):
    """Strip in place refused in one line, naming what the load names; the bytes kept."""
    before = model_file.read_bytes()
    with pytest.raises((_core.FormatError, OSError)) as e:
        model_io.load(model_file)
    rc, out, err = _strip([model_file], capsys)
    assert rc == 2 and out == "" and err.count("\n") == 1 and "Traceback" not in err, err
    assert model_file.read_bytes() == before
    return err.strip(), str(e.value)


def test_damage_elsewhere_is_refused_as_the_load_refuses_it(model, tmp_path, capsys):
    """Each error is the load's (the one `sasse strip` gave before it could strip a damaged
    pool): the header, a stale checksum, a kept section; the file keeps its bytes."""
    head, secs = split(model["data"])
    lmks = next(s for s in secs if s[0] == b"LMKS")[2]
    n, m = struct.unpack_from("<II", lmks, 4)
    cases = {
        "bad magic": b"SASX" + model["data"][4:],
        "a PART byte with a stale checksum": damaged(model["data"], b"PART", lambda b: b[:40] + b"\xff" + b[41:],
                                                     crc=False),
        "an LMKS code >= ks": damaged(model["data"], b"LMKS", set_at(44 + 6 * n, "<B", 255)),
        "CAMK of width 0": damaged(model["data"], b"CAMK", set_at(8, "<I", 0)),
    }
    for name, data in cases.items():
        p = tmp_path / f"{name}.sasse"
        p.write_bytes(data)
        err, load_err = _refused(p, capsys)
        assert err == f"sasse strip: error: {load_err}", (name, err)


def test_damage_beyond_the_pool_is_named_and_nothing_is_written(model, tmp_path, capsys):
    """With the pool damaged too: the error is the other damage's, as the load of a file
    with that damage alone names it.  A NaN weight, which only the load of the stripped
    result sees (its values), leaves the file as it was."""
    nan_w = set_at(16, "<H", 0x7E00)                # PART: W[0, 0] = float16 NaN (W starts after 16 bytes)
    head, secs = split(model["data"])
    lmks = next(s for s in secs if s[0] == b"LMKS")[2]
    n, = struct.unpack_from("<I", lmks, 4)
    bad_code = set_at(44 + 6 * n, "<B", 255)
    for tag, fn in ((b"PART", nan_w), (b"LMKS", bad_code)):
        alone = tmp_path / "alone.sasse"
        alone.write_bytes(damaged(model["data"], tag, fn))
        with pytest.raises(_core.FormatError) as e:
            model_io.load(alone)
        p = tmp_path / f"{tag.decode()}-and-pool.sasse"
        p.write_bytes(damaged(damaged(model["data"], tag, fn), b"LMPL", garbage))
        err, _ = _refused(p, capsys)
        assert err == "sasse strip: error: " + str(e.value).replace(str(alone), str(p)), err
        assert re.search(r"W must be finite|'LMKS' section: code of landmark", err), err
