"""Features: the feature cache (damaged / foreign entries are logged misses,
keys that see a rewrite with a restored mtime, no temp file after an interruption, a
mutation fuzz), image files (non-regular, pixel cap) and user descriptor files."""
import io
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
import zlib

import cv2
import numpy as np
import pytest

import importlib

from sasse.features.extract import extract

extract_mod = importlib.import_module("sasse.features.extract")   # the package re-exports the function
from sasse.features.external import load_descriptors
from sasse.features.local import ImageReadError, LocalFeatures, read_image


def texture(seed, h=96, w=128):
    rng = np.random.default_rng(seed)
    img = cv2.resize((rng.random((h // 8, w // 8)) * 255).astype(np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (3, 3), 0)


@pytest.fixture
def images(tmp_path):
    out = []
    for i in range(3):
        p = tmp_path / f"im{i}.png"
        cv2.imwrite(str(p), texture(i))
        out.append(str(p))
    return out


def entries(cache):
    return sorted(p for p in cache.iterdir() if p.suffix == ".npz")


# ------------------------------------------------------------------- the cache
@pytest.mark.parametrize("damage", ["truncated", "zeros", "text", "empty", "bad crc"])
def test_a_damaged_entry_is_a_logged_miss_and_is_rewritten(tmp_path, images, caplog, damage):
    f, cache = LocalFeatures("sift", 200), tmp_path / "c"
    want = extract(images, f, cache_dir=cache, progress=False).descriptors
    e = entries(cache)[0]
    b = e.read_bytes()
    e.write_bytes({"truncated": b[:len(b) // 2], "zeros": bytes(len(b)), "text": b"hello", "empty": b"",
                   "bad crc": b[:200] + bytes([b[200] ^ 0xFF]) + b[201:]}[damage])
    with caplog.at_level(logging.WARNING, logger="sasse.features"):
        got = extract(images, f, cache_dir=cache, progress=False)   # was BadZipFile / EOFError
    assert (got.cache_hits, got.cache_misses) == (2, 1)
    assert "feature cache: miss on damaged entry" in caplog.text and e.name in caplog.text
    for a, b_ in zip(got.descriptors, want):
        np.testing.assert_array_equal(a, b_)
    assert extract(images, f, cache_dir=cache, progress=False).cache_hits == 3     # rewritten


@pytest.mark.parametrize("bad", ["shape", "dtype", "ndim", "nan", "extra member"])
def test_an_entry_of_the_wrong_shape_or_dtype_is_a_miss(tmp_path, images, caplog, bad):
    f, cache = LocalFeatures("sift", 200), tmp_path / "c"
    want = extract(images, f, cache_dir=cache, progress=False).descriptors
    e = entries(cache)[0]
    with np.load(e) as z:
        key, desc = str(z["key"]), z["desc"]
    members = {"key": np.array(key)}
    members["desc"] = {"shape": desc[:, :64], "dtype": desc.astype(np.float64), "ndim": desc.ravel(),
                       "nan": np.full_like(desc, np.nan), "extra member": desc}[bad]
    if bad == "extra member":
        members["other"] = np.zeros(3)
    buf = io.BytesIO()
    np.savez(buf, **members)
    e.write_bytes(buf.getvalue())
    with caplog.at_level(logging.WARNING, logger="sasse.features"):
        got = extract(images, f, cache_dir=cache, progress=False)
    assert got.cache_misses == 1 and "feature cache: miss on" in caplog.text
    idx = [str(p) for p in images].index(next(i for i in images if extract_mod._cache_file(
        cache, extract_mod.cache_key(i, f.params())) == e))
    np.testing.assert_array_equal(got.descriptors[idx], want[idx])


@pytest.mark.parametrize("how", ["cp -p", "touch -r"])
def test_a_rewrite_that_restores_the_mtime_is_a_miss(tmp_path, images, how):
    f, cache = LocalFeatures("sift", 200), tmp_path / "c"
    extract(images, f, cache_dir=cache, progress=False)
    st = os.stat(images[0])
    other = tmp_path / "other.png"
    cv2.imwrite(str(other), texture(99))
    if how == "cp -p":
        shutil.copy2(other, images[0])                 # content and mtime of another file
    else:
        shutil.copyfile(other, images[0])
    os.utime(images[0], ns=(st.st_atime_ns, st.st_mtime_ns))   # mtime restored exactly
    if os.stat(images[0]).st_size == st.st_size:
        pass                                           # same size too: only ctime/inode tell
    got = extract(images, f, cache_dir=cache, progress=False)
    assert (got.cache_hits, got.cache_misses) == (2, 1)        # was a hit with the old features
    np.testing.assert_array_equal(got.descriptors[0], f.compute(str(other)))


def test_an_interrupted_write_leaves_no_temp_file(tmp_path, images, monkeypatch):
    f, cache = LocalFeatures("sift", 200), tmp_path / "c"

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(extract_mod.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        extract(images, f, cache_dir=cache, progress=False)
    assert os.listdir(cache) == []


@pytest.mark.slow
def test_a_killed_extraction_leaves_a_temp_file_that_the_next_removes(tmp_path, images):
    cache = tmp_path / "c"
    code = (f"import time, importlib, numpy as np\nm = importlib.import_module('sasse.features.extract')\n"
            f"from sasse.features.local import "
            f"LocalFeatures\nnp.savez = lambda *a, **k: (print('writing', flush=True), time.sleep(60))\n"
            f"m.extract({images!r}, LocalFeatures('sift', 200), cache_dir={str(cache)!r}, progress=False)\n")
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline() == "writing\n"
    os.kill(child.pid, signal.SIGKILL)
    child.communicate()
    assert len(os.listdir(cache)) == 1                          # the partial temp file
    extract(images, LocalFeatures("sift", 200), cache_dir=cache, progress=False)
    assert len(os.listdir(cache)) == 3 and all(p.endswith(".npz") for p in os.listdir(cache))


@pytest.mark.slow
def test_cache_mutation_fuzz(tmp_path, images, capsys):
    """Random byte mutations of real entries: every one is a hit with the right
    features or a logged miss that recomputes them; never an exception."""
    logging.getLogger("sasse.features").setLevel(logging.ERROR)
    try:
        rng = np.random.default_rng(7)
        fns = [LocalFeatures("sift", 100), LocalFeatures("orb", 60)]
        cache = tmp_path / "c"
        want = {id(f): [f.compute_compact(i) for i in images] for f in fns}
        for f in fns:
            extract(images, f, cache_dir=cache, progress=False)
        originals = {p: p.read_bytes() for p in entries(cache)}
        counts = {"runs": 0, "hits": 0, "misses": 0}
        n = 300
        for it in range(n):
            f = fns[it % 2]
            im = images[int(rng.integers(len(images)))]
            e = extract_mod._cache_file(cache, extract_mod.cache_key(im, f.params()))
            b = bytearray(originals[e])
            op = int(rng.integers(4))
            i = int(rng.integers(len(b)))
            if op == 0:
                b[i] ^= int(rng.integers(1, 256))
            elif op == 1:
                del b[i:]
            elif op == 2:
                b[i:i] = rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8).tobytes()
            else:
                b[i:i + 8] = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
            e.write_bytes(bytes(b))
            got = extract([im], f, cache_dir=cache, progress=False)
            counts["runs"] += 1
            counts["hits"] += got.cache_hits
            counts["misses"] += got.cache_misses
            np.testing.assert_array_equal(f.expand(want[id(f)][images.index(im)]), got.descriptors[0])
            assert extract([im], f, cache_dir=cache, progress=False).cache_hits == 1   # rewritten, valid
            e.write_bytes(originals[e])
        with capsys.disabled():
            print(f"\ncache mutation fuzz: {counts}")
        assert counts["runs"] == n and counts["misses"] > 0.9 * n
    finally:
        logging.getLogger("sasse.features").setLevel(logging.NOTSET)


# ---------------------------------------------------------------- image files
def test_a_fifo_image_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "fifo.png"
    os.mkfifo(fifo)
    t0 = time.perf_counter()
    with pytest.raises(ImageReadError, match=r"fifo.png: cannot read image: not a regular file \(a FIFO\)"):
        read_image(fifo)
    assert time.perf_counter() - t0 < 1
    with pytest.raises(ImageReadError, match=r"not a regular file \(a directory\)"):
        read_image(tmp_path)


def _png_header(w, h):
    """A PNG signature and IHDR chunk claiming w x h (no image data): enough for the cap."""
    ihdr = w.to_bytes(4, "big") + h.to_bytes(4, "big") + bytes([8, 0, 0, 0, 0])
    return (b"\x89PNG\r\n\x1a\n" + len(ihdr).to_bytes(4, "big") + b"IHDR" + ihdr
            + zlib.crc32(b"IHDR" + ihdr).to_bytes(4, "big"))


def test_an_image_over_the_pixel_cap_is_refused_before_decoding(tmp_path, monkeypatch):
    big = tmp_path / "big.png"
    big.write_bytes(_png_header(20000, 20000))
    with pytest.raises(ImageReadError, match=r"image of 20000 x 20000 = 400,000,000 pixels exceeds the cap of "
                                             r"100,000,000 \(raise it with --max-image-pixels"):
        read_image(big)
    jpg = tmp_path / "small.jpg"
    cv2.imwrite(str(jpg), texture(1, 200, 300))
    assert read_image(jpg).shape == (200, 300)
    monkeypatch.setenv("SASSE_MAX_IMAGE_PIXELS", "50000")     # 300 x 200 = 60,000
    with pytest.raises(ImageReadError, match=r"image of 300 x 200 = 60,000 pixels exceeds the cap of 50,000"):
        read_image(jpg)
    monkeypatch.setenv("SASSE_MAX_IMAGE_PIXELS", "1000000000")
    with pytest.raises(ImageReadError, match="big.png: cannot read image: "):   # raised cap: a clear decode error
        read_image(big)
    monkeypatch.setenv("SASSE_MAX_IMAGE_PIXELS", "many")
    with pytest.raises(ValueError, match="SASSE_MAX_IMAGE_PIXELS must be a positive integer, got 'many'"):
        read_image(jpg)


# ---------------------------------------------------------- descriptor files
def test_descriptor_files(tmp_path):
    X = np.arange(12, dtype=np.float32).reshape(3, 4)
    np.save(tmp_path / "x.npy", X)
    np.savez(tmp_path / "one.npz", anything=X)
    np.savez(tmp_path / "named.npz", X=X, poses=np.zeros((3, 7)))
    np.savez(tmp_path / "two.npz", a=X, b=X)
    np.savez(tmp_path / "none.npz")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    np.save(tmp_path / "empty_rows.npy", np.zeros((0, 4), np.float32))
    (tmp_path / "empty.npy").write_bytes(b"")
    (tmp_path / "text.npy").write_text("1 2 3 4\n")
    (tmp_path / "trunc.npy").write_bytes((tmp_path / "x.npy").read_bytes()[:100])
    os.mkfifo(tmp_path / "fifo.npy")
    for name in ("x.npy", "one.npz", "named.npz"):
        np.testing.assert_array_equal(load_descriptors(tmp_path / name, 4), X)
    cases = {
        "two.npz": r"the .npz holds 2 arrays \(a, b\); name the descriptors one of \('X', 'descriptors'\)",
        "none.npz": "the .npz holds no array",
        "obj.npy": "cannot read descriptors: .*allow_pickle",
        "empty_rows.npy": r"must hold at least one row, got shape \(0, 4\)",
        "empty.npy": "empty file, expected a .npy or .npz array file",                  # was EOFError
        "text.npy": r"not a .npy or .npz file \(starts with text b'1 2 3 '\)",         # was "pickled data"
        "trunc.npy": "cannot read descriptors: ",
        "fifo.npy": "not a regular file",
        "missing.npy": "No such file or directory",
    }
    for name, pattern in cases.items():
        with pytest.raises(ValueError, match=pattern) as e:
            load_descriptors(tmp_path / name, 4)
        assert type(e.value) is ValueError and str(e.value).startswith(str(tmp_path / name)) or "at least one" in \
            str(e.value)
