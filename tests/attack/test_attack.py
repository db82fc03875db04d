"""The standing attack on the model file: seeded mutations of small valid files of every
section type go through the library's strictest loading path (oracle.strict_load, in a
child process) and through an independent parser kept here (reference_parser.py).
Both must give the same verdict, accepted files the same content and a lossless
write-read round trip, and no file may crash, hang or raise an untyped error.

Known disagreements (campaign.KNOWN_LAX, KNOWN_STRICT, KNOWN_UNTYPED, KNOWN_VAGUE) are
counted, not failed, by the campaigns; each has a strict-xfail case below (CASES) that
flips when the readers are fixed.  A failing case prints its base, seed and mutation:
``mutate.mutate(base, seed, tag)`` rebuilds the file.
"""
from __future__ import annotations

import json
import struct
import textwrap

import numpy as np
import pytest

import campaign
import mutate
import oracle
import reference_parser as rp


# ------------------------------------------------------------------ file editing
def edit(data: bytes, tag: bytes, off: int, fmt: str, value) -> bytes:
    """``data`` with the field at ``off`` of the first ``tag`` section body (``b"HEAD"``:
    the header) set to ``value``; counts and CRCs recomputed."""
    c = mutate.Container.split(data)
    if tag == b"HEAD":
        h = bytearray(c.head)
        struct.pack_into(fmt, h, off, value)
        c.head = bytes(h)
    else:
        s = next(s for s in c.sections if s[0] == tag)
        b = bytearray(s[2])
        struct.pack_into(fmt, b, off, value)
        s[2] = bytes(b)
    return c.join()


def with_body(data: bytes, tag: bytes, fn) -> bytes:
    c = mutate.Container.split(data)
    s = next(s for s in c.sections if s[0] == tag)
    s[2] = fn(s[2])
    return c.join()


def stat_json(data: bytes, fn, tag=b"STAT") -> bytes:
    """``data`` with the JSON head of its STAT (or LMPL: the same framing) section replaced
    by ``fn(head)``, the arrays as they were."""
    def body(b):
        J = struct.unpack_from("<Q", b, 8)[0]
        head = json.loads(b[16:16 + J])
        fn(head)
        text = json.dumps(head, sort_keys=True).encode()
        return struct.pack("<IIQ", 1, 0, len(text)) + text + b"\0" * (-len(text) % 8) + b[16 + J + (-J % 8):]
    return with_body(data, tag, body)


def pool_json(data: bytes, fn) -> bytes:
    return stat_json(data, fn, b"LMPL")


def pool_layout(data: bytes) -> tuple:
    """``(J, {name: (offset in the body, bytes)})`` of the LMPL section's arrays, from its
    JSON head (each array padded to 8 after the padded JSON)."""
    body = next(s for s in mutate.Container.split(data).sections if s[0] == b"LMPL")[2]
    J = struct.unpack_from("<Q", body, 8)[0]
    off, out = 16 + J + (-J % 8), {}
    for name, dt, shape in json.loads(body[16:16 + J])["arrays"]:
        n = int(np.prod(shape)) * np.dtype(dt).itemsize
        out[name] = (off, n)
        off += n + (-n % 8)
    return J, out


def _pool_with(data: bytes, fn) -> bytes:
    return with_body(data, b"LMPL", fn)


def unpadded(data: bytes) -> bytes:
    """The last section's padding cut off (the body's length is not a multiple of 8)."""
    c = mutate.Container.split(data)
    s = c.sections[-1]
    assert len(s[2]) % 8, "the last section is already a multiple of 8"
    return mutate.fix_crcs(c.join()[:-(-len(s[2]) % 8)])


def nonzero_padding(data: bytes) -> bytes:
    c = mutate.Container.split(data)
    raw = bytearray(c.join())
    pos = len(c.head)
    for t, f, b in c.sections:
        pos += 16 + len(b)
        if len(b) % 8:
            raw[pos] = 0xAB
            return mutate.fix_crcs(bytes(raw))
        pos += -len(b) % 8
    raise AssertionError("no section has padding")


# ------------------------------------------------- one child run for the default tests
DEFAULT_PER_TARGET, DEFAULT_ROOT = 20, 2026


