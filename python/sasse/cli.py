"""The ``sasse`` command.  Parsing and printing only; the work is in the library."""
from __future__ import annotations

import argparse
import sys

from sasse import __version__

COLUMNS = [("method", "{:<30}"), ("median_t_m", "{:>8.3f}"), ("median_r_deg", "{:>8.2f}"),
           ("within_0.5m_5deg", "{:>9.1%}"), ("storage_bytes", "{:>10,d}"), ("query_us", "{:>9.1f}"),
           ("train_s", "{:>8.2f}")]
HEADERS = ["method", "med t m", "med r °", "≤.5m,5°", "bytes", "query µs", "train s"]


def format_table(rows) -> str:
    widths = [30, 8, 8, 9, 10, 9, 8]
    lines = ["  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(HEADERS, widths)))]
    for row in rows:
        cells = []
        for key, fmt in COLUMNS:
            v = row[key]
            cells.append(fmt.format(int(v) if key == "storage_bytes" else v))
        lines.append("  ".join(cells))
    return "\n".join(lines)


def _cmd_demo(args) -> int:
    from sasse.demo import run_demo

    rows = run_demo(n_train=args.n_train, n_test=args.n_test, d=args.dim, seed=args.seed)
    print()
    print(format_table(rows))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="sasse", description=__doc__)
    parser.add_argument("--version", action="version", version=f"sasse {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="train and evaluate on the built-in scene, with baselines")
    demo.add_argument("--n-train", type=int, default=3000)
    demo.add_argument("--n-test", type=int, default=1000)
    demo.add_argument("--dim", type=int, default=256, help="descriptor dimension d")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_cmd_demo)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as e:       # bad input: a clear message and a non-zero exit, no traceback
        print(f"sasse {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
