"""Model files: the reader's format-level rules (duplicate and non-ASCII
tags, strict bounded META JSON, the header checked before the payload is read, paths)
and the verified, atomic save (docs/bad-input.md lists each case and its error)."""
import errno
import json
import re
import os
import signal
import stat
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import sasse
from sasse import _core, model_io
from sasse.estimator import SASSE
from sasse.model_io import ModelSaveError
from sasse.synthetic import make_scene

GOLDEN = Path(__file__).parent / "data" / "golden_v1.sasse"
HDR = 64


def sections_file(base: bytes, extra) -> bytes:
    """``base`` with the sections ``extra`` = [(tag, flags, body)] appended, counts and CRCs fixed
    (an independent writer: struct + zlib, as docs/model-format.md defines the layout)."""
    import zlib

    head, payload = bytearray(base[:HDR]), bytearray(base[HDR:])
    for tag, flags, body in extra:
        payload += struct.pack("<4sIQ", tag, flags, len(body)) + body + b"\0" * ((-len(body)) % 8)
    n = struct.unpack_from("<I", head, 28)[0]
    struct.pack_into("<IQI", head, 28, n + len(extra), len(payload), zlib.crc32(bytes(payload)))
    struct.pack_into("<I", head, 60, zlib.crc32(bytes(head[:60])))
    return bytes(head) + bytes(payload)


#: An LKND section (docs/model-format.md) with user feature kinds 256 (D = 8) and 257
#: (D = 4), for well-formed descriptor sections of the d = 8 model below.
KINDS = (b"LKND", 0, struct.pack("<II", 1, 2) + struct.pack("<IIII", 256, 8, 0, 2) + b"u8\0\0"
         + struct.pack("<IIII", 257, 4, 0, 2) + b"u4\0\0")


def valid_body(tag: bytes, d: int = 8) -> bytes:
    """A well-formed VLAD (K = 1, D = d, user kind 256) or FISH (K = 1, D = d / 2, user
    kind 257) body for a model of dimension d = 8 with the KINDS section (the reader
    validates every known section at load); other tags: junk."""
    if tag == b"VLAD":
        return struct.pack("<6I", 1, d, 7, 256, 0, 8) + np.arange(d, dtype="<f4").tobytes()
    if tag == b"FISH":
        D = d // 2
        return struct.pack("<6I", 1, D, 3, 257, 0, 8) + np.ones(1 + 2 * D, "<f4").tobytes()
    return b"x" * 24


@pytest.fixture(scope="module")
def plain():
    """A model file without META (the golden file has one)."""
    sc = make_scene(300, 5, d=8, seed=3)
    est = SASSE(r=4, random_state=0).fit(sc.X_train, sc.poses_train)
    return model_io.encode_model(est.export_arrays("float16"), metadata=None)


@pytest.fixture(scope="module")
def est(small_scene):
    return SASSE(r=10, n_clusters=2, encoding="thermometer", precision=16, random_state=0).fit(
        small_scene.X_train, small_scene.poses_train)


@pytest.fixture(scope="module")
def other(small_scene):
    return SASSE(r=6, encoding="gray", precision=8, random_state=1).fit(small_scene.X_train, small_scene.poses_train)


# ------------------------------------------------------------------ the reader
@pytest.mark.parametrize("tag", [b"VLAD", b"FISH", b"ABCD"])
def test_duplicate_optional_sections_are_refused(plain, tag):
    # Two VLAD sections: C++ VladEncoder.from_model would take the first, Python the last.
    data = sections_file(plain, [KINDS, (tag, 0, valid_body(tag)), (tag, 0, valid_body(tag))])
    with pytest.raises(sasse.FormatError, match=f"duplicate '{tag.decode()}' section") as info:
        _core.Model.from_bytes(data, "dup")
    assert info.value.offset > HDR
    _core.Model.from_bytes(sections_file(plain, [KINDS, (tag, 0, valid_body(tag))]), "one")   # one is fine


