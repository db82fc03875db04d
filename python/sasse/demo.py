"""``sasse demo``: render the built-in scene, train, evaluate, compare with baselines.

Pipeline (every method sees the same descriptors):
  1. render the demo room (:mod:`sasse.datasets.render`) in the 7-Scenes layout;
  2. load it with the 7-Scenes loader; RootSIFT features, VLAD with 8 codewords
     (d = 1024), as in the paper;
  3. fit the peers of :mod:`sasse.baselines` (mean pose, random pose, top-1 retrieval,
     direct ridge) and SASSE variants on the training sequences, predict the test
     sequences, and refine with translation-only PGO on the rendered VO;
  4. return one row per method (errors, accuracy shares, storage, query and training
     time) and, with :func:`write_report`, figures, ``report.md`` and ``results.csv``.
"""
from __future__ import annotations

import platform
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sasse import model_io
from sasse.baselines import DirectRidge, InterpolatedRetrieval, MeanPose, RandomPose, Retrieval
from sasse.datasets import load_7scenes
from sasse.datasets.render import HEIGHT, WIDTH, render_dataset, scene_spec
from sasse.estimator import PAPER as PAPER_CONFIG
from sasse.estimator import RECOMMENDED, SASSE, PartTooSmallError, preset_label
from sasse.evaluation import THRESHOLDS, failure_regions, pose_errors, summarize
from sasse.pgo import PGO_EDGE_WEIGHT, PGO_WINDOW, refine_dataset
from sasse.plots import write_figures

__all__ = ["run_demo", "write_report", "DemoResult", "compare_text"]

#: The rows of the paper's and of the recommended configuration are named with these suffixes.
PAPER = " (paper)"
DEFAULT = " (default)"
#: Local descriptors sampled for the VLAD k-means: 8 centroids need far fewer than the
#: library default (100,000), which took a third of the demo's time.
CODEBOOK_SAMPLES = 20_000


@dataclass
class DemoResult:
    """Everything :func:`write_report` needs: rows (one dict per method, the keys of
    :data:`sasse.report.RESULT_COLUMNS`), stage wall times (s), scene and descriptor
    facts, and the test predictions of every method (test frames in split order)."""

    rows: list
    stages: dict
    facts: dict
    truth: np.ndarray
    sequences: np.ndarray
    frames: np.ndarray
    predictions: dict = field(default_factory=dict)
    paper: str = ""                         # name of the paper-configuration row
    baselines: tuple = ()                   # names of the baseline rows (without PGO)
    default: str = ""                       # name of the recommended-configuration row


def _pgo_name(name: str) -> str:
    return name.replace(PAPER, "").replace(DEFAULT, "") + " + PGO"