@pytest.fixture(scope="module")
def default_run(bases, tmp_path_factory):
    """The bases, the targeted cases (CASES) and the default campaign's mutations,
    loaded by one series of child processes (their start-up dominates): ``{"bases":
    {name: result}, "targeted": {name: (bytes, result)}, "campaign": judged}``."""
    tmp = tmp_path_factory.mktemp("default-run")
    groups = {"bases": [], "targeted": [], "campaign": []}
    for name, data in bases.items():
        groups["bases"].append((name, data, tmp / f"base-{name}.sasse"))
    for i, (name, (build, _)) in enumerate(CASES.items()):
        groups["targeted"].append((name, build(bases, tmp), tmp / f"case{i}.sasse"))
    for name, data, p in groups["bases"] + groups["targeted"]:
        p.write_bytes(data)
    mutated = campaign.prepare(bases, tmp / "campaign", DEFAULT_PER_TARGET, DEFAULT_ROOT)
    paths = [p for _, _, p in groups["bases"] + groups["targeted"]] + [p for _, _, p in mutated]
    results = oracle.run_files(paths)
    nb, nt = len(groups["bases"]), len(groups["targeted"])
    return {"bases": {name: r for (name, _, _), r in zip(groups["bases"], results[:nb])},
            "targeted": {name: (data, r) for (name, data, _), r in zip(groups["targeted"], results[nb:nb + nt])},
            "campaign": campaign.judge_all(mutated, results[nb + nt:])}


# ---------------------------------------------------------- the reference itself
@pytest.mark.slow
def test_reference_parser_reads_every_base_as_the_library_does(bases, default_run):
    for name, r in default_run["bases"].items():
        assert r["status"] == "accepted", (name, r)
        assert r["roundtrip"] is None, (name, r["roundtrip"])
        assert oracle.differences(oracle.summary_of_reference(rp.parse(bases[name])), r["summary"]) == [], name


def test_reference_parser_reads_the_golden_file_by_hand_numbers():
    from pathlib import Path

    data = (Path(__file__).parents[1] / "data" / "golden_v1.sasse").read_bytes()
    ref = rp.parse(data)
    h = ref["header"]
    # Header fields read with struct here, independently of the parser's own offsets.
    magic, major, minor, hsize, d, k, b = struct.unpack_from("<4sHHIIII", data)
    assert (magic, major, minor, hsize) == (b"SASS", 1, 0, 64)
    assert (h["version"], h["d"], h["k"], h["bits"]) == ((1, 0), d, k, b)
    assert len(ref["parts"]) == k and all(p["W"].shape[0] == d for p in ref["parts"])
    assert ref["router"] is None or ref["router"].shape == (k - 1, d + 1)


@pytest.mark.parametrize("damage, rule", [
    (lambda b: b[:63], "header.size"),
    (lambda b: b"SASX" + b[4:], "header.magic"),
    (lambda b: edit(b, b"HEAD", 4, "<H", 2), "header.major"),
    (lambda b: b[:60] + bytes([b[60] ^ 1]) + b[61:], "header.crc"),
    (lambda b: edit(b, b"HEAD", 20, "<I", 33), "header.bits"),
    (lambda b: edit(b, b"HEAD", 44, "<B", 3), "header.rotation"),
    (lambda b: edit(b, b"PART", 4, "<I", 0), "part.r"),
    (lambda b: edit(b, b"PART", 0, "<I", 7), "part.index"),
    (lambda b: with_body(b, b"META", lambda m: b'{"a": NaN}'), "META.json"),
    (lambda b: with_body(b, b"META", lambda m: b"[" * 70 + b"]" * 70), "META.json"),
    (lambda b: mutate.Container(mutate.Container.split(b).head,
                                mutate.Container.split(b).sections * 2).join(), "section.duplicate"),
])
def test_reference_parser_refuses_hand_damaged_files(bases, damage, rule):
    with pytest.raises(rp.Refused) as e:
        rp.parse(damage(bases["plain"]))
    assert e.value.rule == rule


