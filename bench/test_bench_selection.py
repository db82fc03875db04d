"""Selection time against one fit: ``sasse.select`` over the default search
space at its default budget, and one ``SASSE.fit`` of the recommended configuration, on
the same n = 7,000, d = 1,024 synthetic descriptors (four rooms, ``big_scene``), in one
run so that the ratio is measured under the same load.

Run:  python -m pytest bench/test_bench_selection.py --benchmark-only -s
The ratio is printed and stored in the selection benchmark's extra_info.
"""
import pytest

import sasse
from sasse.selection import DEFAULT_BUDGET, select

_TIMES = {}


@pytest.mark.benchmark(group="selection")
def test_one_fit_recommended(benchmark, big_scene):
    X, P = big_scene.X_train, big_scene.poses_train
    est = sasse.SASSE(**sasse.RECOMMENDED, random_state=0)
    benchmark.extra_info.update(n=len(X), d=X.shape[1], what="one fit, RECOMMENDED")
    benchmark.pedantic(est.fit, args=(X, P), rounds=2, iterations=1)
    _TIMES["fit"] = benchmark.stats.stats.median


@pytest.mark.benchmark(group="selection")
def test_select_default_space(benchmark, big_scene):
    X, P = big_scene.X_train, big_scene.poses_train
    out = {}

    def run():
        out["sel"] = select(X, P, DEFAULT_BUDGET, random_state=0)

    benchmark.pedantic(run, rounds=1, iterations=1)
    sel = out["sel"]
    t = benchmark.stats.stats.median
    ratio = t / _TIMES["fit"] if "fit" in _TIMES else float("nan")
    benchmark.extra_info.update(n=len(X), d=X.shape[1], candidates=len(sel.candidates),
                                fitted=sum(c.evaluated for c in sel.candidates), chosen=sel.best.label(),
                                ratio_to_one_fit=ratio)
    print(f"\nselection {t:.1f} s for {len(sel.candidates)} candidates "
          f"({sum(c.evaluated for c in sel.candidates)} fitted, refit included); one fit {_TIMES.get('fit', 0):.1f} s; "
          f"ratio {ratio:.1f}x; chosen {sel.best.label()}")
