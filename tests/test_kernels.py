"""The kernel set behind every product, and a whole prediction through the portable one.

The set is chosen once per process from SASSE_KERNEL (auto | portable | avx2), so each
case runs in a fresh interpreter.  The portable kernel (Eigen GEMV/GEMM) is what ARM,
Apple silicon, Windows and x86-64 CPUs without AVX2 run.
"""
import os
import subprocess
import sys
import textwrap

import pytest

from sasse import _core

WHOLE_PREDICT = textwrap.dedent("""\
    import importlib, json
    import numpy as np
    from sasse.estimator import SASSE
    from sasse.synthetic import make_scene

    ref = None
    for name in ("sasse._reference", "sasse.reference"):
        try:
            ref = importlib.import_module(name)
            break
        except ImportError:
            pass
    s = make_scene(600, 200, d=96, seed=4)
    worst = {}
    for enc, bits in (("ieee", 16), ("thermometer", 32), ("continuous", 16)):
        est = SASSE(r=30, n_clusters=3, encoding=enc, precision=bits, random_state=0).fit(s.X_train, s.poses_train)
        core = est.core_model("float32")
        X = s.X_test.astype(np.float32)
        want, parts, scores = ref.predict(est.export_arrays("float32"), X)
        got_parts, got_scores = core.decision_batch(X)
        assert (got_parts == parts).all(), enc
        # scores: float32 products against the float64 reference, relative to their scale
        err = np.abs(got_scores - scores).max() / np.abs(scores).max()
        batch, one = core.predict(X), np.stack([core.predict(x) for x in X])
        same = np.mean(np.all(np.abs(batch - want) <= 1e-5 * (1 + np.abs(want)), axis=1))
        worst[enc] = dict(kernel=core.kernel, score_rel_err=float(err), rows_equal=float(same),
                          batch_vs_single=float((np.abs(batch - one) / (1 + np.abs(one))).max()))
    print(json.dumps(worst))
    """)


def _run(code, kernel):
    env = dict(os.environ, SASSE_KERNEL=kernel)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)


@pytest.mark.parametrize("kernel", _core._kernel_names())
@pytest.mark.slow
def test_whole_predict_through_each_kernel_matches_numpy(kernel):
    import json

    out = _run(WHOLE_PREDICT, kernel)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    for enc, r in res.items():
        assert r["kernel"] == kernel, enc
        assert r["score_rel_err"] < 1e-5, (enc, r)
        # a score within float32 rounding of 0 may decode to the other bit: allow a few rows
        assert r["rows_equal"] >= 0.98, (enc, r)
        assert r["batch_vs_single"] <= 1e-6, (enc, r)


@pytest.mark.slow
def test_portable_is_always_available_and_auto_picks_the_fastest():
    names = _core._kernel_names()
    assert "portable" in names
    code = "from sasse.synthetic import make_scene; from sasse.estimator import SASSE; " \
           "s = make_scene(200, 5, d=16, seed=0); print(SASSE(r=5).fit(s.X_train, s.poses_train).core_model().kernel)"
    out = _run(code, "auto")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ("avx2" if "avx2" in names else "portable")


@pytest.mark.slow
def test_unknown_kernel_name_is_an_error_at_model_construction():
    code = "from sasse.synthetic import make_scene; from sasse.estimator import SASSE; " \
           "s = make_scene(200, 5, d=16, seed=0); SASSE(r=5).fit(s.X_train, s.poses_train).core_model()"
    out = _run(code, "neon")
    assert out.returncode != 0
    assert "ValueError: SASSE_KERNEL must be 'auto', 'portable' or 'avx2', got 'neon'" in out.stderr