@pytest.mark.parametrize("base, tag, off, fmt, value, rule", [
    ("vlad", b"VLAD", 8, "<I", 8, "VLAD.options"),
    ("vlad", b"VLAD", 0, "<I", 3, "VLAD.length"),
    ("vlad", b"VLAD", 20, "<I", 4, "VLAD.orb_levels"),
    ("fisher", b"FISH", 24, "<f", -1.0, "FISH.gmm"),
    ("locf", b"LOCF", 12, "<I", 3, "LOCF.downscale"),
    ("locf", b"LOCF", 8, "<I", 3, "LOCF.octaves"),
    ("locf", b"LOCF", 4, "<I", 1, "LOCF.local"),
    ("landmarks", b"CAMK", 28, "<d", -1.0, "CAMK.focal"),
    ("landmarks", b"LMPQ", 8, "<I", 257, "LMPQ.shape"),
    ("landmarks", b"LMKS", 44 + 6 * 40, "<B", 16, "LMKS.codes"),
    ("landmarks", b"LMKS", 12, "<I", 2, "LMKS.feature"),
    ("stat", b"STAT", 0, "<I", 2, "STAT.version"),
    ("stat", b"STAT", 8, "<Q", 10**6, "STAT.json_length"),
    ("lknd", b"LKND", 0, "<I", 2, "LKND.version"),
    ("lknd", b"LKND", 4, "<I", 0, "LKND.count"),
    ("lknd", b"LKND", 8, "<I", 5, "LKND.code"),
    ("lknd", b"LKND", 12, "<I", 0, "LKND.dim"),
    ("lknd", b"LKND", 16, "<I", 2, "LKND.flags"),
    ("lknd", b"LKND", 20, "<I", 65, "LKND.name"),
    ("lknd", b"LKND", 24, "<B", ord("A"), "LKND.name"),
    ("lknd", b"VLAD", 12, "<I", 259, "VLAD.local"),
    ("lknd", b"VLAD", 4, "<I", 9, "VLAD.D_local"),
    ("lknd", b"LMKS", 12, "<I", 257, "LMKS.feature"),
    ("landmarks", b"LMKS", 0, "<I", 3, "LMKS.version"),
    ("landmarks", b"LMKS", 16, "<I", 0, "LMKS.max_features"),
    ("vlad", b"VLAD", 16, "<I", 2**24 + 1, "VLAD.max_features"),
    ("lmpl", b"LMPL", 0, "<I", 2, "LMPL.version"),
    ("lmpl", b"LMPL", 4, "<I", 1, "LMPL.reserved"),
    ("lmpl", b"LMPL", 8, "<Q", 10**6, "LMPL.json_length"),
])
def test_reference_parser_refuses_each_section_rule(bases, base, tag, off, fmt, value, rule):
    with pytest.raises(rp.Refused) as e:
        rp.parse(edit(bases[base], tag, off, fmt, value))
    assert e.value.rule == rule


