"""The accuracy-latency frontier of the image path: ``sasse experiment latency``.

Every configuration is a local-feature detector/descriptor (SIFT, RootSIFT, ORB, AKAZE,
BRISK: all in OpenCV's main package, no learned weights), its feature cap, its scale
levels (ORB ``nlevels``, the others' ``octaves``), the image downscale before detection
(1, 1/2, 1/4) and the VLAD K, followed by SASSE at :data:`sasse.estimator.RECOMMENDED`
(seed 0).  The grid is a one-factor-at-a-time sweep around each detector plus a few
combinations (:func:`latency_grid`), not the full product.

Held-out discipline.  The training frames are split once more by the one validation
rule (:func:`sasse.selection.validation_split`: whole sequences when there are three
or more, else blocks of each with a gap of frames around them) into *fit* and
*validation* frames; SASSE and the VLAD codebook are fitted on the fit frames.  Frames are subsampled evenly (``n_train`` / ``n_val`` / ``n_test``,
stated in the section).  Rows, the Pareto flags, the preset candidates and the check of
the default are all on the validation split; the test split is evaluated only for the
default descriptor and the presets of :data:`sasse.features.descriptor.PRESETS`, at the
end of the section.

Stage times, per query frame on ONE core (``cv2.setNumThreads(1)``, BLAS limited to one
thread, so all work runs in the calling thread), medians over the validation and test
frames, as the CPU time of that thread (``time.thread_time``: what a query costs on one
core when it has the core; wall time on a shared machine adds the time other processes
hold it, reported as ``wall_ms`` for the query): *decode* (read the file and
decode it to grayscale, ``read_image``), *detect* (downscale and the detector alone),
*describe* (``detectAndCompute`` (AKAZE/BRISK: detect + compute) minus the detector-only
time, plus RootSIFT's normalisation / unpacking the bits), *aggregate* (VLAD encode),
*regress* (``Model.predict`` of one descriptor, float16 weights).  ``total_ms`` (the
query) is the median of the per-frame sums of detect .. regress: a decoded 640 x 480
frame to a pose, what ``bench/test_bench_latency.py::test_image_to_pose`` times and what
the ``fast`` budget applies to; ``with_decode_ms`` adds reading and decoding the file
(PNG here; it depends on the file format, not on the descriptor).  Storage:
:func:`sasse.model_io.storage` (pose model and descriptor codebook).
"""
from __future__ import annotations

import time

import numpy as np

from sasse import model_io
from sasse.experiments.registry import Section, register
from sasse.report import write_csv

__all__ = ["LATENCY_COLUMNS", "STAGES", "latency_grid", "carve_validation", "experiment_latency",
           "FAST_BUDGET_MS", "DEFAULT_CONFIG"]

#: Per-query budget of the ``fast`` preset (ms, one core, 640 x 480).
FAST_BUDGET_MS = 5.0
STAGES = ("decode", "detect", "describe", "aggregate", "regress")
#: Today's default descriptor (``sasse train``): vlad-rootsift, 1000 features, K = 8.
DEFAULT_CONFIG = {"kind": "rootsift", "max_features": 1000, "levels": None, "downscale": 1, "K": 8}

#: Columns of the frontier table: (key, header, format).
LATENCY_COLUMNS = [
    ("config", "config", "{}"), ("kind", "detector", "{}"), ("max_features", "features", "{}"),
    ("levels", "levels", "{}"), ("downscale", "downscale", "1/{}"), ("K", "K", "{}"), ("d", "d", "{}"),
    ("keypoints", "keypoints", "{:.0f}"),
    ("decode_ms", "decode ms", "{:.2f}"), ("detect_ms", "detect ms", "{:.2f}"),
    ("describe_ms", "describe ms", "{:.2f}"), ("aggregate_ms", "aggregate ms", "{:.3f}"),
    ("regress_ms", "regress ms", "{:.3f}"), ("total_ms", "query ms", "{:.2f}"),
    ("with_decode_ms", "+ decode ms", "{:.2f}"), ("wall_ms", "query wall ms", "{:.2f}"),
    ("val_t_m", "val median m", "{:.3f}"), ("val_r_deg", "val median °", "{:.2f}"),
    ("model_bytes", "model bytes", "{:,}"), ("descriptor_bytes", "descriptor bytes", "{:,}"),
    ("pareto", "Pareto", "{}"),
]


def _cfg(kind, max_features=1000, levels=None, downscale=1, K=8):
    return {"kind": kind, "max_features": max_features, "levels": levels, "downscale": downscale, "K": K}


