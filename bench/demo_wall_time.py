"""Wall time of ``sasse demo --jobs 2`` (CI's command) before and after a change, in a
balanced order, with the load average beside each run.

    python bench/demo_wall_time.py --base-pkg DIR --out OUT A B B A [--frames N]

``A`` runs the ``sasse`` package found in ``DIR`` (a copy of the base revision's
``python/sasse``, e.g. ``git archive main python/sasse | tar x --strip-components=1 -C
DIR``, with this environment's compiled ``_core`` linked into it), ``B`` the installed
one; each run writes its demo report into ``OUT/<label>-<n>`` and one JSON record
(label, exit code, wall seconds, load average before and after, the report's stage
timings) into ``OUT/times.json``.  Every run is ``nice -n 10`` (a machine shared with
others).  An editable install's import hook is removed from ``A``'s interpreter so
that ``DIR`` is what it imports (its spawned workers import the installed package:
the same feature and render code unless the change touched it).
"""
import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

RUN_BASE = """import sys
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__module__]
sys.path.insert(0, {pkg!r})
from sasse._entry import main
sys.exit(main())
"""


def _stages(report: Path) -> dict:
    out = {}
    if not report.is_file():
        return out
    lines = report.read_text(encoding="utf-8").splitlines()
    if "## Stage timings" not in lines:
        return out
    rows = [ln for ln in lines[lines.index("## Stage timings") + 1:] if ln.startswith("|")]
    for line in rows[2:]:                          # after the header and the rule
        cells = [c.strip() for c in line.strip("|").split("|")]
        out[cells[0]] = float(cells[1])
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("labels", nargs="+", choices=["A", "B"], help="the runs, in order (e.g. A B B A)")
    ap.add_argument("--base-pkg", required=True, help="folder holding the base revision's sasse package")
    ap.add_argument("--out", required=True, help="folder of the reports and times.json")
    ap.add_argument("--frames", type=int, default=None, help="--frames of both runs (default: each one's own)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    records = json.loads((out / "times.json").read_text()) if (out / "times.json").is_file() else []
    for label in args.labels:
        run = out / f"{label}-{len(records) + 1}"
        demo = ["demo", "--jobs", "2", "--out", str(run)] + ([] if args.frames is None else
                                                              ["--frames", str(args.frames)])
        cmd = (["nice", "-n", "10", sys.executable, "-c", RUN_BASE.format(pkg=str(Path(args.base_pkg).resolve()))]
               if label == "A" else ["nice", "-n", "10", sys.executable, "-m", "sasse"]) + demo
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        with open(str(run) + ".log", "w") as log:
            rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        wall = time.perf_counter() - t0
        rec = {"label": label, "run": run.name, "rc": rc, "wall_s": round(wall, 1),
               "load_before": [round(v, 2) for v in load0], "load_after": [round(v, 2) for v in os.getloadavg()],
               "frames": args.frames, "stages_s": _stages(run / "report.md")}
        records.append(rec)
        (out / "times.json").write_text(json.dumps(records, indent=1) + "\n")
        print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main()
