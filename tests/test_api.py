"""The public Python API: sasse.Model, predict on (d,) and (n, d), score, n_jobs, lazy
subpackages."""
import importlib
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from sklearn.base import BaseEstimator, clone
from sklearn.model_selection import cross_val_score

import sasse
from sasse import _core
from sasse.estimator import SASSE
from sasse.synthetic import make_scene


def _reference():
    # The numpy mirror of the C++ prediction (private module; its name moved once).
    for name in ("sasse._reference", "sasse.reference"):
        try:
            return importlib.import_module(name)
        except ImportError:
            continue
    raise ImportError("no numpy reference module")


@pytest.fixture(scope="module")
def data():
    return make_scene(300, 60, d=32, seed=3)


@pytest.fixture(scope="module")
def fitted(data):
    return SASSE(r=20, n_clusters=2, random_state=0).fit(data.X_train, data.poses_train)


def test_model_is_public_and_load_returns_the_localizer(fitted, tmp_path):
    assert sasse.Model is _core.Model
    assert "Model" in sasse.__all__ and "Localizer" in sasse.__all__ and "Features" in sasse.__all__
    fitted.save(tmp_path / "m.sasse")
    loc = sasse.load(tmp_path / "m.sasse")
    assert type(loc) is sasse.Localizer and type(loc.model) is sasse.Model
    assert isinstance(fitted.core_model(), sasse.Model)
    assert sasse.LocalizerOptions is _core.LocalizerOptions and sasse.LocalizationResult is _core.LocalizationResult
    assert sasse.LandmarkQueryOptions is _core.landmarks.LandmarkQueryOptions
    assert sasse.RansacOptions is _core.landmarks.RansacOptions


def test_predict_takes_a_vector_or_a_batch_and_matches_numpy(fitted, data):
    Xq = data.X_test
    ref, _, _ = _reference().predict(fitted.export_arrays(fitted.dtype), Xq.astype(np.float32))
    batch = fitted.predict(Xq)
    assert batch.shape == (len(Xq), 7)
    np.testing.assert_allclose(batch, ref, rtol=1e-5, atol=1e-5)
    one = fitted.predict(Xq[3])
    assert one.shape == (7,)
    np.testing.assert_allclose(one, ref[3], rtol=1e-5, atol=1e-5)
    core = fitted.core_model()
    np.testing.assert_array_equal(core.predict(Xq.astype(np.float32)), batch)
    np.testing.assert_array_equal(core.predict(Xq.astype(np.float32)[3]), one)
    # float64 and non-contiguous input are converted, the result is the same
    np.testing.assert_array_equal(core.predict(np.asfortranarray(Xq)), batch)
    np.testing.assert_array_equal(core.predict(Xq, num_threads=1), batch)
    np.testing.assert_array_equal(core.predict_batch(Xq.astype(np.float32)), batch)   # still there
    poses, conf = fitted.predict_with_confidence(Xq[3])
    assert poses.shape == (7,) and isinstance(conf, float) and 0 < conf <= 1
    assert isinstance(fitted.route(Xq[3]), int)


def test_predict_rejects_wrong_shapes_naming_them(fitted, data):
    d = data.X_test.shape[1]
    with pytest.raises(ValueError, match=rf"X must have shape \({d},\) or \(n, {d}\), got \({d + 1},\)"):
        fitted.predict(np.zeros(d + 1))
    with pytest.raises(ValueError, match=rf"X must have shape \({d},\) or \(n, {d}\), got \(2, 3, {d}\)"):
        fitted.predict(np.zeros((2, 3, d)))
    with pytest.raises(ValueError, match=rf"X must have shape \(n, {d}\), got \(4, {d - 1}\)"):
        fitted.predict(np.zeros((4, d - 1)))
    core = fitted.core_model()
    with pytest.raises(ValueError, match=rf"x must have shape \(n, {d}\), got \(4, {d - 1}\)"):
        core.predict(np.zeros((4, d - 1), np.float32))
    with pytest.raises(ValueError, match=rf"x must have shape \({d},\) or \(n, {d}\), got 3 dimensions"):
        core.predict(np.zeros((1, 2, d), np.float32))