@pytest.mark.parametrize("tag", [b"\xffABC", b"AB\x00C", b"AB C", b"\xc3\xa9AB"])
def test_non_ascii_tags_are_refused_at_load(plain, tag):
    with pytest.raises(sasse.FormatError, match="section tag: expected 4 printable ASCII characters"):
        _core.Model.from_bytes(sections_file(plain, [(tag, 0, b"body")]), "tag")


@pytest.mark.parametrize("meta, why", [
    (b"not json", "expected a JSON object"),
    (b"[1, 2]", "expected a JSON object"),
    (b'{"a": NaN}', "invalid JSON value"),
    (b'{"a": Infinity}', "invalid JSON value"),
    (b'{"a": 1} x', "trailing characters"),
    (b'{"a": 01}', "expected ',' or '}'"),
    (b'{"a": "\\q"}', "invalid escape"),
    (b'{"a": "\x01"}', "control character"),
    (b'{"a": [1, 2}', "expected ',' or ']'"),
    (b'{"a": tru}', "invalid JSON value"),
    (b'{"a": "open', "unterminated JSON string"),
    (b'{1: 2}', "expected a string key"),
])
def test_meta_that_is_not_strict_json_is_refused_at_load(plain, meta, why):
    with pytest.raises(sasse.FormatError, match=f"'META' section: expected a UTF-8 JSON object, found {why}"):
        _core.Model.from_bytes(sections_file(plain, [(b"META", 0, meta)]), "meta")


def test_meta_nesting_is_bounded(plain):
    cap = _core.MAX_META_DEPTH
    ok = b'{"a": ' + b"[" * (cap - 1) + b"]" * (cap - 1) + b"}"
    m = _core.Model.from_bytes(sections_file(plain, [(b"META", 0, ok)]), "ok")
    assert json.loads(m.metadata_json) == m.metadata               # no RecursionError
    deep = b'{"a": ' + b"[" * cap + b"]" * cap + b"}"
    with pytest.raises(sasse.FormatError, match="nested deeper than the cap of 64"):
        _core.Model.from_bytes(sections_file(plain, [(b"META", 0, deep)]), "deep")
    huge = b'{"a": ' + b"[" * 100000 + b"]" * 100000 + b"}"           # was a RecursionError
    with pytest.raises(sasse.FormatError, match="nested deeper"):
        _core.Model.from_bytes(sections_file(plain, [(b"META", 0, huge)]), "huge")
    good = b'{"k": [1, -2.5e-3, true, false, null, "\\u00e9\\n", {"x": {}}], "e": []}'
    assert _core.Model.from_bytes(sections_file(plain, [(b"META", 0, good)]), "g").metadata == json.loads(good)


def _read_bytes_of_this_process():
    with open("/proc/self/io") as f:
        return int(next(line for line in f if line.startswith("rchar:")).split()[1])


@pytest.mark.parametrize("head", ["zeros", "golden header"])
def test_a_1gib_file_fails_before_its_payload_is_read(tmp_path, head):
    p = tmp_path / "big.sasse"
    with open(p, "wb") as f:
        if head != "zeros":
            f.write(GOLDEN.read_bytes()[:HDR])
        f.truncate(1 << 30)                                      # sparse: no disk used
    before, t0 = _read_bytes_of_this_process(), time.perf_counter()
    pattern = "bad magic" if head == "zeros" else "payload size: header says .* \\(trailing bytes\\)"
    with pytest.raises(sasse.FormatError, match=pattern):
        sasse.load(p)
    assert _read_bytes_of_this_process() - before < 1 << 20      # was 1 GiB
    assert time.perf_counter() - t0 < 0.5                        # was 6.5 s
    with open(p, "r+b") as f:
        f.truncate((1 << 30) + 1)
    with pytest.raises(sasse.FormatError, match="exceeds the cap of 1073741824 bytes"):
        sasse.load(p)


