"""The floor ratios from one pytest-benchmark run (bench/test_bench_floor.py and
bench/test_bench_format.py):

    python -m pytest bench/test_bench_floor.py bench/test_bench_format.py --benchmark-only \\
        --benchmark-json=floor.json
    python bench/ratios.py floor.json

Prints the per-frame medians of group "floor" and "batch-threshold" and the ratios:
Model.predict / floor, k = 4 / k = 1, float16 / float32 resident weights, SASSE.predict /
Model.predict, 2 threads / 1 thread per batch size; and the load medians.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from plot_latency import per_frame_samples


def _us(v):
    return f"{v * 1e6:.2f} µs"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("json")
    a = ap.parse_args(argv)
    with open(a.json) as f:
        doc = json.load(f)
    med = {k: float(np.median(v)) for k, v in per_frame_samples(doc, "floor").items()}
    print(f"load average at save: {doc.get('machine_info', {}).get('loadavg_at_save')}\n")
    print("| what | median per query |\n|---|---|")
    for k, v in med.items():
        print(f"| {k} | {_us(v)} |")

    def ratio(name, num, den):
        if num in med and den in med:
            print(f"| {name} | {med[num] / med[den]:.2f} |")

    print("\n| ratio | value |\n|---|---|")
    floor_py = "floor (Eigen gemv + sign), from Python"
    for st in ("float16", "float32"):
        ratio(f"Model.predict k=1 {st} / floor from Python", f"Model.predict, k=1, {st}", floor_py)
        ratio(f"Model.predict k=1 {st} / floor C++ loop", f"Model.predict, k=1, {st}", "floor, C++ loop")
        ratio(f"k=4 / k=1, {st}", f"Model.predict, k=4, {st}", f"Model.predict, k=1, {st}")
    ratio("k=4 / k=1, float16, queries in part order", "Model.predict, k=4, float16, queries in part order",
          "Model.predict, k=1, float16, queries in part order")
    ratio("floor from Python / floor C++ loop", floor_py, "floor, C++ loop")
    ratio("Model.predict(out=) / Model.predict, k=1", "Model.predict(out=), k=1, float16", "Model.predict, k=1, float16")
    ratio("GEMV, W resident float16 / float32", "W^T x + c, W resident float16, C++ loop",
          "W^T x + c, W resident float32, C++ loop")
    for rows in (1, 4):
        ratio(f"SASSE.predict / Model.predict, {rows} row(s), d=256", f"SASSE.predict, {rows} row(s), d=256",
              f"Model.predict, {rows} row(s), d=256")

    inter = [b for b in doc.get("benchmarks", []) if "ratio_median" in b.get("extra_info", {})]
    if inter:
        print("\n| k=4 against k=1 in the same rounds | k=1 | k=4 | median of per-round ratios | k=1 first | "
              "k=4 first |\n|---|---|---|---|---|---|")
        for b in inter:
            e = b["extra_info"]
            print(f"| {e['label']} | {_us(e['k1_median_s'])} | {_us(e['k4_median_s'])} | {e['ratio_median']:.3f} | "
                  f"{e.get('ratio_median_k1_first', float('nan')):.3f} | "
                  f"{e.get('ratio_median_k4_first', float('nan')):.3f} |")

    try:
        batch = {k: float(np.median(v)) for k, v in per_frame_samples(doc, "batch-threshold").items()}
    except ValueError:
        batch = {}
    if batch:
        print("\n| rows | 1 thread (per row) | 2 threads (per row) | 2 / 1 |\n|---|---|---|---|")
        for n in sorted({int(k.split()[2].rstrip(",")) for k in batch}):
            one, two = batch.get(f"batch of {n}, 1 thread(s)"), batch.get(f"batch of {n}, 2 thread(s)")
            if one and two:
                print(f"| {n} | {_us(one)} | {_us(two)} | {two / one:.2f} |")

    loads = [b for b in doc.get("benchmarks", []) if "load" in b["name"] or "bytes" in b["name"] or "crc" in b["name"]]
    if loads:
        print("\n| model file | median |\n|---|---|")
        for b in loads:
            extra = b.get("extra_info", {})
            size = f" ({extra['file_bytes'] / 1e6:.2f} MB)" if "file_bytes" in extra else ""
            if "first_load_median_s" in extra:       # timed inside a new process
                print(f"| first load in a fresh process{size} | {extra['first_load_median_s'] * 1e3:.3f} ms |")
                print(f"| second load, the first model alive | {extra['second_load_median_s'] * 1e3:.3f} ms |")
                continue
            print(f"| {b['name']}{size} | {b['stats']['median'] * 1e3:.3f} ms |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
