"""RECOMMENDED on validation only: sasse.select with the full search (keep_codes=None,
k in {1, 2, 4, 8}) on the training sequences of both built-in scenes; the configuration
within the default budget on both with the lowest geometric mean of the two scores.

Run:  python bench/choose_recommended.py CACHE_DIR   (renders the scenes into it if needed)
"""
import math, sys
from sasse.experiments import Context, open_dataset
from sasse.selection import DEFAULT_BUDGET, SearchSpace, select
CACHE = sys.argv[1] if len(sys.argv) > 1 else "sasse-cache"
scores = {}
for spec in ("demo", "demo:hall"):
    ds = open_dataset(spec, CACHE, log=lambda m: None)
    ctx = Context(ds, cache_dir=CACHE, log=lambda m: None)
    Xtr, Ptr, _, _ = ctx.data()                     # the test frames are not used
    groups = ds.sequences[ctx.train_subset()]
    sel = select(Xtr, Ptr, DEFAULT_BUDGET, groups=groups, refit=False,
                 space=SearchSpace(n_clusters=(1, 2, 4, 8), keep_codes=None))
    print(spec, len(sel.candidates), "candidates;", sel.split, "; best", sel.best.label(), f"{sel.best.score:.4f}")
    for c in sel.candidates:
        if c.evaluated and c.within_budget:
            scores.setdefault(c.label(), {})[spec] = (c.score, c.storage_bytes)
both = sorted((math.sqrt(v["demo"][0] * v["demo:hall"][0]), k, v) for k, v in scores.items() if len(v) == 2)
print(len(both), "configurations within the budget on both")
for g, k, v in both[:8]:
    print(f"{g:.4f}  {k}  room {v['demo'][0]:.4f}  hall {v['demo:hall'][0]:.4f}  {v['demo'][1]:,} B")
