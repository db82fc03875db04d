"""``sasse demo``: render the built-in scene, train, evaluate, compare with baselines.

Pipeline (every method sees the same descriptors):
  1. render the demo room (:mod:`sasse.datasets.render`) in the 7-Scenes layout, with
     its depth images;
  2. load it with the 7-Scenes loader; one extraction per training image of the
     landmark map's RootSIFT (``rootsift-map``, keypoints with their descriptors),
     aggregated by VLAD with 8 codewords (d = 1024), as in the paper;
  3. build a landmark map from the training frames' depth (the library's default map:
     2,000 landmarks, PQ 16 x 6 bits), select the SASSE part on validation frames of the
     training sequences within what the map leaves of the file budget, and write both
     into one model file;
  4. localize every test image through the one query path (``sasse.load(file).localize``):
     the refined pose (the "sasse + landmarks" row) and the file's SASSE prior;
  5. fit the peers of :mod:`sasse.baselines` (mean pose, random pose, top-1 retrieval,
     direct ridge) and SASSE variants on the same descriptors of the training sequences,
     predict the test sequences, and refine with translation-only PGO on the rendered VO;
  6. return one row per method (errors, accuracy shares, storage, query and training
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
#: The row of the refined file (the one query path) and of its SASSE prior.
REFINED = "sasse + landmarks"
REFINED_PRIOR = "sasse, the prior of sasse + landmarks"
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
    landmarks: np.ndarray | None = None     # (N, 3) positions of the refined file's map
    refined: np.ndarray | None = None       # (n,) True where the map refined the test frame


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


def _within(P, truth, metres, degrees) -> float:
    """Share of frames within ``metres`` and ``degrees`` of the truth."""
    t, r = pose_errors(P, truth)
    return float(np.mean((t <= metres) & (r <= degrees)))


def _refined_file(train, desc, Xtr, map_feats, budget, *, seed, space, name, log):
    """The demo's model file: the landmark map from the training frames' depth
    (:func:`sasse.landmarks.build.build_for_dataset`, its default size), then the SASSE
    part selected on validation frames of the training sequences within the bytes the
    map leaves of ``budget`` (the file on disk, every section and the metadata included).
    A smaller search than ``sasse train``'s (which also chooses the split, the map's
    layout, candidate mode and acceptance on validation), to keep the demo's time; the
    query options are the header's.  Returns (Localizer, Selection, map stats, meta,
    seconds of the map, seconds of the selection)."""
    from sasse.landmarks.build import build_for_dataset
    from sasse.localizer import Localizer
    from sasse.selection import localizer_file_bytes, select

    t0 = time.perf_counter()
    data, stats = build_for_dataset(train, "depth", log=log, seed=seed, features=map_feats,
                                    max_features=desc.local.max_features)
    map_s = time.perf_counter() - t0
    meta = {"descriptor_name": "vlad-" + desc.local.kind}
    t0 = time.perf_counter()
    sel = select(Xtr, train.poses, budget, groups=np.asarray(train.sequences), random_state=seed,
                 descriptor_bytes=int(desc.parameter_bytes(False)) + model_io.sections_bytes(data.sections()),
                 file_bytes=lambda est, _key: localizer_file_bytes(est, desc, data, metadata=meta, dataset=name),
                 space=space)
    loc = Localizer(sel.estimator, desc)
    loc.set_landmarks(data)
    meta["selection"] = sel.metadata()
    return loc, sel, stats, meta, map_s, time.perf_counter() - t0


def run_demo(scene_dir=None, n_sequences: int = 4, frames: int = 200, seed: int = 0, n_jobs: int = 2,
             local: str = "rootsift-map", max_features: int = 1000, progress: bool = False,
             log=print, scene: str = "room", budget=None) -> DemoResult:
    """Render the built-in ``scene`` (``"room"`` or ``"hall"``, :data:`sasse.datasets.render.SCENES`)
    into ``scene_dir`` (a temporary folder removed afterwards if None), extract
    descriptors, fit and evaluate every method; see the module docstring.  ``local``:
    the local features of the global descriptor (``rootsift-map``, the map's own, gives
    one extraction per image; another kind adds the map's extraction); ``budget``: bytes
    on disk of the refined model file (default :data:`sasse.selection.DEFAULT_BUDGET`)."""
    spec = scene_spec(scene)
    from sasse.features.descriptor import ImageDescriptor
    from sasse.features.extract import extract
    from sasse.features.local import LocalFeatures
    from sasse.features.query import QueryFeatureExtractor
    from sasse.features.vlad import VLAD
    from sasse.localizer import load
    from sasse.selection import DEFAULT_BUDGET, SearchSpace, parse_bytes, select
    from sasse.workflow import stage_medians

    budget = parse_bytes(DEFAULT_BUDGET if budget is None else budget)
    tmp = tempfile.TemporaryDirectory(prefix="sasse-demo-")
    try:
        if scene_dir is None:
            scene_dir = Path(tmp.name) / "scene"
        scene_dir = Path(scene_dir)
        stages = {}
        t0 = time.perf_counter()
        render_dataset(scene_dir, n_sequences=n_sequences, frames_per_sequence=frames, seed=seed,
                       n_jobs=n_jobs, progress=progress, scene=scene, depth=True)
        stages["render"] = time.perf_counter() - t0
        ds = load_7scenes(scene_dir, name=f"demo-{scene}")
        train, test = ds.split("train"), ds.split("test")
        n_frames = n_sequences * frames
        log(f"scene: rendered {scene} with depth, {len(train)} train / {len(test)} test frames "
            f"({n_sequences} sequences of {frames}), seed {seed}; rendered in {stages['render']:.1f} s "
            f"({n_frames / stages['render']:.0f} frames/s, {n_jobs} process{'es' if n_jobs > 1 else ''})")

        # One extraction per training image: the map's RootSIFT with its keypoints feeds
        # the VLAD and the landmark map (another --features kind adds the map's own).
        t0 = time.perf_counter()
        vlad = VLAD(n_clusters=8, max_samples=CODEBOOK_SAMPLES, random_state=seed)
        desc = ImageDescriptor(LocalFeatures(local, max_features), vlad)
        map_local = desc.local if desc.local.kind == "rootsift-map" else LocalFeatures("rootsift-map", max_features)
        ex = extract(train.image_paths, QueryFeatureExtractor(map_local), n_jobs=n_jobs, progress=progress,
                     progress_desc="features (train)").descriptors
        map_feats = [(f.keypoints, f.descriptors) for f, _ in ex]
        if map_local is desc.local:
            loc_tr = [d for _, d in map_feats]
        else:
            loc_tr = extract(train.image_paths, desc.local, n_jobs=n_jobs, progress=progress,
                             progress_desc="descriptor features (train)").descriptors
        stages["features"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        desc.fit(loc_tr)
        Xtr = np.ascontiguousarray(desc.aggregator.transform(loc_tr), np.float32)
        stages["vlad"] = time.perf_counter() - t0
        codebook_bytes = int(desc.parameter_bytes(False))
        log(f"descriptors: {local} + VLAD-8, d = {Xtr.shape[1]}; features {stages['features']:.1f} s, "
            f"VLAD {stages['vlad']:.1f} s")
        Ptr, Pte = train.poses, test.poses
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
        probe_stage = time.perf_counter() - t_stage
        # The search space of the selections (small, to keep the demo's time); validation
        # on held-out blocks of the training sequences, never the test one.
        space = SearchSpace(codes=(("ieee", 16), ("gray", 8), ("thermometer", 32), ("continuous", 0)),
                            r=(20, 50), n_clusters=tuple(sorted({1, k})), rotations=("quaternion", "matrix"))

        # The refined file: landmark map + SASSE in one file within the budget on disk,
        # localized through the one query path.
        t0 = time.perf_counter()
        loc, map_sel, map_stats, meta, map_s, map_sel_s = _refined_file(
            train, desc, Xtr, map_feats, budget, seed=seed, space=space, name=ds.name, log=log)
        model_path = Path(tmp.name) / "demo.sasse"
        loc.save(model_path, metadata=meta, dataset=ds.name)
        file_bytes = model_path.stat().st_size
        stages["landmarks"] = time.perf_counter() - t0
        log(f"model file: {file_bytes:,} bytes on disk (budget {budget:,}): {len(loc.landmarks):,} landmarks, "
            f"SASSE {map_sel.best.label()}")
        t0 = time.perf_counter()
        qloc = load(model_path)                          # what a user loads
        cache = Path(tmp.name) / "features"
        results = qloc.localize(list(test.image_paths), n_jobs=n_jobs, cache_dir=cache, progress=progress)
        stages["sasse + landmarks"] = time.perf_counter() - t0
        # The test descriptors of every other method: the very features the queries
        # extracted (read back from the feature cache the queries filled).
        runs = [qloc.extractor] if qloc.shared_extraction else [qloc.descriptor.local]
        feats_te = extract(test.image_paths, QueryFeatureExtractor(runs[0], None, qloc.mapping_camera),
                           n_jobs=1, cache_dir=cache, progress=False).descriptors
        Xte = np.ascontiguousarray(desc.aggregator.transform([f.descriptors for f, _ in feats_te]), np.float32)
        Pr = np.array([r.pose for r in results]).reshape(-1, 7)
        Pprior = np.array([r.prior for r in results]).reshape(-1, 7)
        refined = np.array([r.refined for r in results], bool)
        st_all = model_io.storage(qloc)
        medians = stage_medians(results)
        rows, preds = [], {}

        def add(name, P, storage, train_s, query_s, pgo=True, **extra):
            rows.append({"method": name, "storage_bytes": int(storage), "train_s": train_s,
                         "query_us": query_s * 1e6, **summarize(P, Pte),
                         "within_0.02m_2deg": _within(P, Pte, 0.02, 2.0), **extra})
            preds[name] = P
            if pgo:
                t0 = time.perf_counter()
                Pg = refine_dataset(test, P)
                pgo_s = (time.perf_counter() - t0) / len(P)
                name_pgo = _pgo_name(name)
                rows.append({"method": name_pgo, "storage_bytes": int(storage), "train_s": train_s,
                             "query_us": (query_s + pgo_s) * 1e6, **summarize(Pg, Pte),
                             "within_0.02m_2deg": _within(Pg, Pte, 0.02, 2.0)})
                preds[name_pgo] = Pg

        # query time without the extraction (as for every other row): descriptor, prior,
        # matching and RANSAC
        q_refined = float(np.median([r.seconds_total - r.seconds_features for r in results]))
        q_prior = float(np.median([r.seconds_descriptor + r.seconds_prior for r in results]))
        fit_s = map_s + map_sel_s
        add(REFINED, Pr, st_all["all"], fit_s, q_refined, pgo=False, refined=float(refined.mean()),
            file_bytes=file_bytes, **medians)
        add(REFINED_PRIOR, Pprior, st_all["total"], map_sel_s, q_prior, pgo=False)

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

        t_stage = time.perf_counter()
        paper = preset_label({**PAPER_CONFIG, "n_clusters": k}) + PAPER
        rec = {**RECOMMENDED, "n_clusters": min(RECOMMENDED["n_clusters"], k)}
        configs = [
            (preset_label(rec) + DEFAULT, rec),
            (paper, {**PAPER_CONFIG, "n_clusters": k}),
            (f"sasse gray b=8 r=50 k={k}", dict(encoding="gray", precision=8, r=50, n_clusters=k)),
            (f"sasse continuous k={k}", dict(encoding="continuous", n_clusters=k)),
        ]
        # The configuration sasse train would choose without a map (a small search space,
        # to keep the demo's time): validation on the training sequences, never the test one.
        t0 = time.perf_counter()
        sel = select(Xtr, Ptr, DEFAULT_BUDGET, groups=np.asarray(train.sequences), random_state=seed,
                     descriptor_bytes=codebook_bytes, space=space)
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
        stages["sasse"] = time.perf_counter() - t_stage + probe_stage
        log("stages (s): " + ", ".join(f"{k} {v:.1f}" for k, v in stages.items()))
        n_local = np.array([len(a) for a in loc_tr] + [len(f.descriptors) for f, _ in feats_te])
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
            "load": _load_average(),
            "shared_extraction": bool(qloc.shared_extraction),
            "map": {"landmarks": len(qloc.landmarks), "source": "depth", "pq": f"{map_stats['pq_m']} x "
                    f"{map_stats['pq_bits']} bits", "deduped": int(map_stats["deduped"]),
                    "observations": int(map_stats["observations"]),
                    "map_bytes": int(model_io.sections_bytes(loc.landmarks.sections()))},
            "file_bytes": int(file_bytes), "budget_bytes": int(budget), "refined_sasse": map_sel.best.label(),
            "candidates": "the landmarks visible from the SASSE prior, then every landmark when that falls back",
            "min_inliers": int(qloc.default_options.landmarks.min_inliers),
        }
        return DemoResult(rows, stages, facts, Pte, np.asarray(test.sequences), np.asarray(test.frames),
                          preds, paper, tuple(baselines), configs[0][0], qloc.landmarks.positions, refined)
    finally:
        tmp.cleanup()


def _load_average() -> str:
    """The 1, 5 and 15 minute load averages as text (times on a shared machine are upper
    bounds), or "unknown" where the OS has none."""
    import os

    try:
        return ", ".join(f"{v:.1f}" for v in os.getloadavg())
    except (AttributeError, OSError):
        return "unknown"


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


#: The per-stage query columns of the refined row: (key, header).
STAGE_COLUMNS = [(f"median_ms_{st}", f"{st} (ms)") for st in ("features", "descriptor", "prior", "matching",
                                                             "ransac", "total")]


def _refined_section(rep, res) -> None:
    """The report's section on the refined file: what it holds, its row beside its own
    SASSE prior, and the median query time per stage."""
    f = res.facts
    by = {r["method"]: r for r in res.rows}
    shared = ("one extraction per image feeds the VLAD and the matcher" if f.get("shared_extraction")
              else "the descriptor's features and the map's: two extractions per image")
    rep.heading("Centimetres: SASSE + landmarks in one file")
    rep.text(f"One model file of {f['file_bytes']:,} bytes on disk (budget {f['budget_bytes']:,}, header, sections "
             f"and metadata included) holds the SASSE part `{f['refined_sasse']}` (selected on validation blocks "
             f"of the training sequences within the bytes the map leaves), the VLAD codebook and a landmark map "
             f"of {f['map']['landmarks']:,} landmarks ({f['map']['map_bytes']:,} bytes).  Every test image is "
             f"localized by `sasse.load(file).localize(image)` ({shared}): the SASSE prior, ADC matching against "
             f"{f['candidates']}, LO-RANSAC P3P and LM; a frame with fewer than {f['min_inliers']} inliers keeps "
             f"the SASSE prior and is reported not refined.")
    cols = [("method", "method", "{}"), ("refined", "refined", "{:.1%}"),
            ("within_0.02m_2deg", "≤2cm,2°", "{:.1%}"), ("within_0.05m_5deg", "≤5cm,5°", "{:.1%}"),
            ("median_t_mm", "median t (mm)", "{:.1f}"), ("median_r_deg", "median r (°)", "{:.2f}"),
            ("file_bytes", "file on disk (B)", "{:,.0f}")]
    rows = [{**by[n], "median_t_mm": by[n]["median_t_m"] * 1e3, "file_bytes": f["file_bytes"]}
            for n in (REFINED, REFINED_PRIOR) if n in by]
    rep.table(rows, cols)
    rep.text(f"`{REFINED_PRIOR}` is the same file's SASSE pose of the same queries (the prior the map refines); "
             f"the results table above counts parameters (map included) as for every method, this one the "
             f"file.  Median query time per stage, one query at a time in this process (extraction in "
             f"{f['jobs']} worker process{'es' if f['jobs'] > 1 else ''}, on a machine shared with other "
             "work: see the load when comparing):")
    rep.table([by[REFINED]], [("method", "method", "{}")] + [(k, h, "{:.2f}") for k, h in STAGE_COLUMNS])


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
    has_map = res.landmarks is not None and REFINED in res.predictions
    lm = {"landmarks": res.landmarks, "refined": res.refined, "refined_method": REFINED} if has_map else {}
    figs = write_figures(out_dir, res.truth, {n: res.predictions[n] for n in shown}, res.sequences, res.frames,
                         focus=[n for n in shown if n not in chance],
                         trajectory_methods=[default, default_pgo] + ([REFINED] if has_map else []), **lm,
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
        *([f"- Landmark map: {f['map']['landmarks']:,} landmarks from the rendered depth of the training frames "
           f"(of {f['map']['deduped']:,} after a 2 cm voxel dedupe), PQ {f['map']['pq']}, "
           f"{f['map']['map_bytes']:,} bytes in the file."] if "map" in f else []),
        f"- Machine: {f['machine']}; {f['jobs']} worker processes for rendering and features"
        + (f"; load average (1, 5, 15 min) at the end of the run: {f['load']}." if "load" in f else ".")]))
    rep.heading("Results")
    rep.table(res.rows)
    thr = ", ".join(f"{m * 100:g} cm / {d:g}°" if m < 1 else f"{m:g} m / {d:g}°"
                    for m, d in ((0.02, 2.0),) + tuple(THRESHOLDS))
    rep.text(f"Errors: translation is the distance between camera centres, rotation `2 acos|<q1, q2>|`. The "
             f"shares are of test frames within both thresholds ({thr}). Storage counts every parameter a "
             "method keeps at its storage type (sasse and ridge weights float16, the retrieval database fp16 "
             "descriptors and poses) plus the VLAD codebook for the descriptor-based methods. Query "
             "time excludes the descriptor extraction common to all methods (see the stage timings): sasse is "
             "timed one query at a time through the C++ core; the baselines are timed vectorized over the "
             "whole test set and divided by the frames, which favours them; a + PGO row adds the refinement "
             "time per frame. Training time is the fit on the descriptors. "
             f"`{REFINED}` is the pose of the one query path from the model file with its landmark map; "
             "its storage counts the map's parameters too (codes, positions, PQ codebook), its query time is "
             "the median of everything after the extraction (VLAD, prior, matching, RANSAC) and its training "
             "time the map and the selection of its SASSE part.")
    if has_map:
        _refined_section(rep, res)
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
    if has_map:
        rep.text(f"With the landmark map, `{REFINED}`:\n"
                 + "\n".join(compare_text(res.rows, REFINED, [REFINED_PRIOR, default] + base)))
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
    per = {"render": n_all, "features": f["train_frames"], "vlad": f["train_frames"],
           "landmarks": f["train_frames"], REFINED: f["test_frames"]}
    stage_rows = [{"stage": k, "wall_s": v, "per_frame_ms": v / per[k] * 1e3 if k in per else None}
                  for k, v in res.stages.items()]
    stage_rows.append({"stage": "figures + report", "wall_s": time.perf_counter() - t0, "per_frame_ms": None})
    stage_rows.append({"stage": "total", "wall_s": total + stage_rows[-1]["wall_s"], "per_frame_ms": None})
    rep.table(stage_rows, [("stage", "stage", "{}"), ("wall_s", "wall time (s)", "{:.1f}"),
                           ("per_frame_ms", "per frame (ms)", "{:.1f}")])
    rep.text("`features` is the local-feature extraction of every training frame; `vlad` the codebook fit and "
             "the aggregation; `landmarks` the map from the depth, the selection of its SASSE part and writing "
             "the file; `sasse + landmarks` loading the file and "
             "localizing every test image (their extraction included, which the other methods' test "
             "descriptors reuse); `baselines` and `sasse` the fits, predictions and PGO.")
    rep.heading("Figures")
    captions = {"cdf_translation": "Translation-error CDF", "cdf_rotation": "Rotation-error CDF",
                "trajectory": "Test trajectory from above: ground truth and predictions",
                "errors_along_sequence": "Errors along the test sequences",
                "landmarks_topdown": "The landmark map from above: the test trajectory, its refined poses and "
                                     "the frames where refinement fell back to SASSE"}
    for key, path in figs.items():
        rep.text(f"**{captions[key]}**")
        rep.image(path, captions[key], out_dir)
    rep.text(f"The table as CSV: [{csv_path.name}]({csv_path.name}).")
    md = rep.write(out_dir / "report.md")
    return {"report": md, "csv": csv_path, **figs}
