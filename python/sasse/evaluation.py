"""Pose-error metrics and result summaries."""
from __future__ import annotations

import numpy as np

from sasse.pose import rotation_error_deg, translation_error

__all__ = ["THRESHOLDS", "pose_errors", "summarize"]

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
