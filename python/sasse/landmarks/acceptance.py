"""When a refined pose is trusted: the acceptance rule of a landmark query, chosen on
validation frames by :func:`sasse.landmarks.budget.select_map`.

A query refines when RANSAC finds at least ``min_inliers`` inliers making at least
``min_inlier_ratio`` of its matches (``LandmarkQueryOptions``); otherwise it returns the
SASSE prior, flagged (``refined`` False), and in the mode "prior then all" a restricted
query that is not accepted is matched again against every landmark.  The header's
defaults (12 inliers, any ratio) accept chance consensus in a scene whose textures
repeat: the built-in hall reuses each texture on two or three surfaces, and a prior off
by metres restricts the matching to the wrong copy.

:func:`choose_acceptance` scores every setting of :data:`ACCEPTANCE_GRID` from two
localizations per validation frame (the prior's visible landmarks alone, and every
landmark): a mode's outcome under any setting follows from them without localizing
again, since RANSAC is seeded per query.  The rule: among the settings whose refined
validation frames are at most :data:`MAX_WRONG_SHARE` more than 25 cm or 5 deg off, the
best share within 5 cm / 5 deg; ties go to the setting nearest the header's defaults
(fewest inliers, then the lowest ratio), so a stricter rule is taken only where
validation shows it pays.  With no setting under the cap, the one with the fewest wrong
frames (ties: the best share).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

__all__ = ["OUTCOME_KEYS", "ACCEPTANCE_GRID", "MAX_WRONG_SHARE", "WRONG_M", "WRONG_DEG", "FrameOutcomes", "localize_frames", "refined_errors", "matching_outcomes", "frame_outcomes",
           "simulate", "choose_acceptance"]

#: (min_inliers, min_inlier_ratio) settings tried, the header's default first.
ACCEPTANCE_GRID = tuple((n, r) for n in (12, 16, 20, 25, 30, 40, 50, 70) for r in (0.0, 0.1, 0.15, 0.2, 0.3, 0.4))
#: The arrays of one matching's outcomes, one entry per frame.
OUTCOME_KEYS = ("inliers", "ratio", "ok", "ok2", "wrong", "te")
#: Largest share of the refined validation frames allowed to be wrong.
MAX_WRONG_SHARE = 0.01
#: A refined pose farther than this from the truth is wrong (the issue's "confident wrong").
WRONG_M, WRONG_DEG = 0.25, 5.0


@dataclass
class FrameOutcomes:
    """Per validation frame and per matching (``restricted``: the prior's visible
    landmarks; ``all``: every landmark), arrays of RANSAC's inliers, inlier ratio, and
    whether the pose it found is within 5 cm / 5 deg (``ok``), within 2 cm / 2 deg
    (``ok2``) or wrong (``wrong``).  A query that found no pose has 0 inliers.
    ``restricted`` is None without a prior."""
    restricted: dict | None
    all: dict | None


def localize_frames(data, feats, priors, opts, n_jobs=1) -> list:
    """``LandmarkResult`` of each frame's features ``(keypoints, descriptors)`` against a
    map (``LandmarkMapData``) from its prior, in ``n_jobs`` threads (the C++ query
    releases the GIL and is seeded per query: the same result in any thread)."""
    core, K = data.core(), data.K

    def query(k):
        (kp, desc), prior = feats[k], priors[k]
        return core.localize(kp, desc, K, np.asarray(prior, float), opts)

    n = len(feats)
    if n_jobs > 1 and n > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(int(n_jobs), n)) as ex:
            return list(ex.map(query, range(n)))
    return [query(k) for k in range(n)]


def refined_errors(results, truth) -> tuple:
    """(translation errors (n,) in metres, rotation errors (n,) in degrees) of
    ``LandmarkResult``s against the true poses ``truth`` (n, 7); infinite where the query
    was not refined."""
    from sasse.pose import rotation_error_deg, translation_error

    truth = np.asarray(truth, float)
    te, re = np.full(len(results), np.inf), np.full(len(results), np.inf)
    k = np.array([i for i, r in enumerate(results) if r.refined], int)
    if len(k):
        P = np.array([results[i].pose for i in k], float)
        te[k] = translation_error(P[:, 4:], truth[k, 4:])
        re[k] = rotation_error_deg(P[:, :4], truth[k, :4])
    return te, re


def _one(data, feats, priors, truth, opts, n_jobs=1) -> dict:
    results = localize_frames(data, feats, priors, opts, n_jobs)
    te, re = refined_errors(results, truth)
    refined = np.isfinite(te)
    return {"inliers": np.array([r.num_inliers if r.refined else 0 for r in results], int),
            "ratio": np.array([r.inlier_ratio if r.refined else 0.0 for r in results], float),
            "ok": (te < 0.05) & (re < 5.0), "ok2": (te < 0.02) & (re < 2.0),
            "wrong": refined & ((te > WRONG_M) | (re > WRONG_DEG)), "te": te}


def matching_outcomes(data, feats, truth, priors=None, *, base_options=None, n_jobs=1) -> dict:
    """One localization per frame of a map (``LandmarkMapData``) at the loosest
    acceptance (4 inliers, any ratio), so that every stricter setting can be read off:
    restricted to the landmarks visible from ``priors``, or with None every landmark; in
    ``n_jobs`` threads.  The arrays of :class:`FrameOutcomes` (:data:`OUTCOME_KEYS`)."""
    from sasse._core.landmarks import LandmarkQueryOptions

    size = (int(data.intrinsics["width"]), int(data.intrinsics["height"]))
    opts = LandmarkQueryOptions() if base_options is None else copy.deepcopy(base_options)
    opts.image_width, opts.image_height = size
    opts.min_inliers, opts.min_inlier_ratio, opts.retry_all = 4, 0.0, False
    opts.restrict_to_prior = priors is not None
    truth = np.asarray(truth, float)
    return _one(data, feats, truth if priors is None else priors, truth, opts, n_jobs)


def frame_outcomes(data, feats, truth, priors=None, *, base_options=None) -> FrameOutcomes:
    """Both localizations per frame that :func:`choose_acceptance` needs
    (:func:`matching_outcomes`); ``priors`` None: no restricted run."""
    every = matching_outcomes(data, feats, truth, None, base_options=base_options)
    restricted = None if priors is None else matching_outcomes(data, feats, truth, priors,
                                                               base_options=base_options)
    return FrameOutcomes(restricted, every)


def simulate(outcomes: FrameOutcomes, mode: str, min_inliers: int, min_inlier_ratio: float) -> dict:
    """Shares within 5 cm / 5 deg and 2 cm / 2 deg, median translation error (infinite
    for a frame not refined), frames refined and frames wrong of ``mode`` (a key of
    :data:`sasse.landmarks.budget.CANDIDATE_MODES`) under one acceptance setting."""
    def accepted(o):
        return (o["inliers"] >= min_inliers) & (o["ratio"] >= min_inlier_ratio - 1e-12)

    if mode == "all":
        a = accepted(outcomes.all)
        ok, ok2, wrong = a & outcomes.all["ok"], a & outcomes.all["ok2"], a & outcomes.all["wrong"]
        te = np.where(a, outcomes.all["te"], np.inf)
    else:
        if outcomes.restricted is None:
            raise ValueError(f"mode {mode!r} needs the restricted outcomes (a prior)")
        ar = accepted(outcomes.restricted)
        ok, wrong, a = ar & outcomes.restricted["ok"], ar & outcomes.restricted["wrong"], ar.copy()
        ok2 = ar & outcomes.restricted["ok2"]
        te = np.where(ar, outcomes.restricted["te"], np.inf)
        if mode == "prior then all":
            aa = ~ar & accepted(outcomes.all)
            ok |= aa & outcomes.all["ok"]
            ok2 |= aa & outcomes.all["ok2"]
            wrong |= aa & outcomes.all["wrong"]
            te = np.where(aa, outcomes.all["te"], te)
            a |= aa
    n = len(a)
    return {"within": float(ok.sum() / max(1, n)), "within_2cm": float(ok2.sum() / max(1, n)),
            "median_m": float(np.median(te)) if n else float("inf"),
            "refined": int(a.sum()), "wrong": int(wrong.sum()),
            "wrong_share": float(wrong.sum() / max(1, a.sum()))}


def choose_acceptance(outcomes: FrameOutcomes, mode: str, grid=ACCEPTANCE_GRID,
                      max_wrong_share: float = MAX_WRONG_SHARE) -> dict:
    """The acceptance of ``mode`` chosen on the validation outcomes (module doc).
    Returns ``min_inliers``, ``min_inlier_ratio``, the validation ``within``,
    ``refined``, ``wrong``, ``wrong_share``, ``met`` (under the cap) and ``rows`` (every
    setting's scores)."""
    rows = [{"min_inliers": int(n), "min_inlier_ratio": float(r), **simulate(outcomes, mode, n, r)} for n, r in grid]
    under = [r for r in rows if r["wrong_share"] <= max_wrong_share + 1e-12]
    if under:
        best = max(r["within"] for r in under)
        pick = min((r for r in under if r["within"] >= best - 1e-12),
                   key=lambda r: (r["min_inliers"], r["min_inlier_ratio"]))
    else:
        pick = min(rows, key=lambda r: (r["wrong_share"], -r["within"], r["min_inliers"], r["min_inlier_ratio"]))
    return {**pick, "met": bool(under), "rows": rows}
