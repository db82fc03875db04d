"""Per-query confidence: C++ core against the numpy reference, its range, that it ranks
errors (ROC AUC), evaluation.confidence_auc, the Localizer and the CLI column."""
import numpy as np
import pytest

from sasse import Localizer, _core
from sasse import _reference as reference
from sasse._reference import model as reference_model
from sasse.cli import main
from sasse.estimator import SASSE
from sasse.evaluation import confidence_auc, pose_errors
from sasse.synthetic import make_scene

CONFIGS = {
    "ieee": dict(r=50, n_clusters=4, precision=16),
    "ieee-range": dict(r=50, n_clusters=4, precision=16, decoder="range"),
    "gray": dict(r=40, n_clusters=2, encoding="gray", precision=10),
    "continuous": dict(n_clusters=3, encoding="continuous"),
    "ieee32-k1": dict(r=40, precision=32),
    "thermometer": dict(r=30, n_clusters=2, encoding="thermometer", precision=32),
}


@pytest.fixture(scope="module")
def fitted(scene):
    return {name: SASSE(random_state=0, dtype="float32", **kw).fit(scene.X_train, scene.poses_train) for name, kw in CONFIGS.items()}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_cpp_confidence_of_a_score_row_equals_reference(fitted, scene, name, rng):
    est = fitted[name]
    core = est.core_model("float32")
    arrays = est.export_arrays("float32")
    X = np.ascontiguousarray(scene.X_test[:150], np.float32)
    parts, S = core.decision_batch(X)
    L = core.label_dim
    S = np.concatenate([S, (rng.standard_normal((50, L)) * 2).astype(np.float32)])
    parts = np.concatenate([parts, rng.integers(0, core.num_parts, 50)])
    margins = np.concatenate([rng.exponential(1.0, 150), np.full(50, np.inf)])
    for s, j, m in zip(S, parts, margins):
        want = reference.confidence(arrays, arrays["parts"][j], s[None].astype(np.float64), np.array([m]))[0]
        assert core.confidence(s, int(j), float(m)) == pytest.approx(want, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_predict_with_confidence_matches_reference_and_predict(fitted, scene, name):
    est = fitted[name]
    X = np.ascontiguousarray(scene.X_test, np.float32)
    poses, conf = est.predict_with_confidence(X)
    np.testing.assert_array_equal(poses, est.predict(X))
    assert conf.shape == (X.shape[0],) and conf.dtype == np.float64
    assert np.all((conf > 0) & (conf <= 1))
    ref_poses, ref_conf = reference.predict_with_confidence(est.export_arrays("float32"), X)
    # float32 scores against float64 ones: equal wherever no bit sits within rounding of 0.
    close = np.abs(conf - ref_conf) <= 1e-4 * np.maximum(ref_conf, 1e-3)
    assert close.mean() > 0.97
    core = est.core_model("float32")
    single = np.array([core.predict_with_confidence(x)[1] for x in X[:100]])
    np.testing.assert_allclose(single, conf[:100], rtol=1e-5)   # single-row vs blocked GEMM rounding
    p2, c2 = core.predict_batch_with_confidence(X, num_threads=2)
    np.testing.assert_array_equal(c2, conf)
    np.testing.assert_array_equal(p2, poses)


@pytest.fixture(scope="module")
def mixed_scene():
    """Every second test descriptor degraded: scaled down (a low-contrast image: scores
    shrink towards the thresholds) or drowned in noise (scores overshoot +-1).  Those
    frames have the larger errors, so a sensible confidence must rank them lower."""
    sc = make_scene(2500, 800, d=128, seed=3)
    rng = np.random.default_rng(3)
    bad = np.arange(sc.X_test.shape[0]) % 2 == 1
    scaled, noisy = sc.X_test.copy(), sc.X_test.copy()
    scaled[bad] *= 0.2
    noisy[bad] += 5.0 * np.sqrt(1.0 / noisy.shape[1]) * rng.standard_normal((bad.sum(), noisy.shape[1]))
    return sc, {"scaled": scaled, "noisy": noisy}


# Measured (translation AUC): scaled 0.76 / 0.76 / 0.73 / 0.90, noisy 0.65 / 0.66 / 0.68 / 0.98.
@pytest.mark.parametrize("name", ["ieee", "ieee-range", "gray", "continuous", "thermometer"])
@pytest.mark.parametrize("degradation,bound", [("scaled", 0.65), ("noisy", 0.55)])
def test_confidence_ranks_errors(mixed_scene, name, degradation, bound):
    sc, Xs = mixed_scene
    est = SASSE(random_state=0, **CONFIGS[name]).fit(sc.X_train, sc.poses_train)
    poses, conf = est.predict_with_confidence(Xs[degradation])
    t, r = pose_errors(poses, sc.poses_test)
    auc = confidence_auc(conf, t, r)
    assert auc["translation"] > bound, auc


def test_confidence_ranks_errors_on_the_plain_scene(fitted, scene):
    poses, conf = fitted["ieee"].predict_with_confidence(scene.X_test)
    t, _ = pose_errors(poses, scene.poses_test)
    assert confidence_auc(conf, t)["translation"] > 0.65   # measured 0.74


# ------------------------------------------------------------ confidence_auc
def test_confidence_auc_hand_computed():
    conf = [0.9, 0.8, 0.3, 0.1]
    t = [0.1, 0.5, 0.2, 0.9]      # median 0.35: frames 0 and 2 are the good ones
    # good-bad pairs ranked right: (0.9>0.8), (0.9>0.1), (0.3>0.1); wrong: (0.3<0.8) -> 3/4
    assert confidence_auc(conf, t) == {"translation": 0.75}
    r = [5.0, 1.0, 2.0, 4.0]      # median 3: frames 1 and 2 good; right: (0.8>0.1), (0.3>0.1);
    # wrong: (0.8<0.9), (0.3<0.9) -> 2/4
    assert confidence_auc(conf, t, r) == {"translation": 0.75, "rotation": 0.5}
    # ties count one half
    assert confidence_auc([0.5, 0.5], [0.1, 0.2]) == {"translation": 0.5}


@pytest.mark.parametrize("args,exc,msg", [
    (([0.5, 0.4], [0.1, 0.2, 0.3]), ValueError, r"t_err must have shape \(2,\), got \(3,\)"),
    (([[0.5, 0.4]], [0.1, 0.2]), ValueError, r"confidence must have shape \(n,\), got \(1, 2\)"),
    (([0.5, np.nan], [0.1, 0.2]), ValueError, "confidence must be finite: entry 1 is nan"),
    ((["a", "b"], [0.1, 0.2]), TypeError, "confidence must be a real array, got dtype <U1"),
    (([0.5, 0.4], [0.1, 0.1]), ValueError, "t_err has no frame below its median"),
    (([0.5, 0.4], [0.1, 0.2], [1.0]), ValueError, r"r_err must have shape \(2,\), got \(1,\)"),
])
def test_confidence_auc_validates_input(args, exc, msg):
    with pytest.raises(exc, match=msg):
        confidence_auc(*args)


# ------------------------------------------------------------ bad input
def test_predict_with_confidence_validates_input(fitted):
    est = fitted["ieee"]
    core = est.core_model("float32")
    with pytest.raises(ValueError, match=r"X must have shape \(n, 256\), got \(3, 100\)"):
        est.predict_with_confidence(np.zeros((3, 100)))
    with pytest.raises(ValueError, match=r"X must have shape \(256,\) or \(n, 256\), got \(100,\)"):
        est.predict_with_confidence(np.zeros(100))
    X = np.zeros((4, 256))
    X[2, 5] = np.inf
    with pytest.raises(ValueError, match="row 2 holds NaN or Inf"):
        est.predict_with_confidence(X)
    with pytest.raises(ValueError, match="x must have 256 elements, got 255"):
        core.predict_with_confidence(np.zeros(255, np.float32))
    with pytest.raises(ValueError, match=r"X must have shape \(n, 256\), got \(2, 3\)"):
        core.predict_batch_with_confidence(np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match="scores must have 112 entries, got 5"):
        core.confidence(np.zeros(5, np.float32), 0)
    with pytest.raises(ValueError, match=r"part must be in \[0, 4\), got 4"):
        core.confidence(np.zeros(112, np.float32), 4)
    with pytest.raises(ValueError, match="router_margin must be >= 0"):
        core.confidence(np.zeros(112, np.float32), 0, -1.0)
    with pytest.raises(ValueError, match="scores must be finite"):
        core.confidence(np.full(112, np.nan, np.float32), 0)


# ------------------------------------------------------------ localizer + CLI
def test_localizer_and_cli_report_confidence(fitted, scene, tmp_path, capsys):
    est = fitted["ieee"]
    X = np.ascontiguousarray(scene.X_test[:5], np.float32)
    path = Localizer(est).save(tmp_path / "m.sasse")
    loc = Localizer.load(path)
    res = loc.localize(X)
    poses, conf = np.array([r.pose for r in res]), np.array([r.prior_confidence for r in res])
    want_p, want_c = est.predict_with_confidence(X)
    np.testing.assert_array_equal(poses, want_p)
    np.testing.assert_array_equal(conf, want_c)
    np.save(tmp_path / "X.npy", X)
    assert main(["localize", str(path), "--descriptors", str(tmp_path / "X.npy"), "--confidence"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == "# image qw qx qy qz tx ty tz confidence"
    assert [float(line.split()[-1]) for line in lines[1:]] == pytest.approx(want_c, abs=1e-4)
    assert main(["localize", str(path), "--descriptors", str(tmp_path / "X.npy")]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == "# image qw qx qy qz tx ty tz" and len(lines[1].split()) == 8
    with pytest.raises(ValueError, match="trained on external descriptors"):
        loc.localize(np.zeros((4, 4), np.uint8))


# ------------------------------------------------------------ far-off inputs
FAR_CONFIGS = {
    "ieee": dict(r=20, n_clusters=2, precision=16),
    "gray": dict(r=20, n_clusters=2, encoding="gray", precision=10),
    "thermometer": dict(r=20, n_clusters=2, encoding="thermometer", precision=16),
    "continuous": dict(n_clusters=2, encoding="continuous"),
}
ROTATIONS = ["quaternion", "hemisphere", "matrix"]


@pytest.fixture(scope="module")
def far_scene():
    return make_scene(1200, 300, d=64, seed=5)


def _far_sets(X):
    """Inputs no query should be trusted on: the test queries scaled by 10^k (k = 3..30),
    random vectors (entries N(0, 1)) and zeros."""
    rng = np.random.default_rng(11)
    sets = {f"X*1e{k}": X[:100] * 10.0 ** k for k in range(3, 31)}
    sets["random N(0, 1)"] = rng.standard_normal((200, X.shape[1]))
    sets["zeros"] = np.zeros((4, X.shape[1]))
    return {what: np.ascontiguousarray(A, np.float32) for what, A in sets.items()}


@pytest.mark.parametrize("rotation", ROTATIONS)
@pytest.mark.parametrize("name", list(FAR_CONFIGS))
def test_far_random_and_zero_inputs_rank_below_the_queries(far_scene, name, rotation):
    """The median confidence of every far-off set is at most the 10th percentile of the
    real test queries', in the core and in the float64 mirror.  (The flip term of ieee
    and gray is bounded, so before the score overshoot entered u, the queries scaled by
    1e3 .. 1e30 and random vectors scored above most real queries.)"""
    sc = far_scene
    est = SASSE(random_state=0, dtype="float32", rotation=rotation, **FAR_CONFIGS[name]).fit(sc.X_train, sc.poses_train)
    arrays = est.export_arrays("float32")
    X = np.ascontiguousarray(sc.X_test, np.float32)
    p10 = np.percentile(est.predict_with_confidence(X)[1], 10)
    ref_p10 = np.percentile(reference.predict_with_confidence(arrays, X.astype(np.float64))[1], 10)
    for what, A in _far_sets(X).items():
        conf = est.predict_with_confidence(A)[1]
        assert np.median(conf) <= p10, (what, np.median(conf), p10)
        ref = reference.predict_with_confidence(arrays, A.astype(np.float64))[1]
        assert np.median(ref) <= ref_p10, (what, np.median(ref), ref_p10)


def test_score_overshoot_hand_computed():
    s = np.array([[0.5, -2.0, 3.0, -6.0], [1.0, 1.0, -1.0, 0.0]])
    # excesses over |s| = 2: (0, 0, 1, 4) -> sqrt((1 + 16) / 4); none in the second row
    np.testing.assert_allclose(reference_model.score_overshoot(s), [np.sqrt(17 / 4), 0.0], rtol=0, atol=1e-15)


@pytest.mark.parametrize("name", ["ieee", "gray"])
def test_overshoot_multiplies_the_confidence_of_the_row_clipped_to_2(fitted, name):
    """A sign-decoded word encoding: clipping scores to +-2 keeps every word (same signs)
    and every flip probability (capped at 1/2 from |s| = 2 on), so the confidence of s
    is that of clip(s, -2, 2) times exp(-RMS(max(0, |s| - 2))); C++ equals the mirror."""
    est = fitted[name]
    core = est.core_model("float32")
    arrays = est.export_arrays("float32")
    rng = np.random.default_rng(3)
    S = (rng.standard_normal((20, core.label_dim)) * 4).astype(np.float32)
    for s in S:
        clipped = np.clip(s, -2, 2).astype(np.float32)
        over = np.sqrt(np.mean(np.maximum(np.abs(s.astype(np.float64)) - 2, 0) ** 2))
        assert over > 0
        got = core.confidence(s, 0, float("inf"))
        assert got == pytest.approx(core.confidence(clipped, 0, float("inf")) * np.exp(-over), rel=1e-12)
        want = reference.confidence(arrays, arrays["parts"][0], s[None].astype(np.float64), np.array([np.inf]))[0]
        assert got == pytest.approx(want, rel=1e-12, abs=1e-300)