def config_label(c) -> str:
    lv = "" if c["levels"] is None else f" L{c['levels']}"
    ds = "" if c["downscale"] == 1 else f" /{c['downscale']}"
    return f"{c['kind']} f{c['max_features']}{lv}{ds} K{c['K']}"


def preset_config(name: str) -> dict:
    """The grid configuration of a :data:`~sasse.features.descriptor.PRESETS` entry."""
    from sasse.features.descriptor import PRESETS

    p = PRESETS[name]
    kind = p["descriptor"].split("-")[1]
    return _cfg(kind, p.get("max_features", 1000), p.get("orb_levels") if kind == "orb" else p.get("octaves"),
                p.get("downscale", 1), p.get("n_clusters", 8))


def latency_grid(quick: bool) -> list:
    """Configurations: each detector at its defaults (1000 features, OpenCV's levels,
    full resolution, K = 8); one factor at a time around RootSIFT (the default) and ORB
    (the fastest); downscale for AKAZE and BRISK; a few ORB combinations; the presets.
    K stays <= 16 for the binary kinds (d = K D <= 4096: SASSE's d x d statistics).
    quick: three small configurations (tests, a first look)."""
    from sasse.features.descriptor import PRESETS

    if quick:
        grid = [_cfg("rootsift", 250, None, 4, 4), _cfg("orb", 250, 4, 2, 4), _cfg("akaze", 250, None, 4, 4),
                _cfg("brisk", 250, None, 4, 4)]
    else:
        grid = [_cfg(k) for k in ("sift", "rootsift", "orb", "akaze", "brisk")]
        grid += [_cfg("rootsift", 250), _cfg("rootsift", 500), _cfg("rootsift", levels=2),
                 _cfg("rootsift", downscale=2), _cfg("rootsift", downscale=4), _cfg("rootsift", K=4),
                 _cfg("rootsift", K=16)]
        grid += [_cfg("orb", 250, 8), _cfg("orb", 500, 8), _cfg("orb", 1000, 4), _cfg("orb", 1000, 2),
                 _cfg("orb", 1000, 8, 2), _cfg("orb", 1000, 8, 4), _cfg("orb", 1000, 8, 1, 4),
                 _cfg("orb", 1000, 8, 1, 16)]
        grid += [_cfg("akaze", downscale=2), _cfg("brisk", downscale=2)]
        grid += [_cfg("orb", 500, 4, 2, 8), _cfg("orb", 500, 4, 2, 16), _cfg("orb", 300, 4, 2, 8),
                 _cfg("orb", 1000, 4, 2, 8), _cfg("orb", 500, 2, 4, 16), _cfg("rootsift", 500, None, 2, 8),
                 _cfg("orb", 500, 4, 2, 4), _cfg("orb", 300, 4, 2, 4), _cfg("orb", 1000, 4, 2, 4)]
        grid.append(dict(DEFAULT_CONFIG))
    for name in PRESETS:
        grid.append(preset_config(name))
    from sasse.features.local import available_kinds

    have = available_kinds()
    out, seen = [], set()
    for c in grid:
        key = config_label(c)
        if key not in seen and c["kind"] in have:
            seen.add(key)
            out.append(c)
    return out


def _even(idx, n):
    idx = np.asarray(idx)
    if n is None or n >= idx.size:
        return idx
    return idx[np.unique(np.round(np.linspace(0, idx.size - 1, n)).astype(int))]


def carve_validation(dataset, train_idx):
    """``(fit_idx, val_idx)`` of the training frames ``train_idx`` by the one validation
    rule, :func:`sasse.selection.validation_split` of their sequences."""
    from sasse.selection import validation_split

    train_idx = np.asarray(train_idx)
    fit, val, _ = validation_split(train_idx.size, np.asarray(dataset.sequences)[train_idx])
    return train_idx[fit], train_idx[val]


def _local(c):
    from sasse.features.local import LocalFeatures

    kind = c["kind"]
    return LocalFeatures(kind, c["max_features"], c["levels"] if kind == "orb" and c["levels"] else 8,
                         octaves=None if kind == "orb" else c["levels"], downscale=c["downscale"])


def _clock():
    """(wall, CPU time of this thread) in seconds."""
    return time.perf_counter(), time.thread_time()


def _timed(fn, *args):
    """``(fn(*args), (wall s, thread CPU s))``."""
    w0, c0 = _clock()
    out = fn(*args)
    w1, c1 = _clock()
    return out, (w1 - w0, c1 - c0)


