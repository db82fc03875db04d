"""PNG figures of the demo, ``sasse eval`` and the experiments (matplotlib, no screen).

Figures are built with matplotlib's object API (``matplotlib.figure.Figure``), never
``pyplot``: no global state, no GUI backend, safe in worker processes and tests.  Every
function writes one PNG to ``path`` and returns the path.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["error_cdf", "error_cdf_figure", "landmarks_topdown", "landmarks_topdown_figure", "trajectory_topdown",
           "errors_along_sequence", "lines", "sweep", "frontier", "scaling", "boxes", "topdown_axes",
           "write_figures", "CDF_MIN_M", "CDF_MIN_DEG", "distinct_colors", "merge_identical"]

_DPI = 110


def _figure(w=6.4, h=4.2):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=_DPI, layout="constrained")


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def _check_series(series: dict, what: str):
    if not series:
        raise ValueError(f"{what}: nothing to plot (no series given)")
    out = {}
    for name, v in series.items():
        a = np.asarray(v, float).ravel()
        if a.size == 0:
            raise ValueError(f"{what}: series {name!r} is empty")
        out[name] = a
    return out


def _top_axis(ax, top_axis, fontsize=7, rotation=0):
    """A second x-axis on top of ``ax``: ``(ticks_x, tick_labels, label)``."""
    ticks, tick_labels, label = top_axis
    axt = ax.twiny()
    axt.set_xscale(ax.get_xscale())
    axt.set_xlim(ax.get_xlim())
    axt.set_xticks(np.asarray(ticks, float))
    axt.set_xticklabels(tick_labels, fontsize=fontsize, rotation=rotation)
    axt.set_xlabel(label)
    return axt


def error_cdf_figure(errors: dict, xlabel: str = "translation error (m)", xmax: float | None = None,
                     title: str | None = None, *, log: bool = False, xmin: float | None = None):
    """The :func:`error_cdf` figure (a ``matplotlib.figure.Figure``, not saved): one step
    line per group of :func:`merge_identical` methods, x the sorted errors, y ``i / n``
    (``i`` = 1..n) after a first point at ``(x0, 0)``, ``x0`` 0 or with ``log`` the left
    end ``xmin`` (default 1e-3) of the log axis, where errors below it are drawn."""
    errors = _check_series(errors, "error_cdf")
    if log:
        xmin = 1e-3 if xmin is None else float(xmin)
        if not xmin > 0:
            raise ValueError(f"error_cdf: a log axis needs xmin > 0, got {xmin!r}")
    groups = merge_identical(errors)
    labels = [_merged_label(names) for names, _ in groups]
    fig = _figure(8.6, max(4.2, 0.6 + 0.13 * sum(lb.count("\n") + 1 for lb in labels)))
    ax = fig.add_subplot()
    top = xmax if xmax is not None else max(np.percentile(e[np.isfinite(e)], 95) for e in errors.values())
    colors = distinct_colors(len(groups))
    x0 = xmin if log else 0.0
    for i, ((names, e), label) in enumerate(zip(groups, labels)):
        s = np.sort(np.maximum(e, x0) if log else e)
        ax.step(np.r_[x0, s], np.r_[0.0, np.arange(1, s.size + 1) / s.size], where="post",
                label=label, color=colors[i], lw=1.2, ls="-" if i < 10 else "--")
    if log:
        ax.set_xscale("log")
        ax.set_xlim(xmin, max(top, 10 * xmin))
    else:
        ax.set_xlim(0, top)
    ax.set_ylim(0, 1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("share of frames")
    ax.grid(alpha=0.3, which="both" if log else "major")
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    if title:
        ax.set_title(title)
    return fig


def error_cdf(errors: dict, path, xlabel: str = "translation error (m)", xmax: float | None = None,
              title: str | None = None, *, log: bool = False, xmin: float | None = None) -> Path:
    """Cumulative share of frames below each error, one line per method.  Methods with
    identical errors (e.g. a PGO row's rotations, which PGO keeps) are drawn once,
    labelled with every name joined by " = "; the legend sits outside the axes.  ``log``:
    a log x axis from ``xmin`` (default 1e-3: a millimetre in metres) to ``xmax``, so
    millimetre and metre errors show on one figure (:func:`error_cdf_figure`)."""
    return _save(error_cdf_figure(errors, xlabel, xmax, title, log=log, xmin=xmin), path)


def _merged_label(names) -> str:
    """The legend entry of methods drawn as one curve: ``"a = b"``, one name a line when
    that is long (a legend wider than the figure collapses constrained layout)."""
    label = " = ".join(names)
    return label if len(label) <= 60 else " =\n".join(names)


def merge_identical(series: dict) -> list:
    """``[(names, values)]``: the series of ``series`` grouped by equal values, in first
    appearance order (what one drawn curve stands for)."""
    groups = []
    for name, v in series.items():
        for names, w in groups:
            if w.shape == v.shape and np.array_equal(w, v):
                names.append(name)
                break
        else:
            groups.append(([name], v))
    return groups


def topdown_axes(centres: np.ndarray) -> tuple[int, int]:
    """The two world axes of largest spread of the camera centres: a top-down view
    whatever the dataset's up axis (7-Scenes' is -y, many captures' +z)."""
    c = np.asarray(centres, float)
    if c.ndim != 2 or c.shape[1] != 3 or len(c) == 0:
        raise ValueError(f"centres must have shape (n, 3), got {c.shape}")
    a, b = sorted(np.argsort(c.std(0))[::-1][:2])
    return int(a), int(b)


def trajectory_topdown(truth: np.ndarray, preds: dict, path, sequences=None, title: str | None = None) -> Path:
    """Camera centres seen from above: ground truth as lines (per sequence) with a start
    (circle) and an end (square) marker, each method's predictions as dots joined to
    their true centre by a thin line (the error of each frame)."""
    truth = np.asarray(truth, float)
    if truth.ndim != 2 or truth.shape[1] not in (3, 7):
        raise ValueError(f"truth must have shape (n, 7) or (n, 3), got {truth.shape}")
    T = truth[:, -3:]
    seqs = np.zeros(len(T), int) if sequences is None else np.asarray(sequences)
    if len(seqs) != len(T):
        raise ValueError(f"sequences has {len(seqs)} entries but truth has {len(T)} rows")
    a, b = topdown_axes(T)
    fig = _figure(6.4, 5.6)
    ax = fig.add_subplot()
    from matplotlib.collections import LineCollection

    for i, s in enumerate(np.unique(seqs)):
        m = seqs == s
        ax.plot(T[m, a], T[m, b], "-", color="k", lw=1.2, label="ground truth" if i == 0 else None)
        ax.plot(T[m, a][:1], T[m, b][:1], "o", color="k", ms=6, mfc="none", label="start" if i == 0 else None)
        ax.plot(T[m, a][-1:], T[m, b][-1:], "s", color="k", ms=6, mfc="none", label="end" if i == 0 else None)
    colors = distinct_colors(len(preds))
    for j, (name, P) in enumerate(preds.items()):
        P = np.asarray(P, float)
        if P.shape[0] != len(T) or P.shape[1] not in (3, 7):
            raise ValueError(f"predictions {name!r} have shape {P.shape}; expected ({len(T)}, 7)")
        seg = np.stack([T[:, [a, b]], P[:, [-3 + a, -3 + b]]], axis=1)      # (n, 2, 2)
        ax.add_collection(LineCollection(seg, colors=[colors[j]], linewidths=0.4, alpha=0.35))
        ax.plot(P[:, -3 + a], P[:, -3 + b], ".", ms=2.5, alpha=0.7, color=colors[j], label=name)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{'xyz'[a]} (m)")
    ax.set_ylabel(f"{'xyz'[b]} (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, markerscale=2, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def landmarks_topdown_figure(positions, truth, poses, refined, sequences=None, title: str | None = None):
    """The :func:`landmarks_topdown` figure (not saved); its artists carry ``gid``
    ``"landmarks"``, ``"refined"`` and ``"fell back"`` (scatters) and ``"truth"`` (lines)."""
    P = np.asarray(positions, float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise ValueError(f"landmark positions must have shape (N, 3) with N >= 1, got {P.shape}")
    truth = np.asarray(truth, float)
    if truth.ndim != 2 or truth.shape[1] not in (3, 7):
        raise ValueError(f"truth must have shape (n, 7) or (n, 3), got {truth.shape}")
    T = truth[:, -3:]
    Q = np.asarray(poses, float)
    if Q.ndim != 2 or Q.shape[0] != len(T) or Q.shape[1] not in (3, 7):
        raise ValueError(f"poses must have shape ({len(T)}, 7), one per truth row, got {Q.shape}")
    ok = np.asarray(refined)
    if ok.shape != (len(T),) or ok.dtype.kind not in "bui":
        raise ValueError(f"refined must be a boolean array of shape ({len(T)},), got {ok.dtype} {ok.shape}")
    ok = ok.astype(bool)
    seqs = np.zeros(len(T), int) if sequences is None else np.asarray(sequences)
    if len(seqs) != len(T):
        raise ValueError(f"sequences has {len(seqs)} entries but truth has {len(T)} rows")
    a, b = topdown_axes(P)           # the map's floor plan: a short test trajectory may not span it
    fig = _figure(6.4, 6.4)
    ax = fig.add_subplot()
    ax.scatter(P[:, a], P[:, b], s=1.5, c="0.55", alpha=0.6, linewidths=0, rasterized=True,
               label=f"landmarks ({len(P):,})", gid="landmarks")
    for i, s in enumerate(np.unique(seqs)):
        m = seqs == s
        ax.plot(T[m, a], T[m, b], "-", color="k", lw=1.0, gid="truth",
                label="test trajectory (truth)" if i == 0 else None)
    Qc = Q[:, -3:]
    ax.scatter(Qc[ok, a], Qc[ok, b], s=6, color="tab:blue", linewidths=0, gid="refined",
               label=f"refined poses ({int(ok.sum())})")
    ax.scatter(T[~ok, a], T[~ok, b], s=22, marker="x", color="tab:red", linewidths=1.0, gid="fell back",
               label=f"fell back to SASSE ({int((~ok).sum())}), at the true centre")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"{'xyz'[a]} (m)")
    ax.set_ylabel(f"{'xyz'[b]} (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, markerscale=1.5, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2)
    if title:
        ax.set_title(title)
    return fig


def landmarks_topdown(positions, truth, poses, refined, path, sequences=None, title: str | None = None) -> Path:
    """The landmark map seen from above (the two axes of :func:`topdown_axes` of the
    landmarks, the floor plan of a scene wider than it is high): every landmark ``positions (N, 3)`` a small grey point, the test
    trajectory ``truth (n, 7)`` as lines per sequence, the refined poses of ``poses
    (n, 7)`` where ``refined (n,)`` is True as dots, and a cross at the true centre of
    every frame whose refinement fell back to the SASSE prior."""
    return _save(landmarks_topdown_figure(positions, truth, poses, refined, sequences, title), path)


def errors_along_sequence(t_err: dict, r_err: dict, path, boundaries=(), title: str | None = None) -> Path:
    """Translation and rotation errors frame by frame (test frames in sequence order);
    ``boundaries`` are the frame indices where a new sequence starts."""
    t_err = _check_series(t_err, "errors_along_sequence")
    r_err = _check_series(r_err, "errors_along_sequence")
    fig = _figure(10.0, 5.0)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    colors = {n: c for n, c in zip(dict.fromkeys([*t_err, *r_err]), distinct_colors(len({*t_err, *r_err})))}
    for ax, series in ((ax1, t_err), (ax2, r_err)):
        for names, e in merge_identical(series):
            ax.plot(e, lw=0.8, color=colors[names[0]], label=" = ".join(names))
    for ax in (ax1, ax2):
        for x in boundaries:
            ax.axvline(x, color="0.6", lw=0.6, ls="--")
        ax.grid(alpha=0.3)
        ax.set_yscale("log")
    ax1.set_ylabel("translation error (m)")
    ax2.set_ylabel("rotation error (°)")
    ax2.set_xlabel("test frame (sequence order)")
    ax1.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax2.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    if title:
        ax1.set_title(title)
    return _save(fig, path)


def lines(x, ys: dict, path, xlabel: str, ylabel: str, *, y2: dict | None = None, y2label: str | None = None,
          top_axis: tuple | None = None, logx: bool = False, logy: bool = False, title: str | None = None) -> Path:
    """Lines of ``ys`` against ``x`` (and ``y2`` on a right axis).

    ``top_axis = (ticks_x, tick_labels, label)`` adds a second x-axis on top, e.g. the
    storage in bytes that each r of an embedding-size sweep costs.
    """
    x = np.asarray(x, float)
    ys = _check_series(ys, "lines")
    fig = _figure()
    ax = fig.add_subplot()
    for name, y in ys.items():
        if y.size != x.size:
            raise ValueError(f"lines: series {name!r} has {y.size} points but x has {x.size}")
        ax.plot(x, y, "o-", ms=3, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    handles, labels = ax.get_legend_handles_labels()
    if y2:
        axr = ax.twinx()
        for i, (name, y) in enumerate(_check_series(y2, "lines").items()):
            axr.plot(x, y, "s--", ms=3, color=f"C{len(ys) + i}", label=name)
        axr.set_ylabel(y2label or "")
        h2, l2 = axr.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    if top_axis is not None:
        _top_axis(ax, top_axis)
    ax.grid(alpha=0.3)
    ax.legend(handles, labels, fontsize=7)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def distinct_colors(n: int) -> list:
    """``n`` colours, none used twice: tab10, then tab20, then evenly spaced hues."""
    from matplotlib import colormaps

    if n <= 10:
        return [colormaps["tab10"](i) for i in range(n)]
    if n <= 20:
        return [colormaps["tab20"](i) for i in range(n)]
    return [colormaps["hsv"](i / n) for i in range(n)]


def frontier(points: dict, path, ylabel: str = "median translation error (m)",
             xlabel: str = "storage (bytes)", title: str | None = None, spread: dict | None = None,
             logy: bool = False, peers=()) -> Path:
    """Accuracy against storage: ``points[name] = (storage_bytes, error)`` arrays, one
    marker line per method, log storage axis.  ``spread[name] = (lo, hi)`` arrays add
    vertical bars (e.g. min and max over seeds).  Names in ``peers`` are drawn as a
    second marker family (hollow markers, dashed lines) so SASSE and its peers stay
    apart; no colour is used twice.  The legend sits outside the axes."""
    if not points:
        raise ValueError("frontier: nothing to plot (no methods given)")
    peers = set(peers)
    fig = _figure(9.0, 4.8)
    ax = fig.add_subplot()
    colors = distinct_colors(len(points))
    n_own = n_peer = 0
    for i, (name, (s, e)) in enumerate(points.items()):
        s, e = np.asarray(s, float).ravel(), np.asarray(e, float).ravel()
        if s.size != e.size or s.size == 0:
            raise ValueError(f"frontier: {name!r} has {s.size} storage values and {e.size} errors")
        o = np.argsort(s)
        color = colors[i]
        if name in peers:
            marker, line, face = "s^Dv<>ph*X"[n_peer % 10], "--", "none"
            n_peer += 1
        else:
            marker, line, face = "o.P*hHd8"[n_own % 8], "-", color
            n_own += 1
        ax.plot(s[o], e[o], marker + (line if s.size > 1 else ""), ms=5, color=color, mfc=face, label=name)
        if spread and name in spread:
            lo, hi = (np.asarray(v, float).ravel() for v in spread[name])
            if lo.size != s.size or hi.size != s.size:
                raise ValueError(f"frontier: spread of {name!r} has {lo.size}/{hi.size} values for {s.size} points")
            ax.vlines(s, lo, hi, color=color, lw=0.8, alpha=0.6)
    ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def sweep(x, t: dict, r: dict, path, xlabel: str, *, top_axis: tuple | None = None,
          t_spread: dict | None = None, r_spread: dict | None = None, t_refs: dict | None = None,
          r_refs: dict | None = None, logx: bool = False, title: str | None = None) -> Path:
    """Two panels, translation and rotation error against a parameter ``x`` (the paper's
    Fig. trans_rot_vs_r): ``t[name]``/``r[name]`` lines, ``*_spread[name] = (lo, hi)``
    shaded bands, ``*_refs[name] = value`` dashed horizontal lines (peers), and
    ``top_axis = (ticks_x, tick_labels, label)`` a second x-axis on top of both panels
    (storage in bytes)."""
    x = np.asarray(x, float)
    t = _check_series(t, "sweep")
    r = _check_series(r, "sweep")
    fig = _figure(10.0, 4.4)
    axes = fig.subplots(1, 2)
    for ax, ys, spread, refs, ylabel in ((axes[0], t, t_spread, t_refs, "median translation error (m)"),
                                         (axes[1], r, r_spread, r_refs, "median rotation error (°)")):
        for i, (name, y) in enumerate(ys.items()):
            if y.size != x.size:
                raise ValueError(f"sweep: series {name!r} has {y.size} points but x has {x.size}")
            ax.plot(x, y, "o-", ms=3, color=f"C{i}", label=name)
            if spread and name in spread:
                lo, hi = (np.asarray(v, float).ravel() for v in spread[name])
                ax.fill_between(x, lo, hi, color=f"C{i}", alpha=0.2, lw=0)
        for j, (name, v) in enumerate((refs or {}).items()):
            ax.axhline(float(v), ls="--", lw=0.9, color=f"C{len(ys) + j}", label=name)
        if logx:
            ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        if top_axis is not None:
            _top_axis(ax, top_axis, fontsize=6, rotation=30)
    axes[0].legend(fontsize=6)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def scaling(n, storage: dict, path, fits: dict | None = None, title: str | None = None,
            ylabel: str = "smallest storage reaching the target (bytes)") -> Path:
    """Storage against database size, log-log: ``storage[name]`` one value per ``n``
    (NaN where the method never reached the target: not drawn), ``fits[name]`` a callable
    ``S(n)`` drawn as a dashed curve over the measured range."""
    n = np.asarray(n, float).ravel()
    storage = _check_series(storage, "scaling")
    fig = _figure(7.0, 4.6)
    ax = fig.add_subplot()
    grid = np.geomspace(n.min(), n.max(), 100) if n.min() > 0 else n
    for i, (name, S) in enumerate(storage.items()):
        if S.size != n.size:
            raise ValueError(f"scaling: series {name!r} has {S.size} values but n has {n.size}")
        ok = np.isfinite(S)
        ax.plot(n[ok], S[ok], "o-", ms=4, color=f"C{i}", label=name if ok.any() else f"{name} (never reached)")
        if fits and name in fits:
            ax.plot(grid, fits[name](grid), "--", lw=0.9, color=f"C{i}")
    ax.set_xscale("log")
    if any(np.isfinite(S).any() for S in storage.values()):
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no method reached the target at any n", transform=ax.transAxes, ha="center")
    ax.set_xlabel("training images n")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def boxes(samples: dict, path, ylabel: str, logy: bool = True, title: str | None = None) -> Path:
    """One box per entry (e.g. per-frame query times), medians marked."""
    samples = _check_series(samples, "boxes")
    fig = _figure(max(6.4, 0.9 * len(samples) + 2), 4.4)
    ax = fig.add_subplot()
    ax.boxplot(list(samples.values()), showfliers=False)
    ax.set_xticks(np.arange(1, len(samples) + 1))
    ax.set_xticklabels(list(samples.keys()), rotation=30, ha="right", fontsize=7)
    if logy:
        ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, axis="y", which="both")
    if title:
        ax.set_title(title)
    return _save(fig, path)


#: Left ends of the CDFs' log axes in :func:`write_figures`: a millimetre (metres) and
#: a hundredth of a degree; errors below them are drawn at them.
CDF_MIN_M, CDF_MIN_DEG = 1e-3, 1e-2


def _decade_above(v: float, floor: float, cap: float | None = None) -> float:
    """The power of ten at or above ``v``, at least ``floor`` (and at most ``cap``)."""
    top = max(float(floor), 10.0 ** np.ceil(np.log10(max(float(v), 1e-12))))
    return top if cap is None else min(top, cap)


def write_figures(out_dir, truth, preds: dict, sequences, frames, *, focus=None, trajectory_methods=None,
                  along_methods=None, title: str = "", landmarks=None, refined=None,
                  refined_method: str = "sasse + landmarks") -> dict:
    """The comparison figures of ``sasse demo`` and ``sasse eval --plots`` as PNGs in
    ``out_dir``: translation- and rotation-error CDFs of every method in ``preds``
    (``{name: (n, 7)}``) on log axes from :data:`CDF_MIN_M` / :data:`CDF_MIN_DEG`, a
    top-down trajectory (``trajectory_methods``, default the first) and the errors along
    the sequences (``along_methods``, default all).  ``truth (n, 7)``, ``sequences`` and
    ``frames`` (n,) describe the test frames; the CDF axes end at the decade above the
    95th percentile of the ``focus`` methods (default all), at least 1 m and 10 degrees.
    ``landmarks`` (N, 3) with ``refined`` (n,) booleans: also the map seen from above
    with ``preds[refined_method]`` (:func:`landmarks_topdown`).
    Returns ``{"cdf_translation", "cdf_rotation", "trajectory", "errors_along_sequence"
    [, "landmarks_topdown"]: path}``."""
    from sasse.evaluation import pose_errors

    out_dir = Path(out_dir)
    names = list(preds)
    if not names:
        raise ValueError("write_figures: no predictions given")
    truth = np.asarray(truth, float)
    seqs, frs = np.asarray(sequences), np.asarray(frames)
    if len(seqs) != len(truth) or len(frs) != len(truth):
        raise ValueError(f"sequences and frames must have {len(truth)} entries, got {len(seqs)} and {len(frs)}")
    order = np.lexsort((frs, seqs))                    # sequence order, then frame order
    errs = {n: pose_errors(preds[n], truth) for n in names}
    focus = focus or names
    pfx = f"{title}: " if title else ""
    if landmarks is not None and (refined is None or refined_method not in preds):
        raise ValueError(f"write_figures: the landmark view needs refined= and the predictions {refined_method!r}")
    tmax = _decade_above(1.05 * max(np.percentile(errs[n][0], 95) for n in focus), 1.0)
    rmax = _decade_above(1.05 * max(np.percentile(errs[n][1], 95) for n in focus), 10.0, 180.0)
    out = {
        "cdf_translation": error_cdf({n: e[0] for n, e in errs.items()}, out_dir / "cdf_translation.png",
                                     "translation error (m, log)", xmax=tmax, title=f"{pfx}translation error",
                                     log=True, xmin=CDF_MIN_M),
        "cdf_rotation": error_cdf({n: e[1] for n, e in errs.items()}, out_dir / "cdf_rotation.png",
                                  "rotation error (°, log)", xmax=rmax, title=f"{pfx}rotation error",
                                  log=True, xmin=CDF_MIN_DEG),
        "trajectory": trajectory_topdown(truth[order], {n: np.asarray(preds[n])[order]
                                                              for n in (trajectory_methods or names[:1])},
                                               out_dir / "trajectory.png", sequences=seqs[order],
                                               title=f"{pfx}test trajectory from above"),
    }
    along = along_methods or names
    _, starts = np.unique(seqs[order], return_index=True)
    # log axis: exact frames are drawn at 0.1 mm / 0.001 deg
    out["errors_along_sequence"] = errors_along_sequence(
        {n: np.maximum(errs[n][0][order], 1e-4) for n in along},
        {n: np.maximum(errs[n][1][order], 1e-3) for n in along},
        out_dir / "errors_along_sequence.png", boundaries=sorted(starts[starts > 0]),
        title=f"{pfx}errors along the test sequences")
    if landmarks is not None:
        ok = np.asarray(refined)
        if ok.shape != (len(truth),):
            raise ValueError(f"refined must have shape ({len(truth)},), one flag per test frame, got {ok.shape}")
        out["landmarks_topdown"] = landmarks_topdown(
            landmarks, truth[order], np.asarray(preds[refined_method])[order], ok[order],
            out_dir / "landmarks_topdown.png", sequences=seqs[order],
            title=f"{pfx}landmark map from above, test trajectory")
    return out