@pytest.mark.parametrize("damage, rule", [
    (lambda b: pool_json(b, lambda h: h.update(seed=2**32)), "LMPL.member"),
    (lambda b: pool_json(b, lambda h: h.update(n_frames=0)), "LMPL.member"),
    (lambda b: pool_json(b, lambda h: h.update(pq_bits=True)), "LMPL.member"),
    (lambda b: pool_json(b, lambda h: h.update(voxel=0)), "LMPL.member"),
    (lambda b: pool_json(b, lambda h: h.update(source="lidar")), "LMPL.member"),
    (lambda b: pool_json(b, lambda h: h["arrays"][1].__setitem__(1, "<f4")), "LMPL.dtype"),
    (lambda b: pool_json(b, lambda h: h["arrays"][1].__setitem__(2, [2**41, 0])), "LMPL.shape"),
    (lambda b: pool_json(b, lambda h: h["arrays"].append(list(h["arrays"][0]))), "LMPL.arrays"),
    (lambda b: pool_json(b, lambda h: h["arrays"].pop()), "LMPL.trailing"),
    (lambda b: pool_json(b, lambda h: h.update(n=h["n"] - 1)), "LMPL.array_shape"),
    (lambda b: pool_json(b, lambda h: h.update(dim=64)), "LMPL.array_shape"),
    (lambda b: pool_json(b, lambda h: h["arrays"].__setitem__(slice(1, 3), h["arrays"][2:0:-1])), "LMPL.padding"),
    (lambda b: _pool_with(b, lambda p: p[:-4]), "LMPL.truncated"),
    (lambda b: edit(b, b"LMPL", pool_layout(b)[1]["counts"][0] + 4 * 3, "<I", 0), "LMPL.counts"),
    (lambda b: edit(b, b"LMPL", pool_layout(b)[1]["frame_offsets"][0] + 4, "<I", 0), "LMPL.offsets"),
    (lambda b: edit(b, b"LMPL", pool_layout(b)[1]["frames"][0], "<I", 10), "LMPL.frames"),
    (lambda b: edit(b, b"LMPL", pool_layout(b)[1]["positions"][0], "<d", float("nan")), "LMPL.finite"),
    (lambda b: pool_json(b, lambda h: h.update(pq_bits=5)), "LMPL.pq"),
    (lambda b: _lknd_variant(b, drop=(b"LMKS",)), "LMPL.companions"),
])
def test_reference_parser_refuses_each_pool_rule(bases, damage, rule):
    with pytest.raises(rp.Refused) as e:
        rp.parse(damage(bases["lmpl"]))
    assert e.value.rule == rule


def test_the_reference_pool_is_the_written_pool(bases):
    """The reference's LMPL content is what base_files wrote (pool_section of lmpl_pool)."""
    import base_files

    P, D, F, raw, C = base_files.lmpl_pool(np.random.default_rng(5))
    got = rp.parse(bases["lmpl"])["pool"]
    assert got["header"] == {**base_files.LMPL_SETTINGS, "n": len(P), "dim": D.shape[1], "observations": raw}
    a = got["arrays"]
    assert np.array_equal(a["positions"], P) and np.array_equal(a["descriptors"], D.astype(np.float16))
    assert np.array_equal(a["counts"], C)
    assert np.array_equal(a["frame_offsets"], np.cumsum([0] + [len(f) for f in F]))
    assert np.array_equal(a["frames"], np.concatenate(F))
    assert len(a["frames"]) % 2 == 1 and len(P) % 2 == 1            # padding after counts and after frames


@pytest.mark.parametrize("damage, msg", [
    (lambda b: pool_json(b, lambda h: h["arrays"].__setitem__(slice(1, 3), h["arrays"][2:0:-1])),
     r"'LMPL' section: padding byte after array counts: expected 0, found \d+"),
    (lambda b: _pool_with(b, lambda p: p[:-4]),
     r"'LMPL' section: padding after array frames: expected 4 zero bytes to the next multiple of 8, found 0"),
    (lambda b: edit(b, b"LMPL", pool_layout(b)[1]["counts"][0] + pool_layout(b)[1]["counts"][1], "<B", 9),
     r"'LMPL' section: padding byte after array counts: expected 0, found 9"),
    (lambda b: edit(b, b"LMPL", 16 + pool_layout(b)[0], "<B", 32),
     r"'LMPL' section: padding byte after the JSON header: expected 0, found 32"),
])
def test_the_padding_inside_lmpl_is_there_and_zero(bases, damage, msg):
    """The reader checks the padding STAT and LMPL put after their JSON and each array (it
    never read it: two arrays swapped in the list loaded the descriptors' bytes as counts)."""
    from sasse import _core

    data = damage(bases["lmpl"])
    with pytest.raises(rp.Refused):
        rp.parse(data)
    with pytest.raises(_core.FormatError, match=r"^m: byte \d+: " + msg):
        _core.Model.from_bytes(data, "m")


