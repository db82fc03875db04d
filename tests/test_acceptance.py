"""The acceptance rule of a landmark query (min_inliers, min_inlier_ratio) and its choice
on validation: the simulation from two localizations per frame must equal what the C++
query does under each setting and mode, and the choice follows its stated rule."""
import cv2
import numpy as np
import pytest

from sasse._core.landmarks import LandmarkQueryOptions
from sasse.landmarks.acceptance import FrameOutcomes, choose_acceptance, frame_outcomes, simulate
from sasse.landmarks.budget import CANDIDATE_MODES
from sasse.pose import matrix_to_pose, rotation_error_deg, translation_error

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def wall(wall_localizer):
    return wall_localizer(5, 1500, 8.0)


def _pose(R, t):
    """camera-to-world [q, c] of a world-to-camera (R, t)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R.T, -R.T @ t
    return matrix_to_pose(T)


def _queries(P, D, n_frames=36, seed=0):
    """Queries with 6-90 true matches, 0-300 outliers; every fourth labelled with another
    pose (its refined pose is wrong); priors near the truth or 3 m off."""
    rng = np.random.default_rng(seed)
    feats, truth, priors = [], [], []
    for k in range(n_frames):
        R = cv2.Rodrigues(rng.normal(size=3) * 0.05)[0]
        c = np.array([rng.uniform(-3, 3), rng.uniform(-0.5, 0.5), 0.0])
        t = -R @ c
        uv = (P @ R.T + t) @ K.T
        uv = uv[:, :2] / uv[:, 2:]
        inside = np.flatnonzero((uv[:, 0] > 0) & (uv[:, 0] < 640) & (uv[:, 1] > 0) & (uv[:, 1] < 480))
        good = rng.permutation(inside)[:int(rng.choice([6, 14, 22, 35, 60, 90]))]
        n_out = int(rng.choice([0, 20, 80, 300]))
        kp = np.vstack([uv[good] + rng.normal(size=(len(good), 2)) * 0.5,
                        rng.uniform([0, 0], [640, 480], size=(n_out, 2))])
        desc = np.vstack([D[good], D[rng.integers(0, len(D), n_out)]]).astype(np.float32)
        pose = _pose(R, t)
        label = pose.copy()
        if k % 4 == 3:                                   # labelled 1 m away: refined means wrong
            label[4:] += np.array([1.0, 0.0, 0.0])
        prior = label.copy()
        prior[4:] += np.array([3.0, 0.0, 0.0]) if k % 3 == 0 else rng.normal(size=3) * 0.05
        feats.append((kp, desc))
        truth.append(label)
        priors.append(prior)
    return feats, np.array(truth), np.array(priors)


def _brute(data, feats, truth, priors, mode, n, r):
    """Within / refined / wrong counted from the C++ query run under the setting."""
    core = data.core()
    o = LandmarkQueryOptions(image_width=640, image_height=480, min_inliers=n, min_inlier_ratio=r,
                             **CANDIDATE_MODES[mode])
    ok = ok2 = wrong = refined = 0
    errors = []
    for (kp, desc), pose, prior in zip(feats, truth, priors):
        res = core.localize(kp, desc, K, prior, o)
        if not res.refined:
            errors.append(np.inf)
            continue
        assert res.num_inliers >= n and res.inlier_ratio >= r
        refined += 1
        te = translation_error(res.pose[None, 4:], pose[None, 4:])[0]
        re = rotation_error_deg(res.pose[None, :4], pose[None, :4])[0]
        errors.append(te)
        ok += te < 0.05 and re < 5
        ok2 += te < 0.02 and re < 2
        wrong += te > 0.25 or re > 5
    return {"within": ok / len(feats), "within_2cm": ok2 / len(feats), "median_m": float(np.median(errors)), "refined": refined, "wrong": wrong}


@pytest.mark.slow
@pytest.mark.parametrize("mode", list(CANDIDATE_MODES))
def test_the_simulated_acceptance_is_what_the_query_does(wall, mode):
    loc, P, D = wall
    feats, truth, priors = _queries(P, D)
    out = frame_outcomes(loc.landmarks, feats, truth, priors)
    seen = set()
    for n, r in [(12, 0.0), (20, 0.0), (20, 0.2), (40, 0.15), (50, 0.4), (70, 0.0)]:
        got = simulate(out, mode, n, r)
        want = _brute(loc.landmarks, feats, truth, priors, mode, n, r)
        assert {k: got[k] for k in want} == pytest.approx(want), (n, r)
        seen.add((got["refined"], got["wrong"]))
    assert len(seen) >= 3                                # the settings do differ on these frames


def _outcomes(inliers, ratio, ok, wrong):
    a = {"inliers": np.array(inliers), "ratio": np.array(ratio), "ok": np.array(ok), "ok2": np.array(ok),
         "wrong": np.array(wrong),
         "te": np.where(np.array(ok), 0.01, 1.0)}
    return FrameOutcomes(None, a)


def test_the_choice_takes_the_loosest_setting_that_stops_the_wrong_frames():
    # four right frames (30 inliers, ratio 0.5) and one wrong (15 inliers, ratio 0.1):
    # 12 inliers at any ratio below 0.15 admits the wrong one; the setting nearest the
    # header's default that does not is 12 inliers at ratio 0.15.
    out = _outcomes([30, 30, 30, 30, 15], [0.5] * 4 + [0.1], [True] * 4 + [False], [False] * 4 + [True])
    c = choose_acceptance(out, "all")
    assert (c["min_inliers"], c["min_inlier_ratio"], c["wrong"], c["within"], c["met"]) == (12, 0.15, 0, 0.8, True)
    # with no wrong frame the header's default stays
    out = _outcomes([30, 14], [0.5, 0.1], [True, True], [False, False])
    assert (choose_acceptance(out, "all")["min_inliers"], choose_acceptance(out, "all")["within"]) == (12, 1.0)
    # a wrong frame that no setting can stop (70 inliers, ratio 0.9): the fewest wrong, flagged
    out = _outcomes([80, 70], [0.9, 0.9], [True, False], [False, True])
    c = choose_acceptance(out, "all")
    assert not c["met"] and c["wrong"] == 1


def test_min_inlier_ratio_outside_0_1_is_refused(wall):
    loc, P, D = wall
    core = loc.landmarks.core()
    kp, desc = np.zeros((20, 2)), D[:20]
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"min_inlier_ratio must be in \[0, 1\], got"):
            core.localize(kp, desc, K, np.array([1.0, 0, 0, 0, 0, 0, 0]),
                          LandmarkQueryOptions(restrict_to_prior=False, min_inlier_ratio=bad))
