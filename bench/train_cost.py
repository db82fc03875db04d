"""Cost of ``sasse train`` per stage: CPU seconds, wall seconds and peak resident memory.

    python bench/train_cost.py DATA --label after --cold --out bench/results/train_cost.json [-- TRAIN ARGS]

runs ``sasse train DATA -o MODEL --landmarks auto --cache CACHE`` (plus TRAIN ARGS) in a
child process and records:

* per stage (a wrapper around the library function that does it, inclusive, so nested
  stages are counted in their parents too): calls, wall seconds and CPU seconds
  (user + sys of the child and of its extraction workers, ``resource.getrusage``);
* the whole run: wall seconds, CPU seconds of the process tree (``RUSAGE_CHILDREN`` of
  this script after the child is reaped), the peak of the tree's summed resident set
  (psutil, sampled every 50 ms) and the largest single-process peak (``ru_maxrss``);
* the load average before and after, and the model's validation share (the map
  search's record in the file's metadata: refined and within 5 cm / 5 deg).

``--cold`` empties the feature cache first (extraction runs); without it the cache is
reused (warm).  ``--pythonpath DIR`` runs another build of the package (the code before
a change, kept as an installed copy).  Each run appends one record to ``--out`` (JSON list).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: (stage name, module, attribute): the functions the child wraps with a timer; a name
#: missing from the build being measured is skipped.
STAGES = (
    ("extract features", "sasse.features.extract", "extract"),
    ("read depth", "sasse.landmarks.build", "read_depth_png"),
    ("landmark pool", "sasse.landmarks.build", "landmark_pool"),
    ("map search (all)", "sasse.landmarks.budget", "select_map"),
    ("SASSE selection (images)", "sasse.selection", "select_images_within"),
    ("SASSE search", "sasse.selection", "select"),
    ("VLAD fit", "sasse.features.vlad", "VLAD.fit"),
    ("VLAD transform", "sasse.features.vlad", "VLAD.transform"),
    ("map build (PQ + selection)", "sasse.landmarks.build", "map_from_pool"),
    ("map candidates localized", "sasse.landmarks.acceptance", "matching_outcomes"),
    ("save", "sasse.localizer", "Localizer.save"),
)

CHILD = r"""
import importlib, json, resource, sys, time
stages = json.loads(sys.argv[1]); out = sys.argv[2]; argv = sys.argv[3:]
rec = {}

def cpu():
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime

def wrap(name, fn):
    def timed(*a, **k):
        r = rec.setdefault(name, {"calls": 0, "wall_s": 0.0, "cpu_s": 0.0, "_depth": 0})
        r["calls"] += 1
        outer = r["_depth"] == 0
        r["_depth"] += 1
        t0, c0 = time.perf_counter(), cpu()
        try:
            return fn(*a, **k)
        finally:
            r["_depth"] -= 1
            if outer:                       # recursion counted once
                r["wall_s"] += time.perf_counter() - t0
                r["cpu_s"] += cpu() - c0
    timed.__wrapped__ = fn
    return timed

for name, mod, attr in stages:
    try:
        m = importlib.import_module(mod)
    except ImportError:
        continue
    owner, _, leaf = attr.rpartition(".")
    obj = getattr(m, owner) if owner else m
    if hasattr(obj, leaf):
        setattr(obj, leaf, wrap(name, getattr(obj, leaf)))
from sasse.cli import main
t0 = time.perf_counter()
code = main(argv)
for r in rec.values():
    r.pop("_depth")
json.dump({"exit": code, "wall_s_in_child": time.perf_counter() - t0, "stages": rec}, open(out, "w"))
"""


def tree_rss(proc):
    import psutil

    total = 0
    for p in [proc] + proc.children(recursive=True):
        try:
            total += p.memory_info().rss
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return total


def run(args, extra):
    import psutil

    cache = Path(args.cache)
    if args.cold and cache.exists():
        shutil.rmtree(cache)
    cache.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="train_cost_"))
    model, stages_json = work / "m.sasse", work / "stages.json"
    argv = ["train", str(args.data), "-o", str(model), "--landmarks", args.landmarks, "--cache", str(cache),
            "--jobs", str(args.jobs)] + extra
    env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if args.pythonpath:
        env["PYTHONPATH"] = args.pythonpath
    spec = json.dumps([list(s) for s in STAGES])
    load0 = os.getloadavg()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-c", CHILD, spec, str(stages_json)] + argv, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    proc = psutil.Process(child.pid)
    peak = 0
    lines = []
    import threading

    def reader():
        for line in child.stdout:
            lines.append(line.rstrip("\n"))
            print(line, end="", flush=True)

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    while child.poll() is None:
        try:
            peak = max(peak, tree_rss(proc))
        except psutil.NoSuchProcess:
            break
        time.sleep(0.05)
    child.wait()
    th.join()
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    load1 = os.getloadavg()
    rec = {"label": args.label, "data": str(args.data), "cache": "cold" if args.cold else "warm",
           "argv": ["sasse"] + argv[:2] + ["-o", "MODEL"] + argv[4:], "exit": child.returncode,
           "wall_s": round(wall, 2),
           "cpu_s": round((after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime), 2),
           "peak_tree_rss_mb": round(peak / 2**20, 1),
           "max_process_rss_mb": round(after.ru_maxrss / 1024, 1),
           "loadavg_before": [round(x, 2) for x in load0], "loadavg_after": [round(x, 2) for x in load1],
           "landmarks": next((ln for ln in lines if ln.startswith("landmarks:")), None), "log": lines[-12:]}
    if stages_json.exists():
        st = json.loads(stages_json.read_text())
        rec["stages"] = {k: {"calls": v["calls"], "wall_s": round(v["wall_s"], 2), "cpu_s": round(v["cpu_s"], 2)}
                         for k, v in st["stages"].items()}
    if model.exists():
        rec["file_bytes"] = model.stat().st_size
        code = ("import json, sys, sasse; m = sasse.load(sys.argv[1]).model.metadata; "
                "print(json.dumps({'map_search': m.get('map_search'), 'selection': (m.get('selection') or {}).get('chosen'), "
                "'descriptor': (m.get('selection') or {}).get('descriptor'), "
                "'landmark_source': m.get('landmark_source')}))")
        out = subprocess.run([sys.executable, "-c", code, str(model)], env=env, capture_output=True, text=True)
        if out.returncode == 0:
            rec.update(json.loads(out.stdout))
        if args.keep_model:
            shutil.copy(model, args.keep_model)
    shutil.rmtree(work, ignore_errors=True)
    return rec


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data")
    ap.add_argument("--label", required=True)
    ap.add_argument("--cache", required=True, help="feature cache folder (emptied with --cold)")
    ap.add_argument("--cold", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--landmarks", default="auto", help="the default command's source rule (depth on a scene with depth)")
    ap.add_argument("--pythonpath", default=None)
    ap.add_argument("--keep-model", default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    rec = run(args, extra)
    out = Path(args.out)
    rows = json.loads(out.read_text()) if out.exists() else []
    rows.append(rec)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=1) + "\n")
    print(json.dumps({k: v for k, v in rec.items() if k not in ("log", "stages")}, indent=1))
    for k, v in (rec.get("stages") or {}).items():
        print(f"  {k:<30} {v['calls']:>5} calls {v['wall_s']:>9.1f} s wall {v['cpu_s']:>9.1f} s cpu")
    return 0 if rec["exit"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