# --------------------------------------------------------------- the oracle itself
def test_the_oracle_reports_a_crash_a_hang_and_an_untyped_error_and_goes_on(tmp_path, bases):
    worker = tmp_path / "fake_worker.py"
    worker.write_text(textwrap.dedent("""
        import json, os, sys, time
        for p in open(sys.argv[1]).read().split():
            if "crash" in p:
                os.abort()
            if "hang" in p:
                time.sleep(60)
            err = "KeyError" if "keyerror" in p else "FormatError"
            print(json.dumps({"status": "refused", "error_type": err, "message": p + ": byte 0: x", "path": p}),
                  flush=True)
    """))
    names = ["a", "crash", "b", "hang", "keyerror", "c"]
    paths = []
    for n in names:
        (tmp_path / f"{n}.sasse").write_bytes(bases["plain"][:10])
        paths.append(tmp_path / f"{n}.sasse")
    got = oracle.run_files(paths, timeout=1, worker=worker)
    assert [r["status"] for r in got] == ["refused", "crash", "refused", "hang", "refused", "refused"]
    assert got[1]["signal"] == 6
    kinds = [campaign.judge(mutate.Mutation((0,), n, bases["plain"][:10]), r)[0] for n, r in zip(names, got)]
    assert kinds == ["ok", "fail", "ok", "fail", "fail", "ok"]


def test_mutations_reproduce_from_their_seed(bases):
    a = list(mutate.mutations(bases["landmarks"], b"LMKS", 30, 11))
    b = [mutate.mutate(bases["landmarks"], m.seed, b"LMKS") for m in a]
    assert [(m.op, m.data) for m in a] == [(m.op, m.data) for m in b]
    assert len({m.data for m in a}) > 20          # they differ


# ---------------------------------------------------------------- the campaigns
def _assert_campaign(res):
    text = campaign.report(res)
    print("\n" + text)
    assert not res["failures"], text
    assert res["counts"][("ok", "accepted")] > 0 and res["counts"][("ok", "refused")] > 0


@pytest.mark.slow
def test_default_campaign(default_run):
    """20 mutations per target section (420 files; with the other default cases in one
    child run, about 25 s here)."""
    _assert_campaign(default_run["campaign"])


@pytest.mark.campaign
def test_campaign(bases, tmp_path):
    """500 mutations per target section (10,500 files)."""
    _assert_campaign(campaign.run(bases, tmp_path / "m", 500, 1))


# ------------------------------------------------------- known disagreements, one each
def _stat_arrays_at(data: bytes) -> int:
    body = next(s for s in mutate.Container.split(data).sections if s[0] == b"STAT")[2]
    J = struct.unpack_from("<Q", body, 8)[0]
    return 16 + J + (-J % 8)


def _set_in_stat(data, rel, fmt, value):
    return edit(data, b"STAT", _stat_arrays_at(data) + rel, fmt, value)


def _landmarks_of_dsub(data, dsub):
    """The landmarks base with a PQ codebook of sub-vectors of ``dsub`` (m = 8)."""
    from sasse.landmarks import LandmarkMapData

    rng = np.random.default_rng(3)
    lm = LandmarkMapData.from_arrays(rng.normal(size=(40, 3)), rng.integers(0, 16, (40, 8)),
                                     rng.random((8, 16, dsub)).astype(np.float16),
                                     {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480})
    c = mutate.Container.split(data)
    new = {t: b for t, b, _ in lm.sections()}
    for s in c.sections:
        s[2] = new.get(s[0], s[2])
    return c.join()


def _fisher_of_kind(local, D, tmp):
    """A model with a hand-written FISH section of local kind ``local`` (K = 1)."""
    from sasse import model_io
    from base_files import _fit

    rng = np.random.default_rng(4)
    body = struct.pack("<IIIIII", 1, D, 3, local, 300, 8) + np.concatenate(
        [[1.0], rng.random(D), rng.random(D) + 0.5]).astype("<f4").tobytes()
    model_io.save(_fit(2 * D, r=4), tmp / "fish.sasse", descriptor="fisher", extra_sections=[(b"FISH", body, 0)])
    return (tmp / "fish.sasse").read_bytes()


def _lknd_variant(data, rows=None, lmks_feature=None, lmks_version=None, drop=()):
    """The lknd base with other LKND rows, another LMKS feature or version, or
    sections dropped."""
    import base_files

    c = mutate.Container.split(data)
    c.sections = [s for s in c.sections if s[0] not in drop]
    for s in c.sections:
        if s[0] == b"LKND" and rows is not None:
            s[2] = base_files.lknd_body(rows)
        if s[0] == b"LMKS":
            b = bytearray(s[2])
            if lmks_feature is not None:
                struct.pack_into("<I", b, 12, lmks_feature)
            if lmks_version is not None:
                struct.pack_into("<I", b, 0, lmks_version)
            s[2] = bytes(b)
    return c.join()


