"""Tracking a sequence (sasse._core.Tracker, Localizer.track): the previous refined pose
is the next frame's prior.  A synthetic wall of landmarks, frames projected with OpenCV
from known poses; candidates counted by a numpy projection of the landmarks."""
import cv2
import numpy as np
import pytest

import sasse
from sasse import _core
from sasse.localizer import Features, LandmarkQueryOptions, LocalizerOptions, TrackerOptions
from sasse.pose import quat_to_rotmat, rotmat_to_quat

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
SIZE = (640, 480)


@pytest.fixture(scope="module")
def wall(wall_localizer):
    return wall_localizer(5, 1500, 8.0)


def _pose(x):
    """Camera-to-world pose (7,) of a camera at (x, 0, 0) looking down +z, slightly yawed."""
    R_c2w = cv2.Rodrigues(np.array([0.0, 0.02 * x, 0.0]))[0]
    return np.r_[rotmat_to_quat(R_c2w), x, 0.0, 0.0]


def _frame(P, D, pose, rng, n=250):
    R_c2w = quat_to_rotmat(pose[:4])
    R, t = R_c2w.T, -R_c2w.T @ pose[4:]
    Xc = P @ R.T + t
    uv = cv2.projectPoints(P, cv2.Rodrigues(R)[0], t, K, np.zeros(4))[0].reshape(-1, 2)
    inside = (Xc[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < SIZE[0]) & (uv[:, 1] >= 0) & (uv[:, 1] < SIZE[1])
    idx = rng.permutation(np.flatnonzero(inside))[:n]
    return Features(uv[idx] + rng.normal(scale=0.3, size=(len(idx), 2)), D[idx], SIZE)


def _visible(P, pose, margin):
    """Landmarks projecting within the image grown by margin * size, in front, at most
    50 m away (numpy, float64)."""
    R_c2w = quat_to_rotmat(pose[:4])
    Xc = (P - pose[4:]) @ R_c2w
    z = Xc[:, 2]
    u = K[0, 0] * Xc[:, 0] / z + K[0, 2]
    v = K[1, 1] * Xc[:, 1] / z + K[1, 2]
    mw, mh = margin * SIZE[0], margin * SIZE[1]
    return int(np.sum((z > 0) & (z <= 50) & (u >= -mw) & (u <= SIZE[0] + mw) & (v >= -mh) & (v <= SIZE[1] + mh)))


def _errors(result, truth):
    dt = np.linalg.norm(result.pose[4:] - truth[4:])
    dq = abs(float(np.dot(result.pose[:4], truth[:4]))) / np.linalg.norm(result.pose[:4])
    return dt, np.degrees(2 * np.arccos(min(1.0, dq)))


def test_a_smooth_sequence_is_tracked_from_the_previous_pose(wall):
    loc, P, D = wall
    rng = np.random.default_rng(1)
    truth = [_pose(x) for x in np.linspace(-2.0, 2.0, 12)]
    out = loc.track([_frame(P, D, p, rng) for p in truth])
    assert [r.tracked for r in out] == [False] + [True] * 11
    assert all(r.refined for r in out)
    for r, p in zip(out, truth):
        dt, dr = _errors(r, p)
        assert dt < 0.01 and dr < 0.2
    margin = TrackerOptions().visibility_margin
    for prev, r in zip(out, out[1:]):
        np.testing.assert_array_equal(r.prior, prev.pose)       # the previous refined pose is the prior
        assert r.prior_confidence == 0.0
        # the C++ projection runs in float32: a landmark on the border may fall either side
        assert abs(r.num_candidates - _visible(P, prev.pose, margin)) <= 2
        assert r.num_candidates < 0.6 * len(P)
        assert r.seconds_descriptor == 0.0 and r.seconds_prior == 0.0   # no VLAD, no SASSE


def test_frame_by_frame_and_tracked_poses_agree(wall):
    """Tracked frames reach the poses that localizing each frame over all landmarks gives."""
    loc, P, D = wall
    rng = np.random.default_rng(2)
    frames = [_frame(P, D, _pose(x), rng) for x in np.linspace(-1.0, 1.0, 6)]
    tracked = loc.track(frames)
    alone = loc.localize(frames, options=LocalizerOptions(landmarks=LandmarkQueryOptions(restrict_to_prior=False)))
    for a, b in zip(tracked, alone):
        assert a.refined and b.refined
        assert np.linalg.norm(a.pose[4:] - b.pose[4:]) < 2e-3


def test_a_lost_frame_is_relocalized_and_tracking_resumes(wall):
    loc, P, D = wall
    rng = np.random.default_rng(3)
    truth = [_pose(x) for x in np.linspace(-1.5, 1.5, 8)]
    frames = [_frame(P, D, p, rng) for p in truth]
    junk = np.abs(rng.normal(size=(250, 128))).astype(np.float32)
    junk /= np.linalg.norm(junk, axis=1, keepdims=True)
    frames[4] = Features(rng.uniform(0, 479, size=(250, 2)), junk, SIZE)   # nothing in it matches
    out = loc.track(frames)
    assert [r.tracked for r in out] == [False, True, True, True, False, False, True, True]
    assert not out[4].refined                       # the lost frame returns SASSE's prior, flagged
    np.testing.assert_array_equal(out[4].pose, out[4].prior)
    assert out[4].prior_confidence > 0.0            # ... the global relocalization's prior
    assert out[5].refined and not out[5].tracked    # relocalized globally, then tracked again
    for i in (5, 6, 7):
        dt, dr = _errors(out[i], truth[i])
        assert dt < 0.01 and dr < 0.2


def test_a_step_beyond_the_limit_relocalizes(wall):
    loc, P, D = wall
    rng = np.random.default_rng(4)
    frames = [_frame(P, D, _pose(x), rng) for x in np.linspace(-1.0, 1.0, 5)]
    out = loc.track(frames, options=TrackerOptions(max_step_m=1e-6))
    assert [r.tracked for r in out] == [False] * 5 and all(r.refined for r in out)
    strict = loc.track(frames, options=TrackerOptions(min_inliers=10 ** 6))
    assert not any(r.tracked for r in strict)


def test_tracker_in_cpp_directly(wall):
    loc, P, D = wall
    rng = np.random.default_rng(6)
    tracker = _core.Tracker(loc._query_core())
    assert not tracker.tracking
    f = _frame(P, D, _pose(0.0), rng)
    r = tracker.track(f.keypoints, f.descriptors)
    assert r.refined and not r.tracked and tracker.tracking
    np.testing.assert_array_equal(tracker.last_pose, r.pose)
    f = _frame(P, D, _pose(0.1), rng)
    assert tracker.track(f.keypoints, f.descriptors).tracked
    tracker.reset()
    assert not tracker.tracking
    assert not tracker.track(f.keypoints, f.descriptors).tracked


@pytest.mark.parametrize("kw, match", [
    (dict(min_inliers=3), r"TrackerOptions.min_inliers must be >= 4, got 3"),
    (dict(max_step_m=0.0), r"TrackerOptions.max_step_m must be > 0"),
    (dict(max_step_m=float("nan")), r"TrackerOptions.max_step_m must be > 0"),
    (dict(max_step_deg=181.0), r"TrackerOptions.max_step_deg must be in \(0, 180\]"),
    (dict(visibility_margin=-0.1), r"TrackerOptions.visibility_margin must be finite and >= 0"),
])
def test_bad_tracker_options_name_the_field(wall, kw, match):
    loc, P, D = wall
    with pytest.raises(ValueError, match=match):
        loc.track([], options=TrackerOptions(**kw))


def test_tracking_errors(wall):
    loc, P, D = wall
    rng = np.random.default_rng(7)
    good = _frame(P, D, _pose(0.0), rng)
    with pytest.raises(TypeError, match=r"a frame must be an image .* or sasse.Features, got dict"):
        loc.track([good, {"keypoints": 1}])
    with pytest.raises(ValueError, match=r"features have D = 64"):
        loc.track([Features(good.keypoints, good.descriptors[:, :64], SIZE)])
    with pytest.raises(ValueError, match=r"the features' image is 800 x 600 pixels, the mapping camera's is 640 x 480"):
        loc.track([Features(good.keypoints, good.descriptors, (800, 600))])
    with pytest.raises(ValueError, match=r"prior must have shape \(7,\)"):
        loc._query_core().localize_from_prior(np.zeros(6), good.keypoints, good.descriptors)
    with pytest.raises(ValueError, match=r"prior must be finite"):
        loc._query_core().localize_from_prior(np.full(7, np.nan), good.keypoints, good.descriptors)
    bare = sasse.Localizer(loc.estimator, loc.descriptor)     # the same model without its map
    with pytest.raises(ValueError, match=r"tracking needs a landmark map"):
        bare.track([good])
    with pytest.raises(ValueError, match=r"tracking needs a landmark map"):
        _core.Tracker(bare._query_core())


def test_cli_localize_sequence(wall, tmp_path, capsys):
    """sasse localize --sequence tracks the images in order; its bad combinations are one
    line and exit 2."""
    from sasse.cli import main

    loc, P, D = wall
    path = loc.save(tmp_path / "wall.sasse")
    for bad, match in ((["--descriptors", str(tmp_path / "x.npy")], "--sequence tracks images"),
                       (["img.png", "--no-refine"], "cannot be combined with --no-refine")):
        assert main(["localize", str(path), "--sequence", *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and match in err[0]