def test_nul_in_a_path_is_refused(tmp_path):
    p = tmp_path / "m.sasse"
    p.write_bytes(GOLDEN.read_bytes())
    for bad in (f"{p}\0x", os.fsencode(p) + b"\0x"):
        with pytest.raises(sasse.FormatError, match=r"path holds a NUL byte at position \d+") as info:
            sasse.load(bad)                                     # used to load m.sasse
        assert info.value.offset is None


def test_any_pathlike_or_bytes_path_loads(tmp_path):
    raw = os.fsencode(tmp_path) + b"/caf\xe9.sasse"              # not UTF-8
    with open(raw, "wb") as f:
        f.write(GOLDEN.read_bytes())
    want = sasse.Model.load(GOLDEN).predict_batch(np.zeros((2, 16), np.float32))
    for p in (raw, os.fsdecode(raw), Path(os.fsdecode(raw))):
        np.testing.assert_array_equal(sasse.Model.load(p).predict_batch(np.zeros((2, 16), np.float32)), want)
    missing = os.fsdecode(os.fsencode(tmp_path) + b"/no\xe9.sasse")
    with pytest.raises(FileNotFoundError, match="ENOENT") as info:
        sasse.load(missing)
    assert info.value.filename == missing


def test_os_errors_are_named(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.symlink_to(b)
    b.symlink_to(a)
    with pytest.raises(OSError, match=r"Too many levels of symbolic links \(ELOOP\)") as info:
        sasse.load(a)
    assert info.value.errno == errno.ELOOP and not isinstance(info.value, FileNotFoundError)
    f = tmp_path / "file"
    f.write_bytes(b"x")
    with pytest.raises(NotADirectoryError, match=r"ENOTDIR"):
        sasse.load(f / "m.sasse")
    fifo = tmp_path / "fifo.sasse"
    os.mkfifo(fifo)
    with pytest.raises(sasse.FormatError, match=r"not a regular file \(a FIFO\)"):
        sasse.load(fifo)                                         # never opened: no hang


def test_unreadable_folder_and_file_say_eacces(tmp_path):
    """As an unprivileged user (root reads anything, so the test drops to nobody)."""
    d = tmp_path / "locked"
    d.mkdir()
    (d / "m.sasse").write_bytes(GOLDEN.read_bytes())
    f = tmp_path / "m000.sasse"
    f.write_bytes(GOLDEN.read_bytes())
    f.chmod(0)
    d.chmod(0o700)
    tmp_path.chmod(0o755)
    for parent in tmp_path.parents:
        if parent.stat().st_mode & 0o001 == 0 and os.geteuid() == 0:
            parent.chmod(parent.stat().st_mode | 0o001)          # pytest's base folders are 0700
    code = textwrap.dedent(f"""
        import os, sasse
        sasse.load({str(GOLDEN)!r})     # import the load path now: after setuid the interpreter's
                                        # own stdlib may be unreadable (e.g. under a 0700 /root)
        if os.geteuid() == 0:
            os.setgid(65534); os.setuid(65534)
        for p in ({str(d / 'm.sasse')!r}, {str(f)!r}):
            try:
                sasse.load(p)
            except PermissionError as e:
                print(type(e).__name__, e.errno, e.strerror)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines == ["PermissionError 13 Permission denied (EACCES)"] * 2, out


# -------------------------------------------------------------------- the save
def test_saved_file_predicts_what_the_estimator_predicts(est, small_scene, tmp_path):
    X = small_scene.X_test
    for dtype in ("float16", "float32"):
        e = SASSE(**{**est.get_params(), "dtype": dtype}).fit(small_scene.X_train, small_scene.poses_train)
        m = sasse.Model.load(e.save(tmp_path / f"{dtype}.sasse"))
        assert m.storage == dtype
        np.testing.assert_array_equal(m.predict_batch(X.astype(np.float32)), e.predict(X))
        np.testing.assert_array_equal([r.pose for r in sasse.Localizer.load(tmp_path / f"{dtype}.sasse").localize(X)],
                                      [r.pose for r in sasse.Localizer(e).localize(X)])


def test_storage_is_one_count_at_the_stored_dtype(est, tmp_path):
    path = est.save(tmp_path / "m.sasse")
    st = model_io.storage(est)
    assert st == model_io.storage(sasse.Model.load(path)) == model_io.describe(path)["storage_bytes"]
    assert st == sasse.Localizer(est).storage_bytes() == sasse.Localizer.load(path).storage_bytes()
    # independent count from the exported arrays, float16 weights
    a = est.export_arrays("float16")
    w = sum(p["W"].size for p in a["parts"]) * 2
    z = sum(p["Z"].size for p in a["parts"]) * 2
    assert (st["W"], st["Z"], st["router"]) == (w, z, a["router"].size * 2)
    assert st["model"] == w + z + a["router"].size * 2 + sum(4 * (p["c"].size + p["mu"].size) + 168
                                                             for p in a["parts"])
    assert st["descriptor"] == 0 and st["total"] == st["model"] and st["dtype"] == "float16"


def _keeps(path, before):
    assert path.read_bytes() == before
    assert sorted(os.listdir(path.parent)) == [path.name]


def test_overflowing_float16_weights_are_not_saved(small_scene, tmp_path, other):
    # tiny descriptors and a tiny alpha: W beyond float16's 65504 (saved inf before)
    X = small_scene.X_train * 1e-6
    bad = SASSE(r=6, alpha=1e-12, random_state=0).fit(X, small_scene.poses_train)
    assert np.abs(bad.parts_[0].W).max() > 65504
    p = other.save(tmp_path / "m.sasse")
    before = p.read_bytes()
    with pytest.raises(ModelSaveError, match=r"values of W of part 0 overflow float16 .*save with dtype='float32'") as e:
        bad.save(p, dtype="float16")
    assert e.value.cause == "overflow"
    _keeps(p, before)
    bad.save(p, dtype="float32")                                # float32 holds it
    np.testing.assert_array_equal(sasse.Model.load(p).predict_batch(X[:20].astype(np.float32)),
                                  bad.core_model("float32").predict_batch(X[:20].astype(np.float32)))


def test_float16_rounding_that_changes_predictions_is_not_saved(small_scene, tmp_path, other):
    X = small_scene.X_train * 1e8                                # most of W underflows float16
    bad = SASSE(r=10, encoding="thermometer", precision=16, random_state=0).fit(X, small_scene.poses_train)
    p = other.save(tmp_path / "m.sasse")
    before = p.read_bytes()
    with pytest.raises(ModelSaveError, match=r"float16 rounding changes the predictions on the training "
                                             r"descriptors: 90th percentile .* save with dtype='float32'") as e:
        bad.save(p, dtype="float16")
    assert e.value.cause == "rounding"
    _keeps(p, before)
    bad.save(p, dtype="float32")


@pytest.mark.parametrize("extra, pattern", [
    ([(b"META", b"{}", 0)], "section tag 'META' is reserved"),
    ([(b"ROUT", b"", 1)], "section tag 'ROUT' is reserved"),
    ([(b"PART", b"", 1)], "section tag 'PART' is reserved"),
    ([(b"ABCD", b"x", 1)], "section 'ABCD' has the required flag"),
    ([(b"ABCD", b"x", 0), (b"ABCD", b"y", 0)], "duplicate section tag 'ABCD'"),
    ([(b"AB\xffC", b"x", 0)], "section tag must be 4 printable ASCII bytes"),
    ([(b"ABC", b"x", 0)], "section tag must be 4 printable ASCII bytes"),
])
def test_reserved_duplicate_and_required_tags_are_refused_on_write(est, tmp_path, extra, pattern):
    p = est.save(tmp_path / "m.sasse")
    before = p.read_bytes()
    with pytest.raises(ValueError, match=pattern):
        model_io.save(est, p, extra_sections=extra)
    _keeps(p, before)


def test_nan_metadata_is_not_saved(est, tmp_path):
    with pytest.raises(ValueError, match="metadata must be strict JSON"):
        est.save(tmp_path / "m.sasse", metadata={"x": float("nan")})
    assert os.listdir(tmp_path) == []


def test_special_targets_are_refused(est, tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(ModelSaveError, match="is a FIFO; a model is saved only over a regular file"):
        est.save(fifo)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    with pytest.raises(ModelSaveError, match="is a character device"):
        est.save("/dev/null")                                   # as root this replaced /dev/null
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    with pytest.raises(ModelSaveError, match="is a directory"):
        est.save(tmp_path)
    with pytest.raises(ModelSaveError, match="folder .*missing does not exist"):
        est.save(tmp_path / "missing" / "m.sasse")
    p = est.save(tmp_path / "m.sasse")
    os.link(p, tmp_path / "hard")
    with pytest.raises(ModelSaveError, match="has 2 hard links"):
        est.save(p)
    assert os.stat(p).st_ino == os.stat(tmp_path / "hard").st_ino
    assert sorted(os.listdir(tmp_path)) == ["fifo", "hard", "m.sasse"]


def test_symlinks_are_written_through(est, other, tmp_path):
    real = other.save(tmp_path / "real.sasse")
    link = tmp_path / "link.sasse"
    link.symlink_to("real.sasse")
    est.save(link)
    assert link.is_symlink() and os.readlink(link) == "real.sasse"
    assert sasse.Model.load(real).num_parts == 2                      # the target got the new model
    dangling = tmp_path / "dangling.sasse"
    dangling.symlink_to("new.sasse")
    est.save(dangling)
    assert dangling.is_symlink() and (tmp_path / "new.sasse").is_file()


_CHILD = """
import os, sys, time, signal
import numpy as np
from sasse import model_io
from sasse.estimator import SASSE
from sasse.synthetic import make_scene
sc = make_scene(300, 5, d=32, seed=3)
est = SASSE(r=4, random_state=0).fit(sc.X_train, sc.poses_train)
real_fsync = os.fsync
def slow_fsync(fd):
    print("writing", flush=True)
    time.sleep(30)
    real_fsync(fd)
model_io.os.fsync = slow_fsync
est.save(sys.argv[1], metadata={"which": "new"})
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.slow
def test_a_signal_during_save_removes_the_temp_file(est, tmp_path, sig):
    p = est.save(tmp_path / "m.sasse", metadata={"which": "old"})
    before = p.read_bytes()
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(p)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # as from a terminal
    assert child.stdout.readline() == "writing\n"
    child.send_signal(sig)
    _, err = child.communicate(timeout=60)
    assert child.returncode == -sig, err                        # died of the signal, as without sasse
    if sig == signal.SIGINT:
        assert "KeyboardInterrupt" in err
    _keeps(p, before)


def test_stale_temp_of_a_killed_save_is_cleaned_by_the_next(est, tmp_path):
    p = est.save(tmp_path / "m.sasse")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = tmp_path / f".m.sasse.{dead}-0123abcd{model_io.TEMP_SUFFIX}"
    stale.write_bytes(b"partial")
    alive = tmp_path / f".m.sasse.{os.getpid()}-0123abcd{model_io.TEMP_SUFFIX}"   # a running save
    alive.write_bytes(b"partial")
    unrelated = tmp_path / ".m.sasse.notes"
    unrelated.write_bytes(b"keep")
    est.save(p)
    assert sorted(os.listdir(tmp_path)) == sorted(["m.sasse", alive.name, unrelated.name])


def _campaign():
    import importlib.util

    spec = importlib.util.spec_from_file_location("save_faults", Path(__file__).parents[1] / "bench" / "save_faults.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_save_fault_campaign_reduced(tmp_path, capsys):
    """kill -9 at random points of repeated saves (bench/save_faults.py runs 100)."""
    counts = _campaign().run(8, tmp_path, seed=1)
    with capsys.disabled():
        print(f"\nsave-fault campaign: {counts}")
    assert counts["kills"] == 8 and counts["held_A"] + counts["held_B"] == 8
    assert counts["temp_left_after_next_save"] == 0 and counts["child_errors"] == 0


def test_reader_mutation_fuzz_of_tags_meta_and_sections(plain, capsys):
    """Mutations aimed at the new rules (tags, META JSON, duplicate optional sections),
    CRCs recomputed so they reach the section parser: each input is refused with a
    FormatError naming an offset, or loads with JSON metadata and ASCII tags that the
    Python side reads without error."""
    import zlib

    rng = np.random.default_rng(12)
    meta = json.dumps({"a": [1, 2.5, {"b": None}], "s": "x\u00e9"}).encode()
    base = sections_file(plain, [(b"META", 0, meta), (b"VLAD", 0, valid_body(b"VLAD")), (b"ABCD", 0, b"w" * 16),
                                 KINDS])
    counts = {"inputs": 0, "refused": 0, "loaded": 0}
    reasons = {}
    n = 4000
    for it in range(n):
        b = bytearray(base)
        op = int(rng.integers(5))
        if op == 0:                                        # a byte of any section header
            starts = [HDR]
            pos = HDR
            for _ in range(struct.unpack_from("<I", b, 28)[0]):
                length = struct.unpack_from("<Q", b, pos + 8)[0]
                pos += 16 + length + (-length) % 8
                starts.append(pos)
            at = int(rng.choice(starts[:-1])) + int(rng.integers(16))
            b[at] = int(rng.integers(256))
        elif op == 1:                                      # a byte of the META body
            at = len(plain) + 16 + int(rng.integers(len(meta)))
            b[at] = int(rng.choice([ord(c) for c in '{}[]",:0-.eE\\ntfu']) if rng.random() < 0.7
                        else rng.integers(256))
        elif op == 2:                                      # make a tag repeat another's
            tags = [b"META", b"VLAD", b"ABCD", b"FISH", b"PART", b"ROUT"]
            i = int(rng.integers(3))
            b2 = sections_file(plain, [(b"META", 0, meta), (b"VLAD", 0, valid_body(b"VLAD")),
                                       (tags[int(rng.integers(len(tags)))] if i == 2 else b"ABCD", 0, b"w" * 16),
                                       KINDS])
            b = bytearray(b2)
        elif op == 3:                                      # deep or broken nesting
            d = int(rng.integers(1, 130))
            body = b'{"k": ' + b"[" * d + b"]" * int(d - rng.integers(0, 2)) + b"}"
            b = bytearray(sections_file(plain, [(b"META", 0, body)]))
        else:                                              # random bytes in a tag
            at = len(plain) + int(rng.choice([0, 16 + 8 * ((len(meta) + 7) // 8)]))
            b[at:at + 4] = rng.integers(0, 256, 4, dtype=np.uint8).tobytes()
        struct.pack_into("<I", b, 40, zlib.crc32(bytes(b[HDR:])))
        struct.pack_into("<I", b, 60, zlib.crc32(bytes(b[:60])))
        counts["inputs"] += 1
        try:
            m = _core.Model.from_bytes(bytes(b), "fz")
        except sasse.FormatError as e:
            assert str(e).startswith(f"fz: byte {e.offset}: ")
            counts["refused"] += 1
            why = re.sub(r"[0-9]+|'[^']*'", "#", str(e).split(": ", 2)[2])[:50]
            reasons[why] = reasons.get(why, 0) + 1
            continue
        counts["loaded"] += 1
        assert isinstance(m.metadata, dict)                # JSON, bounded: json.loads never fails
        tags = list(m.extra_sections)
        assert len(tags) == len(set(tags)) and all(t.isascii() and t.isprintable() and " " not in t for t in tags)
    with capsys.disabled():
        print(f"\nreader fuzz (tags, META, duplicates): {counts}; top refusals: "
              f"{sorted(reasons.items(), key=lambda kv: -kv[1])[:6]}")
    assert counts["inputs"] == n and counts["refused"] > 0 and counts["loaded"] > 0
