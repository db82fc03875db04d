"""Per-frame query latency box plot (the paper's query-time figure) from pytest-benchmark JSON.

    python -m pytest bench/test_bench_latency.py --benchmark-only --benchmark-json=latency.json
    python bench/plot_latency.py latency.json latency.png

Reads the benchmarks of group "latency" (bench/test_bench_latency.py), divides each
round's raw time (``stats.data``, always written by ``--benchmark-json``) by the
benchmark's ``extra_info["frames_per_round"]`` and draws one box per benchmark with
:func:`sasse.plots.boxes`.  Prints a markdown table of the per-frame medians and
interquartile ranges, with each median's ratio to the C++ single query (k=1).
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

GROUP = "latency"
REFERENCE = "C++ single, k=1"


def per_frame_samples(doc: dict, group: str = GROUP) -> dict:
    """``{label: per-frame seconds (array)}`` in the order the benchmarks ran."""
    out = {}
    for b in doc.get("benchmarks", []):
        if b.get("group") != group:
            continue
        data = b.get("stats", {}).get("data")
        if not data:
            raise ValueError(f"{b.get('fullname', b.get('name'))}: no per-round timings (stats.data) in the JSON; "
                             "write it with --benchmark-json")
        info = b.get("extra_info", {})
        frames = info.get("frames_per_round", 1)
        label = info.get("label", b["name"])
        if label in out:
            raise ValueError(f"two latency benchmarks share the label {label!r}")
        out[label] = np.asarray(data, dtype=float) / frames
    if not out:
        raise ValueError(f"no benchmarks of group {group!r} in the JSON")
    return out


def _fmt(seconds: float) -> str:
    return f"{seconds * 1e6:.1f} µs" if seconds < 1e-3 else f"{seconds * 1e3:.2f} ms"


def table(samples: dict) -> str:
    ref = np.median(samples[REFERENCE]) if REFERENCE in samples else None
    rows = ["| method | median per frame | IQR | min | rounds | median / C++ single |", "|---|---|---|---|---|---|"]
    for label, s in samples.items():
        q1, med, q3 = np.percentile(s, [25, 50, 75])
        ratio = f"{med / ref:.2f}" if ref else "–"
        rows.append(f"| {label} | {_fmt(med)} | {_fmt(q1)} – {_fmt(q3)} | {_fmt(s.min())} | {len(s)} | {ratio} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", help="output of pytest --benchmark-json")
    ap.add_argument("png", help="figure to write")
    ap.add_argument("--title", default=None)
    args = ap.parse_args(argv)
    with open(args.json) as f:
        doc = json.load(f)
    try:
        samples = per_frame_samples(doc)
    except ValueError as e:
        print(f"plot_latency: {args.json}: {e}", file=sys.stderr)
        return 2
    from sasse.plots import boxes

    ms = {k: v * 1e3 for k, v in samples.items()}
    machine = doc.get("machine_info", {}).get("cpu", {}).get("brand_raw", "")
    title = args.title or f"query time per frame (d=1024, r=50, b=16){' — ' + machine if machine else ''}"
    path = boxes(ms, args.png, ylabel="time per frame (ms, log)", logy=True, title=title)
    print(table(samples))
    load = doc.get("machine_info", {}).get("loadavg_at_save")
    if load:
        print(f"\nload average when the JSON was written (1, 5, 15 min): {', '.join(f'{v:.2f}' for v in load)} "
              f"on {doc['machine_info'].get('cpu', {}).get('count', '?')} CPUs")
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
