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