STAT_LABELS = 2 * 16 * 8 + 136          # after centers (2, 16) and router (1, 17), padded
#: The rows of the known disagreements of the first campaign (the Python readers), each
#: now a refusal by the C++ reader, or an acceptance where the doc allows the file; and
#: the rules of LKND and LMKS version 2.  name: (build(bases, tmp), xfail reason or None).
CASES = {
    "header reserved byte 50 = 1": (lambda B, t: edit(B["plain"], b"HEAD", 50, "<B", 1), None),
    "a 1.0 file with decoder byte 27 = 1": (lambda B, t: edit(B["vlad"], b"HEAD", 6, "<H", 0), None),
    "a 1.1 file with rotation byte 44 = 1": (lambda B, t: edit(B["locf"], b"HEAD", 6, "<H", 1), None),
    "PART reserved u32 = 1": (lambda B, t: edit(B["plain"], b"PART", 12, "<I", 1), None),
    "last section without its padding": (lambda B, t: unpadded(B["plain"]), None),
    "nonzero padding byte": (lambda B, t: nonzero_padding(B["plain"]), None),
    "VLAD of ORB with D = 128": (lambda B, t: edit(B["vlad"], b"VLAD", 12, "<I", 2), None),
    "FISH of ORB with D = 128": (lambda B, t: edit(B["fisher"], b"FISH", 12, "<I", 2), None),
    "LMKS max_features = 0": (lambda B, t: edit(B["landmarks"], b"LMKS", 16, "<I", 0), None),
    "LMPQ of m dsub = 64": (lambda B, t: _landmarks_of_dsub(B["landmarks"], 8),
                            "m dsub is not checked against the map feature's dimension (rootsift-map: 128)"),
    "FISH of AKAZE (D = 488)": (lambda B, t: _fisher_of_kind(3, 488, t), None),
    "FISH max_features = 2^31": (lambda B, t: edit(B["fisher"], b"FISH", 16, "<I", 2**31), None),
    "VLAD max_features = 2^24 + 1": (lambda B, t: edit(B["vlad"], b"VLAD", 16, "<I", 2**24 + 1), None),
    "VLAD codebook[0] = NaN": (lambda B, t: edit(B["vlad"], b"VLAD", 24, "<f", float("nan")), None),
    "FISH variance[0] = 0": (lambda B, t: edit(B["fisher"], b"FISH", 24 + 4 + 4 * 128, "<f", 0.0), None),
    "LMKS centre x = 1e300": (lambda B, t: edit(B["landmarks"], b"LMKS", 20, "<d", 1e300), None),
    "STAT 0.Sxy of shape (16, -1)": (lambda B, t: stat_json(B["stat"], lambda h: h["arrays"][6].__setitem__(2, [16, -1])),
                                     None),
    "STAT reserved u32 = 1": (lambda B, t: edit(B["stat"], b"STAT", 4, "<I", 1), None),
    "STAT n of k + 1 parts": (lambda B, t: stat_json(B["stat"], lambda h: h["n"].append(5)), None),
    "STAT 8 bytes after the arrays": (lambda B, t: with_body(B["stat"], b"STAT", lambda b: b + b"\0" * 8), None),
    "STAT centers[0] = NaN": (lambda B, t: _set_in_stat(B["stat"], 0, "<d", float("nan")), None),
    "STAT label 7 for k = 2": (lambda B, t: _set_in_stat(B["stat"], STAT_LABELS, "<H", 7), None),
    "STAT 0.mean_x of shape (4, 4)": (lambda B, t: stat_json(B["stat"], lambda h: h["arrays"][3].__setitem__(2, [4, 4])),
                                      None),
    "STAT n shorter than k": (lambda B, t: stat_json(B["stat"], lambda h: h["n"].pop()), None),
    "STAT d = 10^9 in the JSON": (lambda B, t: stat_json(B["stat"], lambda h: h.update(d=10**9)), None),
    "CAMK fx = inf": (lambda B, t: edit(B["landmarks"], b"CAMK", 20, "<d", float("inf")), None),
    "CAMK width = 2^31": (lambda B, t: edit(B["landmarks"], b"CAMK", 8, "<I", 2**31), None),
    "CAMK width = 2^20": (lambda B, t: edit(B["landmarks"], b"CAMK", 8, "<I", 2**20), None),
    "CAMK cx = 641 (outside the image)": (lambda B, t: edit(B["landmarks"], b"CAMK", 36, "<d", 641.0), None),
    "CAMK model id 17 (unsupported)": (lambda B, t: edit(B["landmarks"], b"CAMK", 4, "<I", 17), None),
    "CAMK of 3 parameters for PINHOLE": (lambda B, t: edit(B["landmarks"], b"CAMK", 16, "<I", 3), None),
    "LMKS max_features = 2^24 + 1": (lambda B, t: edit(B["landmarks"], b"LMKS", 16, "<I", 2**24 + 1), None),
    "VLAD max_features = 2^31": (lambda B, t: edit(B["vlad"], b"VLAD", 16, "<I", 2**31), None),
    "VLAD of SIFT with orb_levels 4": (lambda B, t: edit(B["vlad"], b"VLAD", 20, "<I", 4), None),
    "VLAD of ORB with max_features 0": (lambda B, t: edit(B["locf"], b"VLAD", 16, "<I", 0), None),
    # LKND and LMKS version 2
    "a version-1 LMKS of feature 1 (read as 5)": (lambda B, t: edit(B["landmarks"], b"LMKS", 0, "<I", 1), None),
    "a version-1 LMKS of feature 5": (lambda B, t: edit(edit(B["landmarks"], b"LMKS", 0, "<I", 1), b"LMKS", 12,
                                                         "<I", 5), None),
    "a version-2 LMKS of feature 1 (rootsift)": (lambda B, t: edit(B["landmarks"], b"LMKS", 12, "<I", 1), None),
    "a version-2 LMKS of ORB (binary)": (lambda B, t: edit(B["landmarks"], b"LMKS", 12, "<I", 2), None),
    "LMKS version 3": (lambda B, t: edit(B["landmarks"], b"LMKS", 0, "<I", 3), None),
    "a VLAD of user kind 256 without LKND": (lambda B, t: _lknd_variant(B["lknd"], drop=(b"LKND",)), None),
    "an LMKS of the binary user kind 257": (lambda B, t: _lknd_variant(B["lknd"], lmks_feature=257), None),
    "an LKND row named 'orb'": (lambda B, t: _lknd_variant(B["lknd"], rows=((256, 8, 0, b"orb"),
                                                                            (258, 128, 0, b"my_feat"))), None),
    "an LKND row of code 255": (lambda B, t: _lknd_variant(B["lknd"], rows=((255, 8, 0, b"desc8"),
                                                                            (258, 128, 0, b"my_feat"))), None),
    "two LKND rows of code 256": (lambda B, t: _lknd_variant(B["lknd"], rows=((256, 8, 0, b"desc8"),
                                                                              (256, 128, 0, b"my_feat"))), None),
    "an LKND row of dim 9 named by a VLAD of D = 8": (
        lambda B, t: _lknd_variant(B["lknd"], rows=((256, 9, 0, b"desc8"), (258, 128, 0, b"my_feat"))), None),
    "an LKND row with flags 2": (lambda B, t: _lknd_variant(B["lknd"], rows=((256, 8, 2, b"desc8"),
                                                                             (258, 128, 0, b"my_feat"))), None),
    "an LKND row named 'Upper'": (lambda B, t: _lknd_variant(B["lknd"], rows=((256, 8, 0, b"Upper"),
                                                                              (258, 128, 0, b"my_feat"))), None),
    "an LKND row (258) that no section names": (lambda B, t: _lknd_variant(B["lknd"], drop=(b"CAMK", b"LMPQ", b"LMKS")),
                                            None),
    # LMPL: the padding the reader did not read, the rules between it and its map, and
    # files the doc allows
    "LMPL counts and descriptors swapped in the list": (
        lambda B, t: pool_json(B["lmpl"], lambda h: h["arrays"].__setitem__(slice(1, 3), h["arrays"][2:0:-1])), None),
    "LMPL without the last array's padding": (lambda B, t: _pool_with(B["lmpl"], lambda p: p[:-4]), None),
    "LMPL a nonzero byte in the JSON's padding": (
        lambda B, t: edit(B["lmpl"], b"LMPL", 16 + pool_layout(B["lmpl"])[0], "<B", 1), None),
    "LMPL without its LMKS": (lambda B, t: _lknd_variant(B["lmpl"], drop=(b"LMKS",)), None),
    "LMPL without its map": (lambda B, t: _lknd_variant(B["lmpl"], drop=(b"CAMK", b"LMPQ", b"LMKS")), None),
    "LMPL pq_bits 6 beside ks = 16": (lambda B, t: pool_json(B["lmpl"], lambda h: h.update(pq_bits=6)), None),
    "LMPL dim 64 beside m dsub = 128": (lambda B, t: pool_json(B["lmpl"], lambda h: h.update(dim=64)), None),
    "LMPL seed = 2^32": (lambda B, t: pool_json(B["lmpl"], lambda h: h.update(seed=2**32)), None),
    "LMPL map_bytes = 2^40 + 1": (lambda B, t: pool_json(B["lmpl"], lambda h: h.update(map_bytes=2**40 + 1)), None),
    "LMPL frame 10 of n_frames = 10": (
        lambda B, t: edit(B["lmpl"], b"LMPL", pool_layout(B["lmpl"])[1]["frames"][0], "<I", 10), None),
    "LMPL n_landmarks above n (loads)": (lambda B, t: pool_json(B["lmpl"], lambda h: h.update(n_landmarks=10**6)),
                                         None),
    "LMPL voxel the integer 1 (loads)": (lambda B, t: pool_json(B["lmpl"], lambda h: h.update(voxel=1)), None),
    "LMPL a member of another name (loads)": (lambda B, t: pool_json(B["lmpl"], lambda h: h.update(note="x")), None),
    "LMPL an array of another name (loads)": (
        lambda B, t: _pool_with(pool_json(B["lmpl"], lambda h: h["arrays"].append(["extra", "<f8", [2]])),
                                lambda p: p + np.array([1.0, 2.0], "<f8").tobytes()), None),
    "LMPL a flagged-required LMPL (loads: the tag is known)": (
        lambda B, t: _flags(B["lmpl"], b"LMPL", 1), None),
}