def _timed(fn, X, repeats=3):
    """``fn(X)`` and the best per-row wall time (s) over ``repeats`` runs."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(X)
        best = min(best, time.perf_counter() - t0)
    return out, best / max(len(X), 1)


def run_demo(scene_dir=None, n_sequences: int = 4, frames: int = 250, seed: int = 0, n_jobs: int = 2,
             local: str = "rootsift", max_features: int = 1000, progress: bool = False,
             log=print, scene: str = "room") -> DemoResult:
    """Render the built-in ``scene`` (``"room"`` or ``"hall"``, :data:`sasse.datasets.render.SCENES`)
    into ``scene_dir`` (a temporary folder removed afterwards if None), extract
    descriptors, fit and evaluate every method; see the module docstring."""
    spec = scene_spec(scene)
    from sasse.features.descriptor import ImageDescriptor
    from sasse.features.extract import extract
    from sasse.features.local import LocalFeatures
    from sasse.features.vlad import VLAD

    tmp = None
    if scene_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="sasse-demo-scene-")
        scene_dir = tmp.name
    try:
        scene_dir = Path(scene_dir)
        stages = {}
        t0 = time.perf_counter()
        render_dataset(scene_dir, n_sequences=n_sequences, frames_per_sequence=frames, seed=seed,
                       n_jobs=n_jobs, progress=progress, scene=scene)
        stages["render"] = time.perf_counter() - t0
        ds = load_7scenes(scene_dir, name=f"demo-{scene}")
        train, test = ds.split("train"), ds.split("test")
        n_frames = n_sequences * frames
        log(f"scene: rendered {scene}, {len(train)} train / {len(test)} test frames "
            f"({n_sequences} sequences of {frames}), seed {seed}; rendered in {stages['render']:.1f} s "
            f"({n_frames / stages['render']:.0f} frames/s, {n_jobs} process{'es' if n_jobs > 1 else ''})")

        t0 = time.perf_counter()
        vlad = VLAD(n_clusters=8, max_samples=CODEBOOK_SAMPLES, random_state=seed)
        desc = ImageDescriptor(LocalFeatures(local, max_features), vlad)
        loc_tr = extract(train.image_paths, desc.local, n_jobs=n_jobs, progress=progress,
                         progress_desc="features (train)").descriptors
        loc_te = extract(test.image_paths, desc.local, n_jobs=n_jobs, progress=progress,
                         progress_desc="features (test)").descriptors
        stages["features"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        desc.fit(loc_tr)
        Xtr = np.ascontiguousarray(desc.aggregator.transform(loc_tr), np.float32)
        Xte = np.ascontiguousarray(desc.aggregator.transform(loc_te), np.float32)
        stages["vlad"] = time.perf_counter() - t0
        codebook_bytes = int(desc.parameter_bytes(False))
        log(f"descriptors: {local} + VLAD-8, d = {Xtr.shape[1]}; features {stages['features']:.1f} s, "
            f"VLAD {stages['vlad']:.1f} s")
        Ptr, Pte = train.poses, test.poses
        rows, preds = [], {}

        def add(name, P, storage, train_s, query_s, pgo=True):
            rows.append({"method": name, "storage_bytes": int(storage), "train_s": train_s,
                         "query_us": query_s * 1e6, **summarize(P, Pte)})
            preds[name] = P
            if pgo:
                t0 = time.perf_counter()
                Pg = refine_dataset(test, P)
                pgo_s = (time.perf_counter() - t0) / len(P)
                name_pgo = _pgo_name(name)
                rows.append({"method": name_pgo, "storage_bytes": int(storage), "train_s": train_s,
                             "query_us": (query_s + pgo_s) * 1e6, **summarize(Pg, Pte)})
                preds[name_pgo] = Pg

        # Peers.  Descriptor-based ones (retrieval, ridge) need the VLAD codebook as sasse
        # does, so their storage includes it; mean and random pose need no descriptor.
        t_stage = time.perf_counter()
        baselines = []
        for peer, needs_codebook, pgo in ((MeanPose(), False, False), (RandomPose(random_state=seed), False, False),
                                          (Retrieval(dtype="float16"), True, True),
                                          (InterpolatedRetrieval(dtype="float16"), True, True),
                                          (DirectRidge(), True, True)):
            t0 = time.perf_counter()
            peer.fit(Xtr, Ptr)
            fit_s = time.perf_counter() - t0
            if isinstance(peer, RandomPose):       # one draw: timing repeats would consume the stream
                P, q = _timed(peer.predict, Xte, repeats=1)
            else:
                P, q = _timed(peer.predict, Xte)
            add(peer.name, P, peer.storage_bytes() + (codebook_bytes if needs_codebook else 0), fit_s, q, pgo)
            baselines.append(peer.name)
        stages["baselines"] = time.perf_counter() - t_stage

        # 4 descriptor-space parts; fewer on small scenes, where a k-means part can end up
        # below the estimator's minimum size.
        # The probe is the continuous configuration itself, kept and reused below.
        t_stage = time.perf_counter()
        k = 4
        while True:
            t0 = time.perf_counter()
            try:
                probe = SASSE(encoding="continuous", n_clusters=k, random_state=seed).fit(Xtr, Ptr)
                probe_s = time.perf_counter() - t0
                break
            except PartTooSmallError:
                if k == 1:
                    raise
                k -= 1
        paper = preset_label({**PAPER_CONFIG, "n_clusters": k}) + PAPER
        rec = {**RECOMMENDED, "n_clusters": min(RECOMMENDED["n_clusters"], k)}
        configs = [
            (preset_label(rec) + DEFAULT, rec),
            (paper, {**PAPER_CONFIG, "n_clusters": k}),
            (f"sasse gray b=8 r=50 k={k}", dict(encoding="gray", precision=8, r=50, n_clusters=k)),
            (f"sasse continuous k={k}", dict(encoding="continuous", n_clusters=k)),
        ]
        # The configuration sasse train would choose (a small search space, to keep the
        # demo's time): validation on the held-out training sequence(s), never the test one.
        from sasse.selection import DEFAULT_BUDGET, SearchSpace, select

        t0 = time.perf_counter()
        sel = select(Xtr, Ptr, DEFAULT_BUDGET, groups=np.asarray(train.sequences), random_state=seed,
                     descriptor_bytes=codebook_bytes,
                     space=SearchSpace(codes=(("ieee", 16), ("gray", 8), ("thermometer", 32), ("continuous", 0)),
                                       r=(20, 50), n_clusters=tuple(sorted({1, k})), rotations=("quaternion", "matrix")))
        selected = (f"{sel.best.label()} (selected at {DEFAULT_BUDGET // 1000} kB)", sel.estimator,
                    time.perf_counter() - t0)
        log(f"selected {sel.reason()}")
        for name, params in configs + [selected[:1] + (None,)]:
            if params is None:
                est, train_s = selected[1], selected[2]
            elif params["encoding"] == "continuous":
                est, train_s = probe, probe_s
            else:
                t0 = time.perf_counter()
                est = SASSE(random_state=seed, **params).fit(Xtr, Ptr)
                train_s = time.perf_counter() - t0
            core = est.core_model(est.dtype)               # what the saved file holds and predicts
            P, q = _timed(lambda X: np.array([core.predict(x) for x in X]), Xte, repeats=1)
            add(name, P, model_io.storage(core, desc)["total"], train_s, q)
        stages["sasse"] = time.perf_counter() - t_stage
        log("stages (s): " + ", ".join(f"{k} {v:.1f}" for k, v in stages.items()))
        n_local = np.array([len(a) for a in loc_tr + loc_te])
        (x0, y0, z0), (x1, y1, z1) = spec.make(seed=seed).bounds
        facts = {
            "scene": scene, "scene_description": spec.description,
            "room": f"{x1 - x0:g} x {y1 - y0:g} x {z1 - z0:g} m",
            "seed": seed, "sequences": n_sequences, "frames_per_sequence": frames,
            "train_sequences": sorted(map(str, np.unique(train.sequences))),
            "test_sequences": sorted(map(str, np.unique(test.sequences))),
            "train_frames": len(train), "test_frames": len(test), "image_size": f"{WIDTH} x {HEIGHT}",
            "local_features": local, "max_features": max_features,
            "local_per_image_median": float(np.median(n_local)),
            "descriptor": f"VLAD, K = 8 (codebook from {CODEBOOK_SAMPLES:,} sampled local descriptors)",
            "dim": int(Xtr.shape[1]), "codebook_bytes": codebook_bytes, "parts": k, "jobs": n_jobs,
            "pgo": f"causal sliding window of {PGO_WINDOW} frames, VO edge weight {PGO_EDGE_WEIGHT:g}",
            "machine": f"{platform.machine()}, {_cpu_count()} CPUs, Python {platform.python_version()}",
        }
        return DemoResult(rows, stages, facts, Pte, np.asarray(test.sequences), np.asarray(test.frames),
                          preds, paper, tuple(baselines), configs[0][0])
    finally:
        if tmp is not None:
            tmp.cleanup()


def _cpu_count():
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count()


def _ratio(a, b):
    return a / b if b > 0 else np.inf


def _times(r):
    """A ratio as text: two decimals below 10, none above."""
    return f"{r:.2f}x" if r < 10 else f"{r:,.0f}x"


def _fmt_bytes(n):
    for unit, f in (("MB", 1e6), ("kB", 1e3)):
        if n >= f:
            return f"{n / f:.1f} {unit}"
    return f"{int(n)} B"


def compare_text(rows, name, others) -> list[str]:
    """Sentences comparing row ``name`` with each row in ``others`` on the median errors,
    storage and query time, from the numbers (the winner of each is stated)."""
    by = {r["method"]: r for r in rows}
    me = by[name]
    out = []
    for o in others:
        r = by[o]
        parts = []
        for key, unit, fmt in (("median_t_m", " m", "{:.3f}"), ("median_r_deg", "°", "{:.2f}")):
            a, b = me[key], r[key]
            what = "translation" if key == "median_t_m" else "rotation"
            if np.isclose(a, b, rtol=0.02, atol=1e-4):
                verdict = "about equal"
            elif a < b:
                verdict = f"sasse {_times(_ratio(b, a))} lower"
            else:
                verdict = f"**{o} {_times(_ratio(a, b))} lower**"
            parts.append(f"median {what} {fmt.format(a)}{unit} vs {fmt.format(b)}{unit} ({verdict})")
        sa, sb = me["storage_bytes"], r["storage_bytes"]
        parts.append(f"storage {_fmt_bytes(sa)} vs {_fmt_bytes(sb)} ("
                     + (f"sasse {_times(_ratio(sb, sa))} smaller" if sa < sb
                        else f"**{o} {_times(_ratio(sa, sb))} smaller**")
                     + ")")
        out.append(f"- vs **{o}**: " + "; ".join(parts) + ".")
    return out


def _losses(rows, name, others):
    """Names of rows in ``others`` with a lower median translation / rotation error."""
    by = {r["method"]: r for r in rows}
    me = by[name]
    return ([o for o in others if by[o]["median_t_m"] < me["median_t_m"]],
            [o for o in others if by[o]["median_r_deg"] < me["median_r_deg"]])


def write_report(res: DemoResult, out_dir, command: str = "sasse demo") -> dict:
    """Figures (PNG), ``report.md`` and ``results.csv`` of a demo run into ``out_dir``;
    returns ``{name: path}``."""
    from sasse.report import RESULT_COLUMNS, Report, write_csv

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    paper, paper_pgo = res.paper, _pgo_name(res.paper)
    default = res.default or paper
    default_pgo = _pgo_name(default)
    base = list(res.baselines)
    base_pgo = [b + " + PGO" for b in base if b + " + PGO" in res.predictions]
    # Every row is in the CDFs (the strongest ones included); the axes end at the 95th
    # percentile of every method better than chance.
    chance = [b for b in base if b.startswith(("random", "mean"))]
    shown = list(dict.fromkeys([default, default_pgo, paper, paper_pgo, *res.predictions]))
    figs = write_figures(out_dir, res.truth, {n: res.predictions[n] for n in shown}, res.sequences, res.frames,
                         focus=[n for n in shown if n not in chance],
                         trajectory_methods=[default, default_pgo],
                         along_methods=[default, default_pgo, paper] + [b for b in base if "retrieval" in b],
                         title=f"demo {res.facts.get('scene', 'room')}")
    regions = failure_regions({n: pose_errors(res.predictions[n], res.truth) for n in shown if n not in chance},
                              res.sequences, res.frames)
    csv_path = write_csv(res.rows, out_dir / "results.csv", columns=[k for k, _, _ in RESULT_COLUMNS])
    f = res.facts
    rep = Report("sasse demo")
    rep.text(f"Produced by `{command}`. Every method is fitted on the same descriptors of the training "
             "sequences and evaluated on the test sequences; numbers are computed in this run, on this machine.")
    rep.heading("Scene and descriptors")
    rep.text("\n".join([
        f"- Scene: the built-in rendered {f.get('scene', 'room')} ({f.get('scene_description', f['room'])}), "
        f"{f['sequences']} sequences of {f['frames_per_sequence']} frames, {f['image_size']} pixels, seed {f['seed']}.",
        f"- Split: {f['train_frames']} training frames ({', '.join(f['train_sequences'])}), "
        f"{f['test_frames']} test frames ({', '.join(f['test_sequences'])}).",
        f"- Descriptor: {f['local_features']} (at most {f['max_features']} per image, median "
        f"{f['local_per_image_median']:.0f}) aggregated by {f['descriptor']}: d = {f['dim']}; the codebook "
        f"takes {f['codebook_bytes']:,} bytes.",
        f"- sasse: k = {f['parts']} parts; PGO: {f['pgo']}, on the rendered noisy visual odometry.",
        f"- Machine: {f['machine']}; {f['jobs']} worker processes for rendering and features."]))
    rep.heading("Results")
    rep.table(res.rows)
    thr = ", ".join(f"{m * 100:g} cm / {d:g}°" if m < 1 else f"{m:g} m / {d:g}°" for m, d in THRESHOLDS)
    rep.text(f"Errors: translation is the distance between camera centres, rotation `2 acos|<q1, q2>|`. The "
             f"shares are of test frames within both thresholds ({thr}). Storage counts every parameter a "
             "method keeps at its storage type (sasse and ridge weights float16, the retrieval database fp16 "
             "descriptors and poses) plus the VLAD codebook for the descriptor-based methods. Query "
             "time excludes the descriptor extraction common to all methods (see the stage timings): sasse is "
             "timed one query at a time through the C++ core; the baselines are timed vectorized over the "
             "whole test set and divided by the frames, which favours them; a + PGO row adds the refinement "
             "time per frame. Training time is the fit on the descriptors.")
    rep.heading("How sasse compares")
    rand = next((b for b in base if b.startswith("random")), None)
    by = {r["method"]: r for r in res.rows}
    for who, name, name_pgo in (("The default configuration", default, default_pgo),
                                ("The paper configuration", paper, paper_pgo)):
        if who.startswith("The paper") and paper == default:
            continue
        lost_t, lost_r = _losses(res.rows, name, base)
        summary = []
        if not lost_t and not lost_r:
            summary.append(f"{who} (`{name}`) has lower median errors than every baseline.")
        else:
            if lost_t:
                summary.append(f"On median translation error, {who.lower()} (`{name}`) loses to: "
                               + ", ".join(f"`{o}`" for o in lost_t) + ".")
            if lost_r:
                summary.append(f"On median rotation error, {who.lower()} (`{name}`) loses to: "
                               + ", ".join(f"`{o}`" for o in lost_r) + ".")
        if rand is not None:
            summary.append(f"Against chance (`{rand}`), its median errors are "
                           f"{_times(_ratio(by[rand]['median_t_m'], by[name]['median_t_m']))} (translation) and "
                           f"{_times(_ratio(by[rand]['median_r_deg'], by[name]['median_r_deg']))} (rotation) lower.")
        rep.text(" ".join(summary))
        rep.text(f"Without refinement, `{name}`:\n" + "\n".join(compare_text(res.rows, name, base)))
        if base_pgo and name_pgo in by:
            rep.text(f"With PGO on every method that has per-frame predictions, `{name_pgo}`:\n"
                     + "\n".join(compare_text(res.rows, name_pgo, base_pgo)))
    best = min((r for r in res.rows if r["method"].startswith("sasse")), key=lambda r: r["median_t_m"])
    best_all = min(res.rows, key=lambda r: r["median_t_m"])
    rep.text(f"Lowest median translation error among the sasse rows: `{best['method']}` "
             f"({best['median_t_m']:.3f} m); over all rows: `{best_all['method']}` ({best_all['median_t_m']:.3f} m).")
    rep.heading("Where every method fails")
    if regions:
        rep.text("Runs of at least 5 consecutive test frames where every method better than chance is off "
                 "by more than 1 m or 30° (the errors along the sequences figure shows them):\n" + "\n".join(
                     f"- {r['sequence']}, frames {r['first_frame']}–{r['last_frame']} ({r['frames']} frames): "
                     f"{r['t_range'][0]:.2f}–{r['t_range'][1]:.2f} m, {r['r_range'][0]:.0f}–{r['r_range'][1]:.0f}°"
                     for r in regions))
    else:
        rep.text("No run of 5 or more consecutive test frames where every method better than chance is off by "
                 "more than 1 m or 30°.")
    rep.heading("Stage timings")
    total = sum(res.stages.values())
    n_all = f["train_frames"] + f["test_frames"]
    per = {"render": n_all, "features": n_all, "vlad": n_all}
    stage_rows = [{"stage": k, "wall_s": v, "per_frame_ms": v / per[k] * 1e3 if k in per else None}
                  for k, v in res.stages.items()]
    stage_rows.append({"stage": "figures + report", "wall_s": time.perf_counter() - t0, "per_frame_ms": None})
    stage_rows.append({"stage": "total", "wall_s": total + stage_rows[-1]["wall_s"], "per_frame_ms": None})
    rep.table(stage_rows, [("stage", "stage", "{}"), ("wall_s", "wall time (s)", "{:.1f}"),
                           ("per_frame_ms", "per frame (ms)", "{:.1f}")])
    rep.text("`features` is the local-feature extraction of every frame; `vlad` the codebook fit and the "
             "aggregation; `baselines` and `sasse` the fits, predictions and PGO.")
    rep.heading("Figures")
    captions = {"cdf_translation": "Translation-error CDF", "cdf_rotation": "Rotation-error CDF",
                "trajectory": "Test trajectory from above: ground truth and predictions",
                "errors_along_sequence": "Errors along the test sequences"}
    for key, path in figs.items():
        rep.text(f"**{captions[key]}**")
        rep.image(path, captions[key], out_dir)
    rep.text(f"The table as CSV: [{csv_path.name}]({csv_path.name}).")
    md = rep.write(out_dir / "report.md")
    return {"report": md, "csv": csv_path, **figs}