def _independent_score(pred, poses):
    # scipy for the angle, numpy for the scale: nothing from sasse.pose.
    centres = poses[:, 4:]
    scale = np.sqrt(np.mean(np.sum((centres - centres.mean(0)) ** 2, axis=1)))
    dt = np.linalg.norm(pred[:, 4:] - centres, axis=1) / scale
    rp = Rotation.from_quat(pred[:, [1, 2, 3, 0]])
    rt = Rotation.from_quat(poses[:, [1, 2, 3, 0]])
    dr = np.degrees((rp.inv() * rt).magnitude()) / 180.0
    return -np.median(dt + dr)


def test_score_is_minus_the_median_normalized_error(fitted, data):
    s = fitted.score(data.X_test, data.poses_test)
    assert isinstance(s, float)
    assert s == pytest.approx(_independent_score(fitted.predict(data.X_test), data.poses_test), rel=1e-9)
    # higher is better: the training descriptors score better than descriptors of other poses
    shuffled = data.X_test[np.random.default_rng(0).permutation(len(data.X_test))]
    assert fitted.score(data.X_test, data.poses_test) > fitted.score(shuffled, data.poses_test)
    with pytest.raises(ValueError, match="X has 60 rows but poses has 59"):
        fitted.score(data.X_test, data.poses_test[:-1])


def test_score_serves_scikit_learn_model_selection(data):
    scores = cross_val_score(SASSE(r=10, random_state=0), data.X_train, data.poses_train, cv=2)
    assert scores.shape == (2,) and np.all(scores < 0) and np.all(np.isfinite(scores))


def test_n_jobs_is_a_parameter_that_sets_the_prediction_threads(data):
    est = SASSE(r=10, n_clusters=3, random_state=0, n_jobs=1)
    assert est.get_params()["n_jobs"] == 1 and clone(est).n_jobs == 1
    P1 = est.fit(data.X_train, data.poses_train).predict(data.X_test)
    assert est._batch_threads() == 1
    P3 = est.set_params(n_jobs=3).fit(data.X_train, data.poses_train).predict(data.X_test)
    assert est._batch_threads() == 3 and est.set_params(n_jobs=None)._batch_threads() == 0   # 0: the core's pool
    np.testing.assert_array_equal(P1, P3)


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, "2"])
def test_n_jobs_rejects_bad_values(data, bad):
    with pytest.raises(ValueError, match=r"n_jobs must be None, -1 or a positive integer, got"):
        SASSE(r=10, n_jobs=bad).fit(data.X_train, data.poses_train)


def test_scikit_learn_private_validate_params_is_not_shadowed():
    assert "_validate_params" not in SASSE.__dict__
    if hasattr(BaseEstimator, "_validate_params"):
        assert SASSE._validate_params is BaseEstimator._validate_params


@pytest.mark.slow
def test_subpackages_load_lazily_on_attribute_access():
    code = (
        "import sys, sasse\n"
        "heavy = [m for m in ('sklearn', 'cv2', 'scipy', 'matplotlib', 'sasse.estimator', 'sasse.datasets')"
        " if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "assert callable(sasse.datasets.load_7scenes) and callable(sasse.pgo.refine_sequence)\n"
        "assert callable(sasse.features.VLAD) and callable(sasse.baselines.MeanPose)\n"
        "import sasse.experiments\n"
        "assert sasse.SASSE.__module__ == 'sasse.estimator' and callable(sasse.load)\n"
        "assert 'datasets' in dir(sasse)\n"
        "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_unknown_attribute_is_an_attribute_error():
    with pytest.raises(AttributeError, match="module 'sasse' has no attribute 'nope'"):
        sasse.nope
    assert all(hasattr(sasse, name) for name in sasse.__all__)