def _flags(data: bytes, tag: bytes, flags: int) -> bytes:
    c = mutate.Container.split(data)
    for s in c.sections:
        if s[0] == tag:
            s[1] = flags
    return c.join()


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=why) if why else ())
                                  for n, (_, why) in CASES.items()])
@pytest.mark.slow
def test_known_disagreement(default_run, name):
    data, r = default_run["targeted"][name]
    kind, text = campaign.judge(mutate.Mutation((name,), name, data), r)
    assert kind == "ok", f"{name}: {kind}: {text}"


@pytest.mark.parametrize("name, damage", [
    ("CAMK fx = inf", lambda B: edit(B["landmarks"], b"CAMK", 20, "<d", float("inf"))),
    ("CAMK width = 2^31", lambda B: edit(B["landmarks"], b"CAMK", 8, "<I", 2**31)),
    ("LMKS max_features = 2^24 + 1", lambda B: edit(B["landmarks"], b"LMKS", 16, "<I", 2**24 + 1)),
])
def test_localizer_load_alone_refuses_what_the_landmark_reader_refuses(bases, tmp_path, name, damage):
    """``Localizer.load`` has no reader of its own: the C++ reader refuses the file,
    naming the file, the byte and the section."""
    import sasse

    p = tmp_path / "m.sasse"
    p.write_bytes(damage(bases))
    with pytest.raises(rp.Refused):
        rp.parse(p.read_bytes())
    with pytest.raises(sasse.FormatError, match=rf"^{p}: byte \d+: '(CAMK|LMKS)' section: "):
        sasse.Localizer.load(p)
