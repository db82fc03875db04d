"""Model file: load time of a ~1 MB model, and its size against storage_bytes().

Run: python -m pytest bench --benchmark-only
"""
from sasse import _core


def test_load_1mb_model(benchmark, models, tmp_path):
    path = models[10].save(tmp_path / "k10.sasse", dtype="float16")   # d=1024, r=50, k=10
    size = path.stat().st_size
    benchmark.extra_info["file_bytes"] = size
    benchmark.extra_info["storage_total_bytes"] = models[10].storage_bytes("float16")["total"]
    m = benchmark(_core.Model.load, str(path))
    assert m.num_parts == 10 and size > 1_000_000


def test_from_bytes_1mb_model(benchmark, models, tmp_path):
    path = models[10].save(tmp_path / "k10.sasse", dtype="float16")
    data = path.read_bytes()
    benchmark(_core.Model.from_bytes, data)


def test_crc32_1mb(benchmark, models, tmp_path):
    """CRC-32 of the 1 MB file, the reader's checksum (carry-less multiplication where
    the CPU has it, slicing-by-16 otherwise)."""
    data = models[10].save(tmp_path / "k10.sasse", dtype="float16").read_bytes()
    benchmark.extra_info["file_bytes"] = len(data)
    benchmark(_core.crc32, data)


def test_crc32_1mb_zlib(benchmark, models, tmp_path):
    import zlib

    data = models[10].save(tmp_path / "k10.sasse", dtype="float16").read_bytes()
    benchmark.extra_info["file_bytes"] = len(data)
    benchmark(zlib.crc32, data)


FRESH = r"""
import sys, time
from sasse import _core
t0 = time.perf_counter()
m = _core.Model.load(sys.argv[1])
t1 = time.perf_counter()
m2 = _core.Model.load(sys.argv[1])
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def test_load_in_a_fresh_process(benchmark, models, tmp_path):
    """What an application pays: the first load in a new process (its allocator has no
    freed pages to reuse, so every page of the weights is touched for the first time),
    then a second load with the first model alive.  Each round is one process; the
    benchmark's own time is the process (interpreter start-up included) and is not the
    figure: ``extra_info`` holds the medians timed inside the process."""
    import subprocess
    import sys

    import numpy as np

    path = models[10].save(tmp_path / "k10.sasse", dtype="float16")
    first, second = [], []

    def one():
        out = subprocess.run([sys.executable, "-c", FRESH, str(path)], capture_output=True, text=True, check=True)
        a, b = map(float, out.stdout.split())
        first.append(a)
        second.append(b)

    benchmark.pedantic(one, rounds=21, iterations=1, warmup_rounds=1)
    benchmark.extra_info.update(file_bytes=path.stat().st_size, first_load_median_s=float(np.median(first)),
                                second_load_median_s=float(np.median(second)))
