"""Pose-error metrics and result summaries."""
from __future__ import annotations

import numpy as np

from sasse.pose import rotation_error_deg, translation_error

__all__ = ["THRESHOLDS", "pose_errors", "summarize", "confidence_auc", "failure_regions"]

#: (metres, degrees) accuracy thresholds reported as the share of frames within both.
THRESHOLDS = ((0.05, 5.0), (0.25, 2.0), (0.5, 5.0), (5.0, 10.0))


def pose_errors(pred: np.ndarray, truth: np.ndarray):
    """Translation (m) and rotation (deg) errors of poses ``(n, 7)``."""
    pred = np.asarray(pred, float)
    truth = np.asarray(truth, float)
    if pred.shape != truth.shape or pred.ndim != 2 or pred.shape[1] != 7:
        raise ValueError(f"pred and truth must both have shape (n, 7), got {pred.shape} and {truth.shape}")
    return translation_error(pred[:, 4:], truth[:, 4:]), rotation_error_deg(pred[:, :4], truth[:, :4])


def summarize(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Median/mean errors and the share of frames within each of :data:`THRESHOLDS`."""
    t, r = pose_errors(pred, truth)
    out = {"median_t_m": float(np.median(t)), "median_r_deg": float(np.median(r)),
           "mean_t_m": float(np.mean(t)), "mean_r_deg": float(np.mean(r))}
    for tm, rd in THRESHOLDS:
        out[f"within_{tm:g}m_{rd:g}deg"] = float(np.mean((t <= tm) & (r <= rd)))
    return out


def _error_vector(name, a, n=None):
    a = np.asarray(a)
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be a real array, got dtype {a.dtype}")
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        want = "(n,)" if n is None else f"({n},)"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite: entry {int(np.flatnonzero(~np.isfinite(a))[0])} is {a[~np.isfinite(a)][0]}")
    return a


def confidence_auc(confidence, t_err, r_err=None) -> dict:
    """ROC AUC of ``confidence`` for telling frames with an error below the median (the
    positives) from the rest, for translation and, given ``r_err``, rotation.

    All of shape ``(n,)``; 0.5 is chance, 1 a confidence that ranks every better-than-
    median frame above every other (ties count one half).  Returns
    ``{"translation": auc}`` plus ``"rotation"``.  Raises ValueError when all errors
    are equal (one class only).
    """
    from sklearn.metrics import roc_auc_score

    conf = _error_vector("confidence", confidence)
    out = {}
    for key, name, err in (("translation", "t_err", t_err), ("rotation", "r_err", r_err)):
        if err is None:
            continue
        e = _error_vector(name, err, conf.shape[0])
        good = e < np.median(e)
        if good.all() or not good.any():
            raise ValueError(f"{name} has no frame below its median (all {e.size} errors equal?): AUC undefined")
        out[key] = float(roc_auc_score(good, conf))
    return out


def failure_regions(errors: dict, sequences, frames, *, t_fail: float = 1.0, r_fail: float = 30.0,
                    min_frames: int = 5) -> list:
    """Runs of consecutive test frames (within one sequence, in frame order) where EVERY
    method of ``errors`` (``{name: (t_err, r_err)}``, each ``(n,)``) fails: translation
    above ``t_fail`` metres or rotation above ``r_fail`` degrees.  Runs shorter than
    ``min_frames`` are dropped.  Returns ``[{"sequence", "first_frame", "last_frame",
    "frames", "t_range", "r_range"}]`` (error ranges over the methods and frames of the
    run), longest first."""
    if not errors:
        raise ValueError("failure_regions: no methods given")
    seqs, frs = np.asarray(sequences), np.asarray(frames)
    n = len(seqs)
    if frs.shape != (n,):
        raise ValueError(f"frames must have shape ({n},), got {frs.shape}")
    T = np.stack([_error_vector(f"{k} t_err", v[0], n) for k, v in errors.items()])
    R = np.stack([_error_vector(f"{k} r_err", v[1], n) for k, v in errors.items()])
    fail = ((T > t_fail) | (R > r_fail)).all(axis=0)
    out = []
    for s in dict.fromkeys(seqs.tolist()):
        idx = np.flatnonzero(seqs == s)
        idx = idx[np.argsort(frs[idx], kind="stable")]
        run = []
        for i in list(idx) + [None]:
            if i is not None and fail[i] and (not run or frs[i] == frs[run[-1]] + 1):
                run.append(i)
                continue
            if len(run) >= min_frames:
                out.append({"sequence": s, "first_frame": int(frs[run[0]]), "last_frame": int(frs[run[-1]]),
                            "frames": len(run), "t_range": (float(T[:, run].min()), float(T[:, run].max())),
                            "r_range": (float(R[:, run].min()), float(R[:, run].max()))})
            run = [i] if i is not None and fail[i] else []
    return sorted(out, key=lambda r: -r["frames"])