def _timed_locals(lf, paths):
    """Local descriptors of each path and per-frame stage times (s), shape (n, 3, 2):
    decode, detect, describe x (wall, thread CPU)."""
    from sasse.features.local import read_image

    out, times = [], []
    for p in paths:
        gray, t_dec = _timed(read_image, p)
        _, t_det = _timed(lambda g: lf.detect(lf.prepare(g)), gray)
        desc, t_all = _timed(lambda g: lf.expand(lf.finish(lf._detect_and_describe(lf.prepare(g)))), gray)
        out.append(desc)
        t_des = tuple(max(0.0, a - d) for a, d in zip(t_all, t_det))
        times.append((t_dec, t_det, t_des))
    return out, np.asarray(times)


def _timed_cached(ctx, lf, paths):
    """:func:`_timed_locals`, kept in ``ctx.cache_dir/latency`` (key: the features'
    parameters and the files' digest), so a second run re-fits without re-timing."""
    import hashlib
    import json
    import os

    from sasse.experiments.context import _files_digest

    if ctx.cache_dir is None:
        return _timed_locals(lf, paths)
    key = hashlib.sha256(json.dumps({"local": lf.params(), "octaves": lf.octaves, "downscale": lf.downscale,
                                     "files": _files_digest(paths), "v": 1}, sort_keys=True).encode())
    f = ctx.cache_dir / "latency" / f"{key.hexdigest()[:24]}.npz"
    if f.is_file():
        with np.load(f, allow_pickle=False) as z:
            n = z["counts"]
            flat = z["desc"]
            return np.split(flat, np.cumsum(n)[:-1]) if len(n) else [], z["times"]
    q, qt = _timed_locals(lf, paths)
    f.parent.mkdir(parents=True, exist_ok=True)
    tmp = f.with_name(f".{f.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, desc=np.concatenate(q) if q else np.zeros((0, lf.dim), np.float32),
             counts=np.array([len(a) for a in q]), times=qt)
    os.replace(tmp, f)
    return q, qt


def _fit_sasse(Xtr, Ptr):
    """SASSE at RECOMMENDED, k halved while a part is too small (tiny scenes)."""
    from sasse.estimator import RECOMMENDED, SASSE

    p = dict(RECOMMENDED)
    while True:
        try:
            return SASSE(random_state=0, **p).fit(Xtr, Ptr)
        except ValueError:              # PartTooSmallError, or too few samples per part for r
            if p["n_clusters"] == 1:
                raise
            p["n_clusters"] = max(1, p["n_clusters"] // 2)


def _pareto(points):
    """Flags of the points no other point beats in both coordinates (lower is better)."""
    pts = np.asarray(points, float)
    flags = []
    for i, p in enumerate(pts):
        dominated = np.any(np.all(pts <= p, axis=1) & np.any(pts < p, axis=1))
        flags.append(bool(np.isfinite(p).all() and not dominated))
    return flags


def score(row, prefix="val") -> float:
    """Geometric mean of the median errors (as ``sasse.experiments.beyond.score``)."""
    return float(np.sqrt(row[f"{prefix}_t_m"] * row[f"{prefix}_r_deg"]))


def frontier_plot(rows, path, budget_ms=FAST_BUDGET_MS, title=None):
    """Validation median errors against the per-query time (log x), one marker per
    detector, the Pareto front of ``sqrt(t r)`` against time drawn, the budget dashed,
    the default and the presets labelled."""
    from sasse.plots import _figure, _save

    from sasse.features.descriptor import PRESETS

    marked = {config_label(DEFAULT_CONFIG): "default"}
    marked.update({config_label(preset_config(n)): n for n in PRESETS})
    fig = _figure(9.0, 3.8)
    axes = fig.subplots(1, 2)
    kinds = list(dict.fromkeys(r["kind"] for r in rows))
    markers = dict(zip(kinds, "osD^v<>"))
    for ax, key, lab in ((axes[0], "val_t_m", "validation median translation error (m)"),
                         (axes[1], "val_r_deg", "validation median rotation error (°)")):
        for k in kinds:
            rs = [r for r in rows if r["kind"] == k]
            ax.scatter([r["total_ms"] for r in rs], [r[key] for r in rs], marker=markers[k], label=k, s=22)
        front = sorted((r for r in rows if r["pareto"] == "yes"), key=lambda r: r["total_ms"])
        ax.plot([r["total_ms"] for r in front], [r[key] for r in front], color="0.4", lw=0.8,
                label="Pareto front (√(t·r))")
        ax.axvline(budget_ms, color="0.5", ls="--", lw=0.8)
        for r in rows:
            if r["config"] in marked:
                ax.annotate(marked[r["config"]], (r["total_ms"], r[key]), fontsize=7, xytext=(4, 4),
                            textcoords="offset points")
        ax.set_xscale("log")
        ax.set_xlabel("ms per query (decoded frame), one core")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)


