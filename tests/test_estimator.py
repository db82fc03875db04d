"""The SASSE estimator end to end, against baselines and scikit-learn references."""
import pickle

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.utils.estimator_checks import parametrize_with_checks

from sasse import codec
from sasse import _reference as reference
from sasse._reference import codec as refcodec
from sasse.estimator import MIN_PART_SAMPLES, SASSE
from sasse.pose import mean_rotation, pose_to_matrix, rotation_error_deg, translation_error
from sasse.synthetic import make_scene


def medians(P, truth):
    return (float(np.median(translation_error(P[:, 4:], truth[:, 4:]))),
            float(np.median(rotation_error_deg(P[:, :4], truth[:, :4]))))


def mean_pose_baseline(scene):
    m = np.r_[mean_rotation(scene.poses_train[:, :4]), scene.poses_train[:, 4:].mean(0)]
    return medians(np.tile(m, (len(scene.poses_test), 1)), scene.poses_test)


# Measured on this scene (3000 train, d = 256, seed 0), median translation / rotation:
# mean pose 1.62 m / 89 deg; ieee all columns 0.43 m / 10.8 deg; continuous (direct
# 7-D ridge) 0.22 m / 5.9 deg.  With r = 50 of the columns the result depends on which
# columns the leverage sampler draws: over random_state 0..4, ieee r=50 gave 0.73-1.58 m
# and 13-33 deg, gray-10 r=50 0.68-1.33 m and 9-11.5 deg, so r = 50 is *not* reliably
# under half the baseline in translation here and is not asserted (docs/architecture.md).
@pytest.mark.parametrize("params", [
    dict(encoding="ieee", precision=16, r=112),
    dict(encoding="gray", precision=10, r=70),
    dict(encoding="continuous"),
    dict(encoding="thermometer", precision=16, r=50),
], ids=["ieee-all-columns", "gray10-all-columns", "continuous", "thermometer16-r50"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_model_really_learns(scene, params, seed):
    base_t, base_r = mean_pose_baseline(scene)
    est = SASSE(random_state=seed, **params).fit(scene.X_train, scene.poses_train)
    t, r = medians(est.predict(scene.X_test), scene.poses_test)
    assert t < 0.5 * base_t and r < 0.5 * base_r, (t, r, base_t, base_r)


@pytest.mark.slow
def test_all_informative_columns_at_least_as_good_as_r10(scene):
    full = SASSE(r=112, random_state=0).fit(scene.X_train, scene.poses_train)
    small = SASSE(r=10, random_state=0).fit(scene.X_train, scene.poses_train)
    assert full.r_[0] < 112          # rank cap: constant/dependent columns are not used
    tf, rf = medians(full.predict(scene.X_test), scene.poses_test)
    ts, rs = medians(small.predict(scene.X_test), scene.poses_test)
    assert tf <= ts and rf <= rs
    assert full.selection_objective_[0] < small.selection_objective_[0]


@pytest.fixture(scope="module")
def regions():
    return make_scene(4000, 1000, d=256, n_regions=4, region_spacing=8.0, seed=2)


@pytest.mark.slow
def test_clusters_beat_one_part_on_separated_regions(regions):
    one = SASSE(r=50, n_clusters=1, random_state=0).fit(regions.X_train, regions.poses_train)
    eight = SASSE(r=50, n_clusters=8, random_state=0).fit(regions.X_train, regions.poses_train)
    t1, r1 = medians(one.predict(regions.X_test), regions.poses_test)
    t8, r8 = medians(eight.predict(regions.X_test), regions.poses_test)
    # measured: k=1 2.99 m / 37.1 deg, k=8 1.12 m / 19.6 deg
    assert t8 < 0.5 * t1 and r8 < r1


@pytest.mark.slow
def test_router_equals_linear_svc_argmax(regions):
    est = SASSE(r=20, n_clusters=5, random_state=0).fit(regions.X_train, regions.poses_train)
    X = regions.X_test
    ovr = np.stack([s.decision_function(X) for s in est.router_svms_], axis=1)
    want = np.argmax(ovr, axis=1)
    arrays = {"router": est.router_}          # float64 hyperplanes
    np.testing.assert_array_equal(reference.route(arrays, X), want)
    # the C++ router with float32 weights: equal except within rounding of a tie
    got = est.route(X)
    top2 = np.sort(ovr, axis=1)[:, -2:]
    near_tie = (top2[:, 1] - top2[:, 0]) < 1e-4
    assert np.all((got == want) | near_tie)
    # routing follows the partition it was trained on
    assert np.mean(est.route(regions.X_train) == est.train_parts_) > 0.95


@pytest.mark.slow
def test_constant_label_columns_come_back_exactly(scene, rng):
    est = SASSE(r=30, n_clusters=2, random_state=0).fit(scene.X_train, scene.poses_train)
    Xq = np.concatenate([scene.X_test, 50 * rng.standard_normal((200, 256))])
    parts, S = est.core_model().decision_batch(np.ascontiguousarray(Xq, np.float32))
    for j, part in enumerate(est.parts_):
        rows = est.train_parts_ == j
        Y = codec.encode(scene.poses_train[rows], "ieee", 16)
        const = np.flatnonzero(np.all(Y == Y[0], axis=0))
        assert 0 in const                      # the sign bit of qw is always 0 (qw >= 0)
        assert const.size >= 5                 # measured: 8 here (top exponent bits)
        np.testing.assert_array_equal(part.Z[:, const], 0.0)
        sel = parts == j
        np.testing.assert_array_equal(refcodec.scores_to_bits(S[sel][:, const]),
                                      np.broadcast_to((Y[0, const] > 0).astype(np.uint8), (sel.sum(), const.size)))


@pytest.mark.parametrize("encoding,precision", [("ieee", 16), ("gray", 8), ("continuous", 16), ("thermometer", 32)])
@pytest.mark.slow
def test_predictions_never_nan_even_far_off_distribution(scene, rng, encoding, precision):
    est = SASSE(r=40, n_clusters=3, encoding=encoding, precision=precision, random_state=0)
    est.fit(scene.X_train, scene.poses_train)
    Xq = rng.standard_normal((2000, 256)) * rng.choice([1e-3, 1.0, 1e3], size=(2000, 1))
    P = est.predict(Xq)
    assert np.all(np.isfinite(P))
    np.testing.assert_allclose(np.linalg.norm(P[:, :4], axis=1), 1.0, atol=1e-12)
    assert np.all(P[:, 0] >= 0)
    lo, hi = scene.poses_train.min(0), scene.poses_train.max(0)
    assert np.all(P[:, 4:] >= lo[4:] - 1e-12) and np.all(P[:, 4:] <= hi[4:] + 1e-12)


def test_chunked_fit_equals_one_shot_fit(small_scene):
    a = SASSE(r=20, n_clusters=2, chunk_size=37, random_state=3).fit(small_scene.X_train, small_scene.poses_train)
    b = SASSE(r=20, n_clusters=2, chunk_size=100000, random_state=3).fit(small_scene.X_train, small_scene.poses_train)
    for pa, pb in zip(a.parts_, b.parts_):
        np.testing.assert_array_equal(pa.columns, pb.columns)
        np.testing.assert_allclose(pa.W, pb.W, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(pa.Z, pb.Z, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(pa.mu, pb.mu, atol=1e-14)
    np.testing.assert_array_equal(a.predict(small_scene.X_test), b.predict(small_scene.X_test))


def test_matrix_poses_fit_like_quaternion_poses(small_scene):
    T = pose_to_matrix(small_scene.poses_train)
    a = SASSE(r=15, random_state=0).fit(small_scene.X_train, T)
    b = SASSE(r=15, random_state=0).fit(small_scene.X_train, small_scene.poses_train)
    np.testing.assert_array_equal(a.predict(small_scene.X_test), b.predict(small_scene.X_test))


def test_fit_is_deterministic_and_idempotent(small_scene):
    est = SASSE(r=15, n_clusters=2, random_state=5)
    p1 = est.fit(small_scene.X_train, small_scene.poses_train).predict(small_scene.X_test)
    p2 = est.fit(small_scene.X_train, small_scene.poses_train).predict(small_scene.X_test)
    p3 = clone(est).fit(small_scene.X_train, small_scene.poses_train).predict(small_scene.X_test)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(p1, p3)


def test_sklearn_params_clone_and_pickle(small_scene):
    est = SASSE(r=12, n_clusters=2, precision=32, encoding="ieee", alpha=0.5, selection="qr",
                cluster_on="positions", random_state=1)
    params = est.get_params()
    assert params["r"] == 12 and params["selection"] == "qr" and params["cluster_on"] == "positions"
    est.set_params(alpha=0.2)
    assert clone(est).get_params()["alpha"] == 0.2
    est.fit(small_scene.X_train, small_scene.poses_train)
    assert est.n_features_in_ == 64 and est.bits_ == 32 and est.label_dim_ == 224
    restored = pickle.loads(pickle.dumps(est))
    np.testing.assert_array_equal(restored.predict(small_scene.X_test), est.predict(small_scene.X_test))
    # fit does not change the constructor parameters
    assert est.get_params()["r"] == 12


def test_predict_subset_and_order_invariance(small_scene):
    est = SASSE(r=15, n_clusters=2, random_state=0).fit(small_scene.X_train, small_scene.poses_train)
    X = small_scene.X_test
    full = est.predict(X)
    perm = np.random.default_rng(0).permutation(len(X))
    np.testing.assert_array_equal(est.predict(X[perm]), full[perm])
    np.testing.assert_array_equal(est.predict(X[:7]), full[:7])


# ------------------------------------------------------------------ bad input
@pytest.fixture(scope="module")
def fitted_small(small_scene):
    return SASSE(r=10, random_state=0).fit(small_scene.X_train, small_scene.poses_train)


def test_not_fitted():
    with pytest.raises(NotFittedError, match="not fitted"):
        SASSE().predict(np.zeros((2, 3)))


def test_wrong_dimension_at_predict(fitted_small):
    with pytest.raises(ValueError, match=r"X must have shape \(n, 64\), got \(5, 63\)"):
        fitted_small.predict(np.zeros((5, 63)))
    with pytest.raises(ValueError, match=r"X must have shape \(64,\) or \(n, 64\), got \(63,\)"):
        fitted_small.predict(np.zeros(63))


def test_nan_in_descriptors(small_scene, fitted_small):
    X = small_scene.X_train.copy()
    X[17, 3] = np.nan
    with pytest.raises(ValueError, match="row 17 holds NaN or Inf"):
        SASSE(r=10).fit(X, small_scene.poses_train)
    Xq = small_scene.X_test.copy()
    Xq[2, 0] = np.inf
    with pytest.raises(ValueError, match="row 2 holds NaN or Inf"):
        fitted_small.predict(Xq)


def test_bad_poses(small_scene):
    X, P = small_scene.X_train, small_scene.poses_train
    with pytest.raises(ValueError, match=r"poses must have shape \(n, 7\).*got \(400, 6\)"):
        SASSE(r=10).fit(X, P[:, :6])
    bad = P.copy()
    bad[5, 6] = np.nan
    with pytest.raises(ValueError, match="row 5 holds NaN or Inf"):
        SASSE(r=10).fit(X, bad)
    bad = P.copy()
    bad[9, :4] *= 3
    with pytest.raises(ValueError, match=r"poses\[9\] quaternion has norm 3"):
        SASSE(r=10).fit(X, bad)
    with pytest.raises(ValueError, match="X has 400 rows but poses has 399"):
        SASSE(r=10).fit(X, P[:-1])


def test_too_few_samples(small_scene):
    X, P = small_scene.X_train, small_scene.poses_train
    with pytest.raises(ValueError, match="n_samples = 30 is too small for r = 50"):
        SASSE(r=50).fit(X[:30], P[:30])
    with pytest.raises(ValueError, match=f"too small for n_clusters = 8: need at least {8 * MIN_PART_SAMPLES}"):
        SASSE(r=5, n_clusters=8).fit(X[:60], P[:60])


def test_cluster_with_too_few_samples(small_scene, rng):
    X = small_scene.X_train.copy()
    X[:3] += 100.0            # three far outliers become their own k-means cluster
    with pytest.raises(ValueError, match=r"cluster \d received 3 training samples.*Lower n_clusters"):
        SASSE(r=10, n_clusters=2, random_state=0).fit(X, small_scene.poses_train)


@pytest.mark.parametrize("params,msg", [
    (dict(precision=8), r"precision must be one of \(16, 32, 64\)"),
    (dict(precision=24), r"precision must be one of \(16, 32, 64\)"),
    (dict(encoding="gray", precision=40), r"precision must be in \[1, 32\]"),
    (dict(encoding="binary"), "encoding must be one of"),
    (dict(selection="random"), "selection must be one of"),
    (dict(cluster_on="poses"), "cluster_on must be one of"),
    (dict(alpha=0.0), "alpha must be a positive finite number"),
    (dict(alpha=-1.0), "alpha must be a positive finite number"),
    (dict(r=0), "r must be >= 1"),
    (dict(r=2.5), "r must be an integer"),
    (dict(n_clusters=0), "n_clusters must be >= 1"),
    (dict(chunk_size=0), "chunk_size must be >= 1"),
    (dict(router_C=float("nan")), "router_C must be a positive finite number"),
])
def test_bad_parameters(small_scene, params, msg):
    with pytest.raises(ValueError, match=msg):
        SASSE(**params).fit(small_scene.X_train, small_scene.poses_train)


def test_bad_storage_dtype(fitted_small):
    with pytest.raises(ValueError, match="dtype must be one of"):
        fitted_small.storage_bytes("float8")


# ------------------------------------------------------- scikit-learn checks
# scikit-learn's generic checks draw 1-D random targets y.  SASSE's target is a pose
# matrix (n, 7) [qw qx qy qz tx ty tz] with unit quaternions, so every check that
# fits on such a y cannot apply; each is listed here and must fail (xfail_strict).
# Their intent is covered above with pose targets: pickling, idempotent fit, clone,
# subset/order invariance, n_features_in_, parameters left unchanged by fit.
_NEEDS_POSE_TARGETS = "fits on a random 1-D y; SASSE needs (n, 7) poses (tested above with poses)"
_EXPECTED_FAILED = {name: _NEEDS_POSE_TARGETS for name in [
    "check_fit_score_takes_y", "check_estimators_overwrite_params", "check_dont_overwrite_parameters",
    "check_estimators_fit_returns_self", "check_readonly_memmap_input", "check_n_features_in_after_fitting",
    "check_positive_only_tag_during_fit", "check_estimators_dtypes", "check_pipeline_consistency",
    "check_estimators_nan_inf", "check_estimators_pickle", "check_f_contiguous_array_estimator",
    "check_methods_sample_order_invariance", "check_methods_subset_invariance", "check_fit2d_1sample",
    "check_fit2d_1feature", "check_dict_unchanged", "check_fit_idempotent", "check_fit_check_is_fitted",
    "check_n_features_in", "check_fit2d_predict1d", "check_dtype_object",
]}


@parametrize_with_checks([SASSE(r=5, random_state=0)], expected_failed_checks=lambda est: _EXPECTED_FAILED)
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_failed_refit_leaves_no_stale_model(small_scene):
    est = SASSE(r=10, random_state=0).fit(small_scene.X_train, small_scene.poses_train)
    est.predict(small_scene.X_test)
    bad = small_scene.poses_train.copy()
    bad[0, 4] = 1e6                      # does not fit in float16
    with pytest.raises(ValueError, match="does not fit in a 16-bit IEEE float"):
        est.fit(small_scene.X_train, bad)
    with pytest.raises(NotFittedError):
        est.predict(small_scene.X_test)


def test_float16_export_is_robust_to_a_descriptor_offset(small_scene):
    # The intercept is re-derived from the rounded W; with c from the float64 W the
    # rounding error would grow with the descriptor mean (here +5 on every entry).
    X, Xq = small_scene.X_train + 5.0, small_scene.X_test + 5.0
    est = SASSE(r=20, random_state=0).fit(X, small_scene.poses_train)
    a16 = est.export_arrays("float16")
    exact = reference.scores({k: est.parts_[0].__dict__[k] for k in ("W", "c", "Z", "mu")}, Xq)
    s16 = reference.scores(a16["parts"][0], Xq)
    flips = np.mean((exact > 0) != (s16 > 0))
    assert flips < 2e-3, flips
    np.testing.assert_allclose(a16["parts"][0]["c"], -(est.parts_[0].mean_x @ a16["parts"][0]["W"].astype(float)), rtol=1e-6)


def test_one_preset_table_behind_every_default():
    """SASSE() is PAPER without the partition; sasse train's and the experiments'
    defaults are the table's presets, not copies."""
    import inspect

    import sasse
    from sasse.estimator import PAPER, PRESETS, RECOMMENDED, preset_label
    from sasse.experiments import DEFAULT_SASSE
    from sasse.workflow import train

    assert PRESETS == {"paper": PAPER, "recommended": RECOMMENDED} and sasse.PRESETS is PRESETS
    assert PAPER == dict(encoding="ieee", precision=16, r=50, n_clusters=4, decoder="sign")
    defaults = SASSE().get_params()
    assert {k: defaults[k] for k in PAPER} == {**PAPER, "n_clusters": 1}
    assert DEFAULT_SASSE == {k: v for k, v in PAPER.items() if k != "decoder"}
    # workflow.train leaves the configuration to RECOMMENDED (as the CLI does)
    sig = inspect.signature(train).parameters
    assert all(sig[k].default is None for k in ("r", "clusters", "precision", "encoding", "decoder"))
    assert repr(SASSE(**PAPER)) == "SASSE(n_clusters=4)"
    assert preset_label(RECOMMENDED) == "sasse thermometer b=16 r=20 k=4 matrix (positions)"
    assert preset_label({"encoding": "continuous", "n_clusters": 2}) == "sasse continuous k=2"
