"""Run one experiment or all of them; resolve the dataset (a folder or ``demo``).

Layout of ``--out DIR``: ``DIR/NAME/`` holds an experiment's CSV and PNG files and
``NAME.md``; ``all`` adds ``DIR/report.md`` with every section.  The caches (rendered
demo scene, local features, descriptors) live in ``DIR/cache`` unless ``cache_dir`` is
given, so a second run, or another experiment on the same folder, reuses them.
Existing result files are overwritten.
"""
from __future__ import annotations

import platform
import time
from pathlib import Path

from sasse.experiments.context import Context, ExperimentError
from sasse.experiments.registry import EXPERIMENTS
from sasse.report import Report

__all__ = ["DEMO", "open_dataset", "run_experiment", "run", "run_context", "experiment_names"]

#: DATASET value that renders the built-in demo scene into the cache.
DEMO = "demo"


def experiment_names():
    return list(EXPERIMENTS) + ["all"]


def open_dataset(spec, cache_dir, *, fmt="auto", demo_sequences=4, demo_frames=250, seed=0, log=print):
    """The Dataset of a folder (``datasets.load_dataset``) or of a built-in scene,
    ``demo`` (the room) or ``demo:NAME`` (:data:`sasse.datasets.render.SCENES`), rendered
    once into ``cache_dir/demo[-NAME]-<S>x<F>-seed<seed>-r<RENDER_VERSION>`` (a
    ``.complete`` marker is written last, so an interrupted render is redone; the
    renderer's version in the name keeps a cache of another renderer from being reused).
    The scene is rendered with its depth images (``.depth.png``, for ``refine``)."""
    from sasse.datasets import load_7scenes
    from sasse.datasets import load_dataset

    spec = str(spec)
    if spec != DEMO and not spec.startswith(DEMO + ":"):
        return load_dataset(spec, fmt)
    from sasse.datasets.render import RENDER_VERSION, render_dataset, scene_spec

    scene = spec.partition(":")[2] or "room"
    try:
        scene_spec(scene)
    except ValueError as e:
        raise ExperimentError(f"{spec}: {e}") from None
    tag = "demo" if scene == "room" else f"demo-{scene}"
    root = Path(cache_dir) / f"{tag}-{demo_sequences}x{demo_frames}-seed{seed}-r{RENDER_VERSION}"
    marker = root / ".complete"
    if not marker.is_file():
        t0 = time.perf_counter()
        log(f"rendering the {scene} scene ({demo_sequences} sequences x {demo_frames} frames) into {root}")
        render_dataset(root, n_sequences=demo_sequences, frames_per_sequence=demo_frames, seed=seed, scene=scene,
                       depth=True)  # the depth images feed the landmark map of `refine`
        marker.write_text(f"rendered in {time.perf_counter() - t0:.1f} s\n")
    return load_7scenes(root, name=f"demo-{scene}")


def run_experiment(name: str, ctx: Context, out) -> "Section":  # noqa: F821
    """Run one registered experiment into ``out/name``; writes ``name.md`` there."""
    if name not in EXPERIMENTS:
        raise ExperimentError(f"unknown experiment {name!r}; choose one of {experiment_names()}")
    d = Path(out) / name
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    sec = EXPERIMENTS[name].fn(ctx, d)
    dt = time.perf_counter() - t0
    ctx.timings[f"experiment {name}"] = dt
    sec.data["seconds"] = dt
    (d / f"{name}.md").write_text(sec.markdown(d), encoding="utf-8")
    ctx.log(f"experiment {name}: {dt:.1f} s -> {d}")
    return sec


def run(name: str, dataset, out, *, descriptor="vlad-rootsift", seeds=3, quick=False, cache_dir=None,
        n_jobs=2, external=None, target=(0.2, 5.0), sizes=None, fmt="auto", demo_sequences=4,
        demo_frames=250, blas_threads: int = 1, command: str | None = None, log=print) -> dict:
    """``sasse experiment NAME DATASET``: returns ``{"sections": {...}, "report": path | None,
    "timings": {...}}``."""
    if name not in experiment_names():
        raise ExperimentError(f"unknown experiment {name!r}; choose one of {experiment_names()}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ExperimentError(f"{out} exists and is not a folder")
    t_start = time.perf_counter()
    cache = Path(cache_dir) if cache_dir is not None else out / "cache"
    ds = open_dataset(dataset, cache, fmt=fmt, demo_sequences=demo_sequences, demo_frames=demo_frames, log=log)
    ctx = Context(ds, descriptor=descriptor, seeds=seeds, quick=quick, cache_dir=cache, n_jobs=n_jobs,
                  external=external, target=target, sizes=sizes, log=log)
    ctx.timings["dataset"] = time.perf_counter() - t_start
    return run_context(name, ctx, out, blas_threads=blas_threads, command=command, t_start=t_start)


def run_context(name: str, ctx: Context, out, *, blas_threads: int = 1, command: str | None = None,
                t_start: float | None = None) -> dict:
    """Run ``name`` (or ``all``) on a prepared :class:`Context` into ``out``."""
    if name not in experiment_names():
        raise ExperimentError(f"unknown experiment {name!r}; choose one of {experiment_names()}")
    out = Path(out)
    t_start = time.perf_counter() if t_start is None else t_start
    names = list(EXPERIMENTS) if name == "all" else [name]
    from threadpoolctl import threadpool_limits

    # Many small fits: one BLAS thread each.  Measured on the shared 2-core machine:
    # a SASSE fit (n = 750, d = 1024, r = 100) took 6.0 s with the default threads and
    # 0.58 s with one (BLAS threads spin against the other processes).
    with threadpool_limits(limits=blas_threads):
        sections = {n: run_experiment(n, ctx, out) for n in names}
    ctx.timings["total"] = time.perf_counter() - t_start
    report = None
    if name == "all":
        rep = Report(f"sasse experiments: {ctx.dataset.name}")
        rep.text(_preamble(ctx, command))
        for n, sec in sections.items():
            rep.text(sec.markdown(out))
        rep.heading("Timings")
        rep.table([{"stage": k, "s": f"{v:.1f}"} for k, v in ctx.timings.items()],
                  [("stage", "stage", "{}"), ("s", "seconds", "{}")])
        report = rep.write(out / "report.md")
    return {"sections": sections, "report": report, "timings": dict(ctx.timings), "context": ctx}


def _preamble(ctx, command):
    from sasse import __version__

    lines = [f"Dataset `{ctx.dataset.root}` ({ctx.dataset.name}): {ctx.train_idx.size} training and "
             f"{ctx.test_idx.size} test frames.  Default descriptor {ctx.descriptor}; SASSE over "
             f"{len(ctx.seeds)} seeds; {'quick grids' if ctx.quick else 'full grids'}; sasse {__version__}, "
             f"Python {platform.python_version()}, {platform.machine()}."]
    if command:
        lines.append(f"\nCommand: `{command}`")
    lines.append("\nConventions: storage counts the pose model only (SASSE float16 weights, router, biases "
                 "and bounds; retrieval databases, codes, codebooks, PCA and poses as documented in "
                 "`sasse.baselines`), not the descriptor's codebook that every method needs alike.  SASSE "
                 "rows are the median over seeds of per-seed median errors, with the min-max spread.")
    return "\n".join(lines)
