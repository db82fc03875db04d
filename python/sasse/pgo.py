"""Translation-only pose-graph refinement (paper Sec. "Pose Correction with Pose Graph
Optimization", Eq. ``pgo_translation``), computed by the C++ core (``sasse._core.pgo``).

SASSE's rotations ``R_i`` are kept; the camera centres are refined from visual-odometry
(VO) relative translations ``t_ij`` (expressed in frame ``i``) by the linear least squares

    min_t  sum_e ||t_j - t_i - s R_i t_ij||^2_{W_e}  +  sum_i ||t_i - t^_i||^2_{P_i}

with ``||r||^2_W = r^T W r``.  Weights are per term: a scalar ``w`` (``w I``) or a
symmetric PSD 3x3 information matrix.  ``s = 1`` unless ``estimate_scale=True``
(monocular VO, unknown scale): then one ``s`` per call (per window for
:class:`PoseSmoother`, per edge group with ``scale_groups``) is estimated jointly; the
problem stays linear in ``(t, s)``.

Batch mode (:func:`refine_sequence`, or :func:`refine_translations` with any edges) is one
solve over the whole sequence: the exact minimizer of the cost on the full graph, O(T)
for a chain.  Online mode (:class:`PoseSmoother`, :func:`refine_online`) is causal: each
frame's centre comes from the window of the last ``window`` frames ending at it.

Poses are ``[qw qx qy qz tx ty tz]`` (camera-to-world quaternion, centre in metres).
Every function raises ``ValueError`` on bad input (shapes, NaN/Inf, non-rotations,
negative or non-PSD weights, an unconstrained frame, an unobservable scale).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sasse._core import pgo as _pgo
from sasse.datasets.base import Dataset, DatasetError
from sasse.pose import as_poses, quat_to_rotmat

__all__ = [
    "PoseSmoother",
    "chain_edges",
    "refine_online",
    "refine_poses",
    "refine_sequence",
    "refine_translations",
    "refine_dataset",
    "read_vo",
    "read_relative_poses",
    "PGO_EDGE_WEIGHT",
    "PGO_WINDOW",
]

#: ``refine_translations(R, t_hat, edges, t_rel, prior_weights=None, edge_weights=None, *,
#: estimate_scale=False, solver="auto", scale_groups=None) -> t (T, 3)`` or ``(t, s)``
#: (``(t, s (G,))`` with ``scale_groups`` (E,) int, one scale per group): the C++ solver,
#: called directly (no Python overhead).  ``solver``: ``"auto"`` (chain when every edge
#: joins consecutive frames, dense for T <= 32, else sparse), ``"chain"``
#: (block-tridiagonal Cholesky), ``"dense"`` (Eigen LLT), ``"sparse"`` (SimplicialLDLT).
refine_translations = _pgo.refine_translations

#: ``PoseSmoother(window, *, estimate_scale=False)``: ``push(R, t_hat, t_rel=None,
#: prior_weight=1.0, edge_weight=1.0) -> t (3,)``, ``push_pose(pose, t_rel=None, ...) ->
#: pose (7,)``, ``reset()``, and ``window``, ``size``, ``scale``, ``window_estimate``.
#: ``t_rel`` is the VO translation from the previously pushed frame, in that frame.
PoseSmoother = _pgo.PoseSmoother


def chain_edges(n_frames: int) -> np.ndarray:
    """Edges ``(n_frames - 1, 2)`` ``[[0, 1], [1, 2], ...]`` of consecutive VO links."""
    n = int(n_frames)
    if n < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    k = np.arange(n - 1, dtype=np.int64)
    return np.stack([k, k + 1], axis=1)


def refine_sequence(R, t_hat, t_rel, prior_weights=None, edge_weights=None, *,
                    estimate_scale: bool = False, scale_groups=None):
    """Batch mode for consecutive VO: ``t_rel`` ``(T - 1, 3)``, row ``k`` = ``t_{k,k+1}``
    in frame ``k``.  One solve over the whole sequence (O(T) chain solver; bordered
    sparse with ``scale_groups``, one scale per group of edges, e.g. per segment of a
    drifting monocular VO).  Same returns as :func:`refine_translations`."""
    T = np.shape(R)[0] if np.ndim(R) >= 1 else 0
    return refine_translations(R, t_hat, chain_edges(max(T, 1)), t_rel, prior_weights,
                               edge_weights, estimate_scale=estimate_scale,
                               solver="auto" if scale_groups is not None else "chain",
                               scale_groups=scale_groups)


def refine_poses(poses, edges, t_rel, prior_weights=None, edge_weights=None, *,
                 estimate_scale: bool = False, solver: str = "auto", scale_groups=None):
    """:func:`refine_translations` on SASSE poses ``(T, 7)`` (or ``(T, 4, 4)``): returns
    poses ``(T, 7)`` with the same rotations and refined centres (and ``s`` if
    ``estimate_scale``)."""
    P = as_poses(poses, name="poses")
    R = quat_to_rotmat(P[:, :4])
    res = refine_translations(R, P[:, 4:], edges, t_rel, prior_weights, edge_weights,
                              estimate_scale=estimate_scale, solver=solver,
                              scale_groups=scale_groups)
    t, s = res if estimate_scale else (res, None)
    out = P.copy()
    out[:, 4:] = t
    return (out, s) if estimate_scale else out


def refine_online(R, t_hat, t_rel, window: int = 10, prior_weights=None, edge_weights=None, *,
                  estimate_scale: bool = False):
    """Run a :class:`PoseSmoother` causally over a sequence: ``R`` ``(T, 3, 3)``,
    ``t_hat`` ``(T, 3)``, ``t_rel`` ``(T - 1, 3)`` (row ``k`` = ``t_{k,k+1}`` in frame
    ``k``), weights None, ``(T,)``/``(T - 1,)`` or with ``(3, 3)`` matrices.  Returns the
    per-frame outputs ``(T, 3)`` (and the per-frame scales ``(T,)`` if estimated)."""
    R = np.asarray(R, dtype=np.float64)
    t_hat = np.asarray(t_hat, dtype=np.float64)
    t_rel = np.asarray(t_rel, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"R must have shape (T, 3, 3), got {R.shape}")
    T = R.shape[0]
    if t_hat.shape != (T, 3):
        raise ValueError(f"t_hat must have shape (T, 3) with T = {T}, got {t_hat.shape}")
    if t_rel.shape != (max(T - 1, 0), 3):
        raise ValueError(f"t_rel must have shape (T - 1, 3) = ({max(T - 1, 0)}, 3), "
                         f"got {t_rel.shape}")
    pw = np.ones(T) if prior_weights is None else np.asarray(prior_weights, dtype=np.float64)
    ew = np.ones(max(T - 1, 0)) if edge_weights is None else np.asarray(edge_weights,
                                                                         dtype=np.float64)
    if pw.shape[:1] != (T,):
        raise ValueError(f"prior_weights must have T = {T} rows, got shape {pw.shape}")
    if ew.shape[:1] != (max(T - 1, 0),):
        raise ValueError(f"edge_weights must have T - 1 = {max(T - 1, 0)} rows, "
                         f"got shape {ew.shape}")
    sm = PoseSmoother(window, estimate_scale=estimate_scale)
    out = np.empty((T, 3))
    scales = np.empty(T)
    for k in range(T):
        if k == 0:
            out[k] = sm.push(R[k], t_hat[k], None, pw[k])
        else:
            out[k] = sm.push(R[k], t_hat[k], t_rel[k - 1], pw[k], ew[k - 1])
        scales[k] = sm.scale
    return (out, scales) if estimate_scale else out


# --- visual odometry files and the per-sequence refinement of ``sasse eval --pgo`` -------

#: Relative weight of a VO edge against an absolute prior in the PGO (VO noise of the
#: demo scene is 5 mm a frame against decimetres for one-image predictions).
PGO_EDGE_WEIGHT = 100.0
PGO_WINDOW = 10


def _pose_lines(f: Path, layout: str):
    """``(sequence or None, frame, 7-vector)`` of each line ``[sequence] frame qw qx qy qz
    tx ty tz`` of ``f`` (``#`` comments and blank lines skipped); ``layout`` is the
    expected line, named in the errors."""
    n_fields = len(layout.split())
    for i, line in enumerate(f.read_text().splitlines(), 1):
        if line.startswith("#") or not line.strip():
            continue
        vals = line.split()
        if len(vals) != n_fields:
            raise DatasetError(f"{f}:{i}: expected '{layout}', found {line!r}")
        try:
            yield (vals[0] if n_fields == 9 else None), int(vals[-8]), np.array([float(v) for v in vals[-7:]])
        except ValueError:
            raise DatasetError(f"{f}:{i}: not a number in {line!r}") from None


def read_vo(seq_dir: Path, n_frames: int) -> np.ndarray:
    """``vo.txt`` of a sequence (lines ``frame qw qx qy qz tx ty tz``) as ``(n_frames, 7)``."""
    f = Path(seq_dir, "vo.txt")
    if not f.is_file():
        raise DatasetError(f"{f}: no visual-odometry file for --pgo")
    out = np.full((n_frames, 7), np.nan)
    for _, j, pose in _pose_lines(f, "frame qw qx qy qz tx ty tz"):
        if 0 <= j < n_frames:
            out[j] = pose
    return out


def read_relative_poses(path) -> dict:
    """A relative-pose file for ``sasse eval --pgo --relative-poses FILE``: lines
    ``sequence frame qw qx qy qz tx ty tz`` (``#`` comments), the pose of ``frame`` in
    the previous frame of its sequence, as ``vo.txt`` but with the sequence name first.
    Returns ``{sequence: {frame: 7-vector}}``."""
    f = Path(path)
    if not f.is_file():
        raise DatasetError(f"{f}: no such relative-pose file")
    out: dict = {}
    for seq, j, pose in _pose_lines(f, "sequence frame qw qx qy qz tx ty tz"):
        out.setdefault(seq, {})[j] = pose
    return out


def refine_dataset(ds: Dataset, P: np.ndarray, relative_poses=None) -> np.ndarray:
    """Causal sliding-window PGO (window 10) of predictions ``P`` per sequence of ``ds``,
    with the VO of ``relative_poses`` (a file, see :func:`read_relative_poses`) or else
    of each sequence folder's ``vo.txt``."""
    rel = read_relative_poses(relative_poses) if relative_poses is not None else None
    out = P.copy()
    for seq in map(str, np.unique(ds.sequences)):
        idx = np.flatnonzero(ds.sequences == seq)
        idx = idx[np.argsort(ds.frames[idx])]
        if rel is None:
            vo = read_vo(Path(ds.image_paths[idx[0]]).parent, int(ds.frames[idx].max()) + 1)[ds.frames[idx]]
        else:
            if seq not in rel:
                raise DatasetError(f"{relative_poses}: no relative poses for sequence {seq!r}")
            vo = np.array([rel[seq].get(int(f), np.full(7, np.nan)) for f in ds.frames[idx]])
        if np.isnan(vo[1:, 4:]).any():
            missing = int(ds.frames[idx][1:][np.isnan(vo[1:, 4]).argmax()])
            raise DatasetError(f"{relative_poses or Path(ds.image_paths[idx[0]]).parent / 'vo.txt'}: "
                               f"no relative pose for frame {missing} of sequence {seq!r}")
        R = quat_to_rotmat(P[idx, :4])
        w = np.full(len(idx) - 1, PGO_EDGE_WEIGHT)
        out[idx, 4:] = refine_online(R, P[idx, 4:], vo[1:, 4:], window=PGO_WINDOW, edge_weights=w)
    return out
