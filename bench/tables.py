"""Markdown tables of the training-time and training-memory benchmarks from pytest-benchmark JSON.

    python -m pytest bench/test_bench_training.py bench/test_bench_memory.py --benchmark-only \\
        --benchmark-json=training.json
    python bench/tables.py training.json

Training time: the median over rounds of each (n, k) fit, descriptors given and with
feature extraction.  Memory: the fit's extra peak resident memory (VmHWM over the
resident set before the fit) and the tracemalloc peak, in MiB, per (n, k, chunk_size).
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict

MiB = 2 ** 20


def _by_group(doc):
    groups = defaultdict(list)
    for b in doc.get("benchmarks", []):
        groups[b.get("group")].append(b)
    return groups


def training_table(benches, title) -> str:
    cells, ns, ks = {}, set(), set()
    for b in benches:
        e = b["extra_info"]
        cells[e["n"], e["k"]] = b["stats"]["median"]
        ns.add(e["n"])
        ks.add(e["k"])
    ks = sorted(ks)
    rows = [f"**{title}** (median s)", "", "| n | " + " | ".join(f"k={k}" for k in ks) + " |",
            "|---|" + "---|" * len(ks)]
    for n in sorted(ns):
        rows.append(f"| {n} | " + " | ".join(f"{cells[n, k]:.2f}" if (n, k) in cells else "–" for k in ks) + " |")
    return "\n".join(rows)


def memory_table(benches) -> str:
    rows = ["**Training memory** (MiB; data = X float32 + poses, resident before the fit)", "",
            "| n | k | chunk_size | data | fit extra peak RSS | tracemalloc peak | fit s |",
            "|---|---|---|---|---|---|---|"]
    base = [b for b in benches if b["extra_info"].get("mode") == "import"]
    fits = [b for b in benches if b["extra_info"].get("mode") in ("rss", "tracemalloc")]
    merged = {}
    for b in fits:
        e = b["extra_info"]
        key = (e["n"], e["k"], e["chunk_size"])
        m = merged.setdefault(key, {"data": e["data_bytes"]})
        if e["mode"] == "rss":
            m["rss"], m["s"] = e["fit_extra_bytes"], e["fit_seconds"]
        else:
            m["tm"] = e["tracemalloc_peak"]
    for (n, k, c), m in sorted(merged.items(), key=lambda kv: (kv[0][1], -kv[0][2], kv[0][0])):
        f = lambda v: f"{v / MiB:.0f}" if v is not None else "–"  # noqa: E731
        s = f"{m['s']:.2f}" if "s" in m else "–"
        rows.append(f"| {n} | {k} | {c} | {f(m['data'])} | {f(m.get('rss'))} | {f(m.get('tm'))} | {s} |")
    if base:
        rows += ["", f"A process that only imports sasse peaks at {base[0]['extra_info']['import_peak'] / MiB:.0f} MiB."]
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", nargs="+", help="outputs of pytest --benchmark-json")
    args = ap.parse_args(argv)
    groups = defaultdict(list)
    loads = []
    for path in args.json:
        with open(path) as f:
            doc = json.load(f)
        for g, bs in _by_group(doc).items():
            groups[g] += bs
        if doc.get("machine_info", {}).get("loadavg_at_save"):
            loads.append(f"{path}: " + ", ".join(f"{v:.2f}" for v in doc["machine_info"]["loadavg_at_save"]))
    out = []
    if groups.get("training"):
        out.append(training_table(groups["training"], "Training time, descriptors given (SASSE.fit)"))
    if groups.get("training-extraction"):
        out.append(training_table(groups["training-extraction"],
                                  "Training time with feature extraction (Localizer.fit, SIFT-VLAD)"))
    for b in groups.get("training-threads", []):
        e = b["extra_info"]
        out.append(f"SASSE.fit n={e['n']}, k={e['k']} with scikit-learn's OpenMP on {e['openmp_threads']} thread: "
                   f"{b['stats']['median']:.2f} s (median)")
    if groups.get("memory"):
        out.append(memory_table(groups["memory"]))
    if not out:
        print("tables: no training or memory benchmarks in the JSON", file=sys.stderr)
        return 2
    if loads:
        out.append("Load average when the JSON was written (1, 5, 15 min): " + "; ".join(loads))
    print("\n\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