@register("latency", "Accuracy-latency frontier of the image path",
          "detectors, features, levels, downscale and VLAD K: stage times on one core against errors")
def experiment_latency(ctx, out) -> Section:
    """Frontier of the image path (module docstring); writes ``latency.csv``,
    ``latency_test.csv`` and ``latency.png``."""
    import cv2
    from threadpoolctl import threadpool_limits

    from sasse.evaluation import pose_errors
    from sasse.features.descriptor import PRESETS, ImageDescriptor
    from sasse.features.extract import extract
    from sasse.features.vlad import VLAD

    if getattr(ctx, "_fixed", None):
        sec = Section("Accuracy-latency frontier of the image path")
        sec.text("Not run: the frontier times the image path and needs a dataset of image files; this "
                 "context was built from descriptors (`Context.from_descriptors`).")
        sec.data.update(rows=[], test_rows=[], skipped="no images")
        return sec
    ds = ctx.dataset
    n_train, n_val, n_test = (24, 8, 8) if ctx.quick else (120, 40, 40)
    fit_all, val_all = carve_validation(ds, ctx.train_idx)
    fit_idx, val_idx, test_idx = _even(fit_all, n_train), _even(val_all, n_val), _even(ctx.test_idx, n_test)
    paths = [str(p) for p in ds.image_paths]
    P = ds.poses
    local_cache = None if ctx.cache_dir is None else ctx.cache_dir / "local"
    timed_idx = np.r_[val_idx, test_idx]
    old_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    rows, test_rows = [], []
    memo = {}
    try:
        with threadpool_limits(limits=1):
            for c in latency_grid(ctx.quick):
                lf = _local(c)
                key = repr(lf)
                if key not in memo:
                    t0 = time.perf_counter()
                    tr = extract([paths[i] for i in fit_idx], lf, n_jobs=1, cache_dir=local_cache,
                                 progress=False).descriptors
                    q, qt = _timed_cached(ctx, lf, [paths[i] for i in timed_idx])
                    memo[key] = (tr, q, qt)
                    ctx.log(f"latency: {key}: {time.perf_counter() - t0:.1f} s")
                tr, q, qt = memo[key]
                desc = ImageDescriptor(lf, VLAD(n_clusters=c["K"], random_state=0)).fit(tr)
                Xtr = desc.aggregator.transform(tr)
                Xq, agg_t = [], []
                for loc in q:
                    v, t = _timed(desc.encode, loc)
                    Xq.append(v)
                    agg_t.append(t)
                Xq = np.ascontiguousarray(np.stack(Xq), np.float32)
                est = _fit_sasse(Xtr, P[fit_idx])
                core = est.core_model("float16")
                reg_t = [_timed(core.predict, x)[1] for x in Xq]
                # ms, (frames, 5 stages, (wall, cpu))
                allt = np.concatenate([qt, np.asarray(agg_t)[:, None], np.asarray(reg_t)[:, None]], axis=1) * 1e3
                stages = allt[:, :, 1]
                Pq = core.predict_batch(Xq)
                nv = val_idx.size
                tv, rv = pose_errors(Pq[:nv], P[val_idx])
                st = model_io.storage(est, desc)
                row = {"config": config_label(c), **c, "levels": "default" if c["levels"] is None else c["levels"],
                       "d": int(desc.dim), "keypoints": float(np.median([len(a) for a in q])),
                       **{f"{s}_ms": float(np.median(stages[:, j])) for j, s in enumerate(STAGES)},
                       "total_ms": float(np.median(stages[:, 1:].sum(1))),
                       "with_decode_ms": float(np.median(stages.sum(1))),
                       "wall_ms": float(np.median(allt[:, 1:, 0].sum(1))),
                       "val_t_m": float(np.median(tv)), "val_r_deg": float(np.median(rv)),
                       "model_bytes": int(st["model"]), "descriptor_bytes": int(st["descriptor"]),
                       "n_fit": int(fit_idx.size), "n_val": int(nv), "n_timed": int(timed_idx.size)}
                tt, rt = pose_errors(Pq[nv:], P[test_idx])      # read only for the rows chosen below
                row["_test"] = (float(np.median(tt)), float(np.median(rt)))
                rows.append(row)
    finally:
        cv2.setNumThreads(old_threads)
    for r, f in zip(rows, _pareto([(r["total_ms"], score(r)) for r in rows])):
        r["pareto"] = "yes" if f else ""
    rows.sort(key=lambda r: r["total_ms"])

    sec = Section("Accuracy-latency frontier of the image path")
    from sasse.features.local import LOCAL_KINDS, available_kinds

    missing = [k for k in LOCAL_KINDS if k not in available_kinds()]
    sec.text(f"{ds.name}: SASSE at RECOMMENDED ({_recommended()}, seed 0) on {fit_idx.size} training frames "
             f"evenly spaced over the fit frames; validation: {val_idx.size} frames evenly spaced over "
             f"the validation frames (the one validation rule, `sasse.selection.validation_split`); test: {test_idx.size} frames evenly spaced over the test split.  "
             f"Stage times per query: CPU time of one thread (one core), medians over the {timed_idx.size} "
             f"validation and test frames (module docstring of `sasse.experiments.latency`).  Errors: "
             f"validation medians."
             + (f"  Not in this OpenCV ({cv2.__version__}), left out: {', '.join(missing)}." if missing else ""))
    cols = list(LATENCY_COLUMNS)
    csv = write_csv(rows, out / "latency.csv", columns=[c[0] for c in cols] + ["n_fit", "n_val", "n_timed"])
    sec.table(rows, cols)
    sec.csv(csv)
    sec.image(frontier_plot(rows, out / "latency.png", title=ds.name), "validation errors against ms per query")
    default = next((r for r in rows if r["config"] == config_label(DEFAULT_CONFIG)), None)
    if default is not None:
        ok = [r for r in rows if r["total_ms"] <= FAST_BUDGET_MS and r["val_t_m"] <= 2 * default["val_t_m"]
              and r["val_r_deg"] <= 2 * default["val_r_deg"]]
        best = min(ok, key=score) if ok else None
        dom = [r["config"] for r in rows if r is not default and r["total_ms"] <= default["total_ms"]
               and r["val_t_m"] <= default["val_t_m"] and r["val_r_deg"] <= default["val_r_deg"]]
        sec.text(f"Default ({default['config']}): {default['total_ms']:.1f} ms, {default['val_t_m']:.3f} m / "
                 f"{default['val_r_deg']:.2f}° on validation.  Candidates for `fast` (<= {FAST_BUDGET_MS:g} ms, "
                 f"both errors <= 2x the default's): {len(ok)}"
                 + (f"; the most accurate (lowest √(t·r)) is {best['config']} at {best['total_ms']:.2f} ms, "
                    f"{best['val_t_m']:.3f} m / {best['val_r_deg']:.2f}°." if best else ".")
                 + "  Configurations no slower than the default at no worse validation errors: "
                 + (", ".join(dom) if dom else "none") + ".")
        sec.data.update(default=default, fast_candidates=[r["config"] for r in ok],
                        fast_best=None if best is None else best["config"], dominating=dom)
    else:
        ok = []
    # The test split, last: the default, the presets, and the candidates picked on validation.
    chosen = {config_label(DEFAULT_CONFIG): ["default (vlad-rootsift)"]}
    for n in PRESETS:
        chosen.setdefault(config_label(preset_config(n)), []).append(n)
    for r in ok:
        chosen.setdefault(r["config"], []).append("fast candidate")
    for r in rows:
        for name in chosen.get(r["config"], []):
            test_rows.append({"descriptor": name, "config": r["config"], "total_ms": r["total_ms"],
                              "test_t_m": r["_test"][0], "test_r_deg": r["_test"][1],
                              "model_bytes": r["model_bytes"], "descriptor_bytes": r["descriptor_bytes"],
                              "n_test": int(test_idx.size)})
    for r in rows:
        del r["_test"]
    sec.text("Test split, evaluated last and only for the default, the presets and the `fast` candidates "
             "picked on validation:")
    tcols = [("descriptor", "descriptor", "{}"), ("config", "config", "{}"), ("total_ms", "query ms", "{:.2f}"),
             ("test_t_m", "test median m", "{:.3f}"), ("test_r_deg", "test median °", "{:.2f}"),
             ("model_bytes", "model bytes", "{:,}"), ("descriptor_bytes", "descriptor bytes", "{:,}")]
    sec.table(test_rows, tcols)
    sec.csv(write_csv(test_rows, out / "latency_test.csv", columns=[c[0] for c in tcols] + ["n_test"]))
    sec.data.update(rows=rows, test_rows=test_rows)
    return sec


def _recommended() -> str:
    from sasse.estimator import RECOMMENDED, preset_label

    return preset_label(RECOMMENDED)
