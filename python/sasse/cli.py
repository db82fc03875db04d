"""The ``sasse`` command line (argument parsing and printing; the work is done in the library).

Errors (docs/bad-input.md): bad input (ValueError: FormatError, DatasetError,
ImageReadError, ModelSaveError, ...) and OS errors print one line
``sasse CMD: error: ...`` and exit 2; Ctrl-C prints ``sasse CMD: interrupted`` and exits
130 (nothing is printed on stdout before a command has its whole result, and files are
written atomically); anything else is a bug: one line asking for a report, exit 1, and
``--debug`` shows the traceback.  Warnings print as ``sasse CMD: warning: ...``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

from sasse import __version__
from sasse._entry import caused_by_interrupt, interrupted, raise_if_interrupted

COLUMNS = [("method", "{}"), ("median_t_m", "{:>8.3f}"), ("median_r_deg", "{:>8.2f}"),
           ("within_0.5m_5deg", "{:>9.1%}"), ("storage_bytes", "{:>10,d}"), ("query_us", "{:>9.1f}"),
           ("train_s", "{:>8.2f}")]
HEADERS = ["method", "med t m", "med r °", "≤.5m,5°", "bytes", "query µs", "train s"]
#: Where ``sasse demo`` writes without ``--out``: a fresh ``run-N`` inside it.
DEMO_DIR = "sasse-demo"


def strict_json(obj):
    """``obj`` with every non-finite float replaced by None (JSON has no NaN/Infinity)."""
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if hasattr(obj, "item") and getattr(obj, "ndim", None) == 0:      # numpy scalars
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def format_table(rows) -> str:
    rows = list(rows)
    widths = [max([34] + [len(str(r["method"])) for r in rows]), 8, 8, 9, 10, 9, 8]
    lines = ["  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(HEADERS, widths)))]
    for row in rows:
        cells = []
        for key, fmt in COLUMNS:
            v = row[key]
            if v is None or (isinstance(v, float) and not math.isfinite(v)):
                width = int(fmt.split(">", 1)[1].split(".")[0].rstrip("d,}") or 0) if ">" in fmt else 0
                cells.append("–".rjust(width))                  # not measured
                continue
            cells.append(fmt.format(int(v) if key == "storage_bytes" else v))
        cells[0] = cells[0].ljust(widths[0])
        lines.append("  ".join(cells))
    return "\n".join(lines)


def storage_line(st) -> str:
    """The one storage figure (:func:`sasse.model_io.storage`) as train, info and eval print it."""
    line = (f"storage {st['total']:,} bytes of parameters at {st['dtype']} "
            f"(pose model {st['model']:,} + descriptor {st['descriptor']:,})")
    if st.get("landmarks"):
        line += f", landmark map {st['landmarks']:,} bytes ({st['all']:,} in all)"
    return line


def _check_out_dir(path, force: bool):
    from pathlib import Path

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{p} exists and is not a folder")
    if p.is_dir() and any(p.iterdir()) and not force:
        raise ValueError(f"{p} is not empty; pass --force to write into it (files may be overwritten)")
    return p


def _check_counts(args, *options) -> None:
    """Each of ``options`` (``"--frames"``, ...) must be an integer >= 1; the error names the option."""
    for opt in options:
        v = getattr(args, opt.lstrip("-").replace("-", "_"))
        if v < 1:
            raise ValueError(f"{opt} must be >= 1, got {v}")


def _next_run_dir(parent):
    """Create and return ``parent/run-N`` for the smallest N above every existing run."""
    from pathlib import Path

    parent = Path(parent)
    if parent.exists() and not parent.is_dir():
        raise ValueError(f"{parent} exists and is not a folder; pass --out DIR")
    parent.mkdir(parents=True, exist_ok=True)
    taken = [int(p.name[4:]) for p in parent.glob("run-*") if p.name[4:].isdigit()]
    n = max(taken, default=0) + 1
    while True:
        try:
            (parent / f"run-{n}").mkdir()              # atomic: concurrent runs get distinct folders
            return parent / f"run-{n}"
        except FileExistsError:
            n += 1


def _progress(args) -> bool:
    """Progress bars unless --quiet (and then only on a terminal: sasse.progress)."""
    return not getattr(args, "quiet", False)


def _log(args):
    return (lambda *a, **k: None) if getattr(args, "quiet", False) else \
        (lambda msg: print(msg, file=sys.stderr, flush=True))


def _cmd_demo(args) -> int:
    import shlex
    from pathlib import Path

    from sasse.demo import run_demo, write_report

    _check_counts(args, "--frames", "--sequences", "--jobs")
    created = args.out is None or not Path(args.out).exists()
    out = _check_out_dir(args.out, args.force) if args.out else _next_run_dir(DEMO_DIR)
    out.mkdir(parents=True, exist_ok=True)
    scene = out / "scene" if args.keep_scene else None
    log = _log(args)
    log(f"writing into {out}")
    try:
        res = run_demo(scene_dir=scene, n_sequences=args.sequences, frames=args.frames, seed=args.seed,
                       n_jobs=args.jobs, local=args.features, progress=_progress(args), log=log,
                       scene=args.scene)
    except BaseException:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()                                  # leave nothing behind of a failed run
        raise
    command = "sasse demo " + " ".join(shlex.quote(a) for a in args.argv)
    paths = write_report(res, out, command=command.strip())
    print(format_table(res.rows))
    print(f"\nreport: {paths['report']}  (table: {paths['csv'].name}; figures: "
          + ", ".join(p.name for k, p in paths.items() if k not in ("report", "csv")) + ")")
    if scene is not None:
        print(f"scene: {scene}")
    return 0


def _int_list(text):
    """``"8,16,32"`` -> (8, 16, 32); argparse reports a ValueError as a usage error."""
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected positive integers separated by commas, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers separated by commas, got {text!r}")
    return values


def train_config(args):
    """How ``sasse train`` configures the model (:func:`sasse.workflow.train_plan`):
    ``("fixed", params)`` with --paper or explicit --encoding/--precision/--r/--clusters/
    --decoder/--rotation (the rest from ``sasse.RECOMMENDED``), else ``("select", (budget, space,
    decoder))``: selection under --budget (default ``sasse.selection.DEFAULT_BUDGET``)."""
    from sasse.workflow import train_plan

    seed = getattr(args, "seed", 0)
    if not 0 <= seed <= 2**32 - 1:
        raise ValueError(f"--seed must be in [0, 4294967295], got {seed}")
    return train_plan(paper=args.paper, budget=getattr(args, "budget", None),
                      objective=getattr(args, "objective", "both"), r=args.r, clusters=args.clusters,
                      precision=args.precision, encoding=args.encoding, decoder=args.decoder,
                      rotation=getattr(args, "rotation", None))


def _cmd_train(args) -> int:
    from pathlib import Path

    from sasse.features.descriptor import check_descriptor_name
    from sasse.model_io import check_target
    from sasse.workflow import train

    from sasse.workflow import default_descriptor

    if args.descriptor is not None:      # None: train's default, which follows the landmark source
        check_descriptor_name(args.descriptor)
    out = Path(args.output)
    check_target(out)                    # folder exists and is writable, not a directory / FIFO / device
    if out.exists() and not args.force:
        raise ValueError(f"{out} exists; pass --force to overwrite it")
    mode, plan = train_config(args)
    if args.features is not None:       # the user's own local features: an hloc features.h5
        from sasse.scale.workflow import refuse_store_options

        refuse_store_options("--features", args.scheduler, args.keep_stats, args.store)
        from sasse.datasets import load_dataset
        from sasse.features.hloc import train_with_features
        from sasse.selection import parse_bytes

        res = train_with_features(load_dataset(args.dataset, args.format, skip_missing=args.skip_missing).split("train"),
                                  args.features, out, landmarks=args.landmarks,
                                  budget=None if args.budget is None else parse_bytes(args.budget),
                                  sasse_params=plan if mode == "fixed" else None, seed=args.seed, log=_log(args))
        print(f"{res.path}: {res.file_bytes:,} bytes on disk, {len(res.landmarks):,} landmarks of the user's "
              f"{res.kind.name} (D = {res.kind.dim}{', bits' if res.kind.binary else ''})")
        return 0
    from sasse.scale.workflow import uses_store

    if uses_store(args.scheduler, args.dataset, args.format, args.keep_stats, args.store, args.dedupe,
                  images_dir=args.images, test_list=args.test_list, skip_missing=args.skip_missing):
        from sasse.features.descriptor import make_descriptor
        from sasse.scale.workflow import train_scaled

        name = default_descriptor(args.landmarks) if args.descriptor is None else args.descriptor
        res = train_scaled(args.dataset, out, descriptor=make_descriptor(name, seed=args.seed),
                           scheduler=args.scheduler, store_dir=args.store, fmt=args.format,
                           descriptor_name=name, dtype=args.dtype, keep_stats=args.keep_stats,
                           progress=_progress(args), log=_log(args), dedupe=args.dedupe, images_dir=args.images,
                           test_list=args.test_list, skip_missing=args.skip_missing, landmarks=args.landmarks,
                           map_budget=args.map_budget, seed=args.seed, n_jobs=args.jobs, paper=args.paper,
                           budget=args.budget, objective=args.objective, r=args.r, clusters=args.clusters,
                           precision=args.precision, encoding=args.encoding, decoder=args.decoder,
                           rotation=args.rotation, report=args.report, vlad_sizes=args.vlad_sizes,
                           cache_dir=args.cache)
        print(f"{res['model']}: {res['file_bytes']:,} bytes on disk, {storage_line(res['storage'])}; trained on "
              f"{res['train_images']} images in {res['train_s']:.1f} s; descriptors in {res['store']}")
        return 0
    res = train(args.dataset, out, fmt=args.format, images_dir=args.images, test_list=args.test_list,
                descriptor=args.descriptor, r=args.r, clusters=args.clusters, precision=args.precision,
                encoding=args.encoding, decoder=args.decoder, rotation=args.rotation, paper=args.paper,
                budget=args.budget,
                objective=args.objective, report=args.report, force=args.force, vlad_sizes=args.vlad_sizes,
                n_jobs=args.jobs, cache_dir=args.cache, seed=args.seed, dtype=args.dtype,
                progress=_progress(args), log=_log(args), skip_missing=args.skip_missing,
                landmarks=args.landmarks, map_budget=args.map_budget, dedupe=args.dedupe)
    sel = res.get("selection")
    if sel is not None:
        print(f"selected {sel.reason()}")
    if res.get("map_search"):
        print(res["map_search"])
    print(f"{res['model']}: {res['file_bytes']:,} bytes on disk, {storage_line(res['storage'])}; "
          f"trained on {res['train_images']} images in {res['train_s']:.1f} s")
    return 0


def _refuse_existing_output(args) -> None:
    """``-o FILE`` of update/strip: an existing file is replaced only with --force (without
    -o the model itself is replaced, atomically: that is what the command is for)."""
    from pathlib import Path

    if args.output is not None and Path(args.output).exists() and not args.force:
        raise ValueError(f"{args.output} exists; pass --force to overwrite it")


def _cmd_update(args) -> int:
    from sasse.scale.incremental import update
    from sasse.scale.workflow import connect, resolve_scheduler

    _refuse_existing_output(args)
    _check_counts(args, "--jobs")

    with connect(resolve_scheduler(args.scheduler, 0)) as client:
        res = update(args.model, args.frames, args.output, client=client, progress=_progress(args), log=_log(args),
                     force=args.force, n_jobs=args.jobs)
    print(f"{res['model']}: added {res['added']:,} frames, {res['total']:,} in all (per part "
          + ", ".join(f"{n:,}" for n in res["per_part"]) + ")"
          + (f"; {res['clamped']:,} new poses outside their part's range were clamped" if res["clamped"] else ""))
    m = res["map"]
    if m is not None:
        print(f"  landmark map: {m['landmarks']:,} landmarks selected again from a pool of {m['pool']:,} (was "
              f"{m['pool_before']:,}; {m['pool_new']:,} from the new frames, {m['source']}), "
              f"{m['new_frames_covered']:,} of {m['new_frames']:,} new frames see >= {m['min_per_frame']} of them; "
              f"map sections {m['map_bytes']:,} bytes on disk (headers and padding included) of its budget of "
              f"{m['map_budget']:,}")
    return 0


def _cmd_strip(args) -> int:
    from sasse.scale.incremental import strip

    _refuse_existing_output(args)
    res = strip(args.model, args.output)
    print(f"{res['model']}: {res['before']:,} -> {res['after']:,} bytes ({res['removed']:,} of training "
          f"statistics and landmark pool removed)"
          + (f"; the file did not load with them: {res['damaged']}" if res["damaged"] else ""))
    return 0


def _cmd_eval(args) -> int:
    from sasse.workflow import evaluate

    if args.relative_poses and not args.pgo:
        raise ValueError("--relative-poses needs --pgo")
    plots = _check_out_dir(args.plots, args.force) if args.plots else None
    rows = evaluate(args.model, args.dataset, fmt=args.format, images_dir=args.images, test_list=args.test_list,
                    pgo=args.pgo,
                    relative_poses=args.relative_poses, n_jobs=args.jobs, baselines=args.baselines,
                    plots=plots, progress=_progress(args), cache_dir=args.cache, skip_missing=args.skip_missing,
                    refine=not args.no_refine, dedupe=args.dedupe, warn=lambda msg: print(f"sasse eval: warning: {msg}", file=sys.stderr, flush=True),
                    camera=_core_camera(args.camera))
    if args.json:
        print(json.dumps(strict_json(rows), indent=2, allow_nan=False))
    else:
        print(format_table(rows))
        for row in rows:
            if "median_ms_total" in row:
                from sasse.workflow import STAGES

                print(f"{row['method']}, median ms a query: "
                      + ", ".join(f"{st} {row[f'median_ms_{st}']:.2f}" for st in STAGES))
        if args.baselines:
            print("(query µs: sasse's includes computing the descriptor from the image; the baselines' is the "
                  "prediction from descriptors only)")
    if plots is not None and not args.json:
        print(f"\nfigures: {plots}")
    return 0


def _cmd_render(args) -> int:
    from sasse.datasets.render import render_dataset

    _check_counts(args, "--frames", "--sequences", "--jobs")
    camera = None
    if args.camera is not None:                     # refused before the folder is made
        from sasse.datasets.camera import parse_camera

        camera = parse_camera("--camera", args.camera)
    out = _check_out_dir(args.out, args.force)
    if args.sequences == 1:
        print("sasse render: warning: one sequence is the test split; the training split is empty "
              "(use --sequences 2 or more to train on it)", file=sys.stderr, flush=True)
    render_dataset(out, n_sequences=args.sequences, frames_per_sequence=args.frames, seed=args.seed,
                   n_jobs=args.jobs, progress=_progress(args), scene=args.scene,
                   camera=camera, depth=not args.no_depth)   # cleans up a folder it made
    seqs = f"{args.sequences} sequence{'s' if args.sequences != 1 else ''}"
    what = "colour" if args.no_depth else "colour and depth"
    print(f"{out}: {args.scene}, {seqs} x {args.frames} frames ({what}) in the 7-Scenes layout")
    return 0


def _cmd_info(args) -> int:
    from sasse.model_io import describe

    info = describe(args.model)
    st = info["storage_bytes"]
    print(f"{info['path']}: sasse model, {info['file_bytes']:,} bytes on disk")
    print(f"  d = {info['dim']}, k = {info['parts']}, encoding = {info['encoding']}, b = {info['bits']}, "
          f"decoder {info['decoder']}, rotation {info['rotation']}, L = {info['label_dim']}, weights {info['storage']}, "
          f"descriptor {info['descriptor']}, "
          f"kernel {info['kernel']}")
    print(f"  {'part':>4} {'r':>4} {'W':>10} {'Z':>10} {'biases':>8} {'bounds':>7}")
    for p in info["per_part"]:
        print(f"  {p['part']:>4} {p['r']:>4} {p['W']:>10,} {p['Z']:>10,} {p['biases']:>8,} {p['bounds']:>7,}")
    print(f"  router {st['router']:,} bytes; pose model {st['model']:,} bytes "
          f"(W {st['W']:,}, Z {st['Z']:,}, biases {st['biases']:,}, bounds {st['bounds']:,})")
    print(f"  {storage_line(st)}")
    lw = "7b" if info["rotation"] != "matrix" else "12b"            # L per part (docs/architecture.md)
    print(f"  paper formula 8(k r (d+{lw}) + (k-1)(d+1)) = {info['paper_formula_bytes']:,} bytes at float64; "
          f"{info['paper_formula_at_storage_dtype']:,} at {info['storage']}; file {info['file_bytes']:,}")
    if "STAT" in info["extra_sections"]:
        print(f"  training statistics (STAT) {info['extra_sections']['STAT']:,} bytes: for `sasse update`, not "
              f"needed to localize; `sasse strip` removes them")
    if "LMPL" in info["extra_sections"]:
        print(f"  landmark pool (LMPL) {info['extra_sections']['LMPL']:,} bytes: the candidates the map was "
              f"selected from, for `sasse update`; `sasse strip` removes it")
    if info["update_bytes"]:
        print(f"  sizes: model {info['model_file_bytes']:,} bytes on disk without the sections kept for updates "
              f"(what `sasse strip` writes), file {info['file_bytes']:,} bytes with them")
    if info["extra_sections"]:
        extra = info["extra_sections"]
        print("  optional sections: " + ", ".join(f"{t} {n:,} bytes" for t, n in extra.items()))
    if "LMKS" in info["extra_sections"]:
        from sasse.landmarks.mapfile import LandmarkMapData
        from sasse.model_io import load

        lm = LandmarkMapData.from_model(load(args.model))
        if lm.binary:                   # raw bits of a binary kind (no PQ codebook)
            layout = f"raw bits, {lm.codes.shape[1]} bytes each" + (", the user's own kind" if lm.user_kind else "")
        else:
            m, ks, _ = lm.codebook.shape
            layout = f"PQ {m} x {ks.bit_length() - 1} bits"
        print(f"  landmark map: {len(lm):,} landmarks ({lm.feature}), {layout}, "
              f"{lm.storage_bytes()['total']:,} bytes; camera {lm.intrinsics['model']} "
              f"{lm.intrinsics['width']}x{lm.intrinsics['height']} fx {lm.intrinsics['fx']:g}")
        src = info["metadata"].get("landmark_source") if isinstance(info["metadata"], dict) else None
        print(f"  landmark source: {src.get('source')} ({src.get('reason')})" if isinstance(src, dict)
              else "  landmark source: not recorded in this file")
    sel = info["metadata"].get("selection") if isinstance(info["metadata"], dict) else None
    if isinstance(sel, dict) and "chosen" in sel:
        v = sel.get("validation", {})
        print(f"  selected: {sel['chosen']}, best validation score ({sel.get('objective')}) "
              f"{v.get('score', float('nan')):.3g} of {sel.get('within_budget')} candidates within "
              f"{sel.get('budget_bytes', 0):,} bytes: median {v.get('t_median_m', float('nan')):.3g} m / "
              f"{v.get('R_median_deg', float('nan')):.3g} deg on {sel.get('split')}")
    ms = info["metadata"].get("map_search") if isinstance(info["metadata"], dict) else None
    if isinstance(ms, dict) and "mode" in ms:
        budget = ms.get("budget_bytes", 0)
        acc = ms.get("acceptance")
        acc_text = (f", refined when >= {acc[0]} inliers and inlier ratio >= {acc[1]:g}"
                    if isinstance(acc, list) and len(acc) == 2 else "")
        if ms.get("sasse_budget") is None:
            # the map had a budget of its own (--map-budget, or a fixed configuration's map)
            got = ms.get("map_bytes", 0)
            split = "the map's own budget"
            size = (f"map {got:,} bytes on disk {'within' if got <= budget else 'over'} its budget of "
                    f"{budget:,}")
        else:
            split = f"SASSE part <= {ms['sasse_budget']:,} bytes"
            size = (f"model {info['model_file_bytes']:,} bytes on disk "
                    f"{'within' if info['model_file_bytes'] <= budget else 'over'} the budget of {budget:,}")
        print(f"  map search: candidate mode '{ms['mode']}'{acc_text}, PQ {'x'.join(map(str, ms.get('pq', [])))}, "
              f"{ms.get('landmarks', 0):,} landmarks, {split}; "
              f"{ms.get('val_within_5cm_5deg', float('nan')):.0%} within 5 cm / 5 deg on "
              f"{ms.get('validation_frames')} validation frames; {size}")
    print("  metadata: " + json.dumps(info["metadata"], indent=2, sort_keys=True).replace("\n", "\n  "))
    return 0


def _core_camera(text):
    """The camera of ``--camera 'MODEL W H PARAMS...'`` (None without): CameraError naming the field."""
    if text is None:
        return None
    from sasse._core.camera import Camera

    return Camera.parse(text)


def sasse_options(loc=None, *, refine=True):
    """The query options of the CLI's flags (``--no-refine``: refine False), over the
    model's defaults (``Localizer.default_options``: the map search's candidate mode)."""
    from sasse.localizer import LocalizerOptions

    opts = LocalizerOptions() if loc is None else loc.default_options
    opts.refine = bool(refine)
    return opts


def _cmd_localize(args) -> int:
    import numpy as np

    from sasse.localizer import Localizer
    from sasse.results import check_output, format_for_path, format_results, resolve_convention, write_results

    if args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    fmt = args.format or (format_for_path(args.output) if args.output else "text")
    if args.descriptors is not None and args.images:
        raise ValueError("give images or --descriptors, not both")
    listed = []
    if args.test_list is not None:
        from pathlib import Path

        from sasse.datasets.splits import read_query_list

        base = Path(args.test_list).parent
        listed = [(str(base / name), cam) for name, cam in read_query_list(args.test_list)]
    if args.descriptors is not None and listed:
        raise ValueError("give --test-list or --descriptors, not both")
    if args.descriptors is None and not args.images and not listed:
        raise ValueError("no images given")
    conv = resolve_convention(fmt, args.convention, args.confidence)      # errors before any work
    stream = _output_stream(args.output) if args.output else None
    if args.output and stream is None:
        check_output(args.output, args.force)
    camera = _core_camera(args.camera)
    if args.sequence and args.descriptors is not None:
        raise ValueError("--sequence tracks images: give images, not --descriptors")
    if args.sequence and args.no_refine:
        raise ValueError("--sequence tracks with the landmark map: it cannot be combined with --no-refine")
    loc = Localizer.load(args.model)
    options = sasse_options(loc, refine=not args.no_refine)
    if args.sequence:
        queries = [(p, camera) for p in args.images] + [(p, cam or camera) for p, cam in listed]
        cams = {None if c is None else c.to_string() for _, c in queries}
        if len(cams) > 1:
            raise ValueError(f"--sequence tracks one camera: the images have {len(cams)} different cameras")
        results = loc.track([p for p, _ in queries], camera=queries[0][1], options=options)
        names = [p for p, _ in queries]
    elif args.descriptors is not None:
        from sasse.features.external import load_descriptors

        results = loc.localize(load_descriptors(args.descriptors, loc.model.dim))
        names = [f"{args.descriptors}[{i}]" for i in range(len(results))]
    else:
        queries = [(p, camera) for p in args.images] + [(p, cam or camera) for p, cam in listed]
        from sasse.workflow import localize_images

        results = localize_images(loc, [p for p, _ in queries], [c for _, c in queries], options,
                                  n_jobs=args.jobs)
        names = [p for p, _ in queries]
    poses = np.array([r.pose for r in results]).reshape(-1, 7)
    # the map's confidence where the pose was refined, SASSE's otherwise
    conf = np.array([max(float(r.confidence), 1e-300) if r.refined else r.prior_confidence for r in results])
    conf = conf if args.confidence else None
    if stream is not None:
        _write_stream(args.output, stream, format_results(names, poses, fmt, conv, conf))
        if stream != "stdout":
            print(f"{args.output}: {len(poses)} poses ({fmt}, {conv})")
    elif args.output:
        path = write_results(args.output, names, poses, fmt, conv, conf, force=args.force)
        print(f"{path}: {len(poses)} poses ({fmt}, {conv})")
    else:
        sys.stdout.write(format_results(names, poses, fmt, conv, conf))
    return 0


def _output_stream(path):
    """How ``--output PATH`` is written when it is not a results file to replace atomically:
    ``"stdout"`` / ``"stderr"`` when it is this process's own stream (``/dev/stdout``, also
    when that is redirected to a file), ``"special"`` for another file that is not regular
    (a FIFO, a terminal, ``/dev/null``): written in place, no --force needed, nothing can be
    lost; None for a regular file or a new path (``results.write_results``)."""
    import stat

    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as e:
        raise OSError(e.errno, e.strerror, os.fspath(path)) from None
    for name, stream in (("stdout", sys.stdout), ("stderr", sys.stderr)):
        try:
            if os.path.samestat(st, os.fstat(stream.fileno())):
                return name
        except (OSError, ValueError, AttributeError):
            continue                   # closed or replaced (a test's capture): not this file
    return None if stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode) else "special"


def _write_stream(path, stream, text):
    """Write ``text`` to the ``--output`` ``path`` that :func:`_output_stream` classified;
    an OS error names ``path`` as the user gave it."""
    try:
        if stream in ("stdout", "stderr"):
            f = getattr(sys, stream)
            f.write(text)
            f.flush()
        else:
            with open(path, "w", encoding="utf-8") as f:
                f.write(text)
    except BrokenPipeError:
        raise
    except OSError as e:
        raise OSError(e.errno, e.strerror, os.fspath(path)) from None


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows each option's default (unless its help states it, or it is an off flag or
    None) and keeps the hand-made layout of descriptions."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or not action.option_strings or action.default is None
                or action.default is False or action.default is argparse.SUPPRESS):
            return text
        return text + " (default: %(default)s)"


#: (group, command, one line): ``sasse --help`` and a bare ``sasse`` list them so, in
#: the order a user needs them.
COMMANDS = [
    ("start here", "demo", "render the built-in scene, train, refine with a landmark map, compare with baselines"),
    ("your own scenes", "train", "fit a model on a dataset's training split and save it"),
    ("your own scenes", "eval", "errors of a model on a dataset's test split (with baselines, PGO, figures)"),
    ("your own scenes", "localize", "poses of new images, or of your own descriptors, with a model file"),
    ("your own scenes", "info", "what a model file holds: dimensions, storage, metadata"),
    ("at scale", "update", "add frames to a model trained with --keep-stats, without the old ones"),
    ("at scale", "strip", "remove the sections kept for updates (STAT, LMPL) from a model file, damaged ones too"),
    ("more", "render", "render the demo scene into a folder (7-Scenes layout, colour and depth)"),
    ("more", "experiment", "the paper's experiments and the peer comparison (CSV, PNG, markdown)"),
]


def command_list() -> str:
    lines, group = ["commands:"], None
    width = max(len(c) for _, c, _ in COMMANDS) + 2
    for g, cmd, text in COMMANDS:
        if g != group:
            lines.append(f"  {g}:")
            group = g
        lines.append(f"    {cmd.ljust(width)}{text}")
    return "\n".join(lines)


DESCRIPTION = ("sasse finds the position and orientation of a camera from one image, with a model\n"
               "of a few hundred kilobytes (SASSE, Le et al.).  Datasets: 7-Scenes, Cambridge Landmarks,\n"
               "COLMAP models, kapture folders, or a CSV/JSON list of images and poses (docs/datasets.md).")


class ArgumentParser(argparse.ArgumentParser):
    """argparse with one-line errors: ``sasse train: error: ... (see 'sasse train --help')``
    and exit 2, without the usage block (the CLI's rule: one line, non-zero exit)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``sasse`` argument parser (every option with a help line and its default)."""
    parser = ArgumentParser(
        prog="sasse", formatter_class=HelpFormatter, description=DESCRIPTION + "\n\n" + command_list(),
        epilog="Run 'sasse COMMAND --help' for the options of a command.")
    parser.add_argument("--version", action="version", version=f"sasse {__version__}")
    parser.add_argument("--cmake-dir", action="store_true",
                        help="print the folder of sasseConfig.cmake (for -Dsasse_DIR=) and exit")
    parser.add_argument("--cmake-prefix-path", action="store_true",
                        help="print CMAKE_PREFIX_PATH entries for find_package(sasse) and exit")
    parser.add_argument("--debug", action="store_true",
                        help="show the Python traceback of an error instead of one line")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="command",
                                help="one of the commands listed above")
    summary = {cmd: text for _, cmd, text in COMMANDS}

    def command(name, parents=(), **kw):
        return sub.add_parser(name, parents=list(parents), formatter_class=HelpFormatter,
                              description=kw.pop("description", summary[name][0].upper() + summary[name][1:] + "."),
                              **kw)

    quiet = argparse.ArgumentParser(add_help=False)
    quiet.add_argument("-q", "--quiet", action="store_true",
                       help="no progress bars nor log lines (bars are drawn only on a terminal anyway)")
    images = argparse.ArgumentParser(add_help=False)
    images.add_argument("--max-image-pixels", type=int, metavar="N",
                        help="refuse images of more than N pixels (default 100,000,000; env SASSE_MAX_IMAGE_PIXELS)")
    dataset = argparse.ArgumentParser(add_help=False)
    dataset.add_argument("--skip-missing", action="store_true",
                         help="leave out frames whose image is missing (a warning each) instead of failing")
    dataset.add_argument("--dedupe", action="store_true",
                         help="COLMAP and kapture: keep the first of duplicate records (a warning) instead of failing")
    from sasse.datasets import FORMATS
    from sasse.features.descriptor import DESCRIPTORS

    def dataset_options(p):
        p.add_argument("--format", default="auto", choices=FORMATS,
                       help="dataset format; auto recognizes each by its files (docs/datasets.md)")
        p.add_argument("--images", metavar="DIR",
                       help="COLMAP only: the folder the model's image names are relative to (default: "
                            "images/ in, beside or above the model folder)")
        p.add_argument("--test-list", metavar="FILE",
                       help="COLMAP and single kapture folders: image names of the test split, one per line "
                            "(hloc's query lists work); default: every 8th image in name order")

    demo = command("demo", [quiet],
                   description="Render the built-in scene with depth, extract descriptors, fit sasse and the "
                               "baselines, build a\nlandmark map in the same model file and localize the test "
                               "images with it (the 'sasse + landmarks' row);\nprint the table and write "
                               "report.md, results.csv and PNG figures.")
    demo.add_argument("--scene", default="room", choices=["room", "hall"],
                      help="built-in scene: room (6 x 5 m) or hall (24 x 12 m, turning cameras)")
    demo.add_argument("--sequences", type=int, default=4, help="rendered sequences (the last is the test)")
    demo.add_argument("--frames", type=int, default=200, help="frames per sequence (30 Hz)")
    demo.add_argument("--seed", type=int, default=0, help="seed of the scene, the features and the fits")
    demo.add_argument("--jobs", type=int, default=2, help="processes for rendering and feature extraction")
    demo.add_argument("--features", default="rootsift-map", choices=["rootsift-map", "sift", "rootsift", "orb"],
                      help="local features of the VLAD descriptors (rootsift-map: the landmark map's own, one "
                           "extraction per image for both; another kind adds the map's extraction)")
    demo.add_argument("--out", metavar="DIR",
                      help=f"folder of the report, table and figures (default: a new {DEMO_DIR}/run-N)")
    demo.add_argument("--force", action="store_true", help="allow --out to be a non-empty folder")
    demo.add_argument("--keep-scene", action="store_true",
                      help="keep the rendered images in OUT/scene (default: a temporary folder, deleted; "
                           "the default scene takes about 370 MB)")
    demo.set_defaults(func=_cmd_demo)

    from sasse.codec import DECODERS, ENCODINGS, ROTATIONS
    from sasse.estimator import PAPER, RECOMMENDED
    from sasse.selection import DEFAULT_BUDGET, OBJECTIVES, VLAD_SIZES

    def _cfg(c):
        return ", ".join(f"{k} {v}" for k, v in c.items())

    tr = command("train", [quiet, images, dataset])
    tr.add_argument("dataset", help="a dataset folder (7-Scenes, Cambridge, COLMAP, kapture) or a .csv/.json "
                                    "image list")
    tr.add_argument("-o", "--output", required=True, metavar="MODEL",
                    help="model file to write (required; see --force)")
    dataset_options(tr)
    tr.add_argument("--descriptor", default=None, metavar="NAME",
                    help="image descriptor: aggregation (VLAD or Fisher vector) of local features, one of "
                         f"{', '.join(DESCRIPTORS)}; or a preset: 'fast' (ORB-VLAD on the image shrunk to 1/4, "
                         "about 1-2 ms a 640 x 480 query on one core; docs/results.md); stored in the model, "
                         "so localize computes the same (default: vlad-rootsift-map with --landmarks, the map's "
                         "own RootSIFT, so that a query extracts its features once; else vlad-rootsift)")
    tr.add_argument("--budget", metavar="SIZE",
                    help="select the configuration (encoding, b, r, k, cluster space, VLAD K) with the best "
                         "validation score whose model file fits SIZE bytes on disk (header, sections and "
                         "metadata included; with --landmarks the map too), e.g. 200KB or 1.5MB, on validation "
                         "frames carved from the training sequences (never the test split); without --budget, "
                         f"--paper or explicit options below, the default budget {DEFAULT_BUDGET:,} bytes "
                         "applies; with explicit options the search keeps them fixed")
    tr.add_argument("--objective", default="both", choices=OBJECTIVES,
                    help="selection score on the validation frames: both = median of t/t_ref * R/R_ref, or "
                         "the median translation or rotation error alone (t_ref, R_ref: the mean pose's)")
    tr.add_argument("--vlad-sizes", metavar="K,K,...", type=_int_list,
                    help="VLAD codebook sizes the selection tries with a VLAD descriptor (default "
                         f"{','.join(map(str, VLAD_SIZES))}; a fixed configuration uses 8)")
    tr.add_argument("--report", metavar="CSV", help="write every candidate of the selection, with its "
                                                     "validation errors and bytes, to CSV (default: none)")
    tr.add_argument("--paper", action="store_true",
                    help=f"the paper's configuration ({_cfg(PAPER)}), fixed; explicit options below override "
                         f"it.  Explicit options alone fix the configuration, the rest from the recommended "
                         f"one ({_cfg(RECOMMENDED)})")
    tr.add_argument("--r", type=int, help="embedding size r (default: from the configuration)")
    tr.add_argument("--clusters", type=int, help="parts k (default: from the configuration)")
    tr.add_argument("--precision", type=int,
                    help="bits per pose component, thresholds for thermometer (default: from the configuration)")
    tr.add_argument("--encoding", choices=ENCODINGS, help="label encoding (default: from the configuration)")
    tr.add_argument("--decoder", choices=DECODERS,
                    help="'range' decodes ieee words inside the training range (for gray and thermometer every "
                         "word is in range, so it equals 'sign') (default: from the configuration)")
    tr.add_argument("--rotation", choices=ROTATIONS,
                    help="rotation regressed as: the canonical quaternion (the paper), the quaternion aligned to "
                         "each part's mean rotation ('hemisphere'), or the 9 rotation-matrix entries projected "
                         "onto SO(3) ('matrix') (default: quaternion)")
    tr.add_argument("--dtype", default="float16", choices=["float16", "float32"], help="weight storage")
    tr.add_argument("--jobs", type=int, default=2, help="processes for feature extraction")
    tr.add_argument("--cache", metavar="DIR", help="folder of the feature cache (default: no cache)")
    tr.add_argument("--seed", type=int, default=0, help="seed of the descriptor codebook and the fit")
    tr.add_argument("--force", action="store_true", help="overwrite an existing model file")
    tr.add_argument("--landmarks", default="auto", choices=["auto", "depth", "sfm", "triangulate", "none"],
                    help="the landmark map that refines the pose (default auto: depth images if every "
                         "training frame has one, else the 3-D points of a COLMAP model, else triangulation "
                         "from the training poses, else no map; the choice and its reason are logged and "
                         "stored; none: SASSE alone)")
    tr.add_argument("--features", metavar="FEATURES.h5",
                    help="the user's own local features in hloc's features.h5 layout (a group per training "
                         "image name with keypoints, descriptors D x n, image_size; needs h5py): the VLAD and "
                         "the landmark map are built from them, and queries must give features of that kind; "
                         "with --budget the whole file fits it on disk (default: sasse extracts its own)")
    tr.add_argument("--map-budget", metavar="BYTES",
                    help="with --landmarks: bytes on disk of the landmark map's sections, e.g. 128KB (a fixed "
                         "split: the SASSE part gets --budget minus this); the landmark count and PQ size are "
                         "chosen on validation frames of the training sequences (default: with a selected "
                         "configuration the map search splits --budget itself; with a fixed one, 2,000 "
                         "landmarks, PQ 16 x 6 bits)")
    tr.add_argument("--scheduler", default="auto", metavar="auto|none|local|tcp://HOST:8786",
                    help="Dask scheduler of the extraction and the out-of-core fit (docs/cluster.md): none in "
                         "this process, local a LocalCluster, or a scheduler address; auto is local above "
                         "50,000 training images, none below")
    tr.add_argument("--keep-stats", action="store_true",
                    help="store the training statistics in the model (STAT section) for `sasse update`")
    tr.add_argument("--store", metavar="DIR", help="descriptor store of --scheduler/--keep-stats runs "
                                                   "(default OUTPUT.store; an interrupted run resumes from it)")
    tr.set_defaults(func=_cmd_train)

    ev = command("eval", [quiet, images, dataset])
    ev.add_argument("model", help="a model file written by 'sasse train'")
    ev.add_argument("dataset", help="the dataset folder or .csv/.json list; its test split is evaluated")
    dataset_options(ev)
    ev.add_argument("--pgo", action="store_true",
                    help="also refine with sliding-window PGO on each sequence's vo.txt")
    ev.add_argument("--relative-poses", metavar="FILE",
                    help="VO for --pgo: lines 'sequence frame qw qx qy qz tx ty tz' (default: "
                         "each sequence folder's vo.txt)")
    ev.add_argument("--baselines", action="store_true",
                    help="also fit mean pose, random pose, top-1 and top-3 interpolated retrieval and direct "
                         "ridge on the training split, with the model's own descriptor, and print them next to "
                         "sasse")
    ev.add_argument("--plots", metavar="DIR",
                    help="write the error CDFs, top-down trajectory and errors-along-sequence PNGs into DIR "
                         "(default: no figures)")
    ev.add_argument("--force", action="store_true", help="allow --plots to be a non-empty folder")
    ev.add_argument("--json", action="store_true", help="print the rows as JSON")
    ev.add_argument("--no-refine", action="store_true",
                    help="when the model has a landmark map, do not add the refined 'sasse + landmarks' row "
                         "(default: add it)")
    ev.add_argument("--camera", metavar="'MODEL W H PARAMS...'",
                    help="the test images' camera in COLMAP's syntax (default: the cameras of an hloc query "
                         "list given as --test-list, else the mapping camera)")
    ev.add_argument("--jobs", type=int, default=2, help="processes for feature extraction")
    ev.add_argument("--cache", metavar="DIR", help="folder of the feature cache, as for train (default: no cache)")
    ev.set_defaults(func=_cmd_eval)

    from sasse.results import CONVENTIONS, RESULT_FORMATS

    loc = command("localize", [images], description=(
        "Poses of images (or of descriptors computed elsewhere) with a model file.\n"
        "Without --output the poses are printed as a table: 'image qw qx qy qz tx ty tz', camera-to-world\n"
        "quaternion and camera centre in metres.  --output writes a file for other tools, e.g. hloc's\n"
        "'name qw qx qy qz tx ty tz' world-to-camera lines (--format hloc)."))
    loc.add_argument("model", help="a model file written by 'sasse train'")
    loc.add_argument("images", nargs="*", help="image files; each name is written as given (before or after "
                                               "the options)")
    loc.add_argument("--descriptors", metavar="X.npy",
                     help="(n, d) float array (.npy, or .npz with one array or an 'X' member) of descriptors "
                          "computed elsewhere, instead of images (default: compute them from the images)")
    loc.add_argument("--output", metavar="FILE", help="write the poses to FILE, atomically; a FIFO, /dev/stdout or another "
                                                    "non-regular file is written in place (default: print them)")
    loc.add_argument("--format", choices=RESULT_FORMATS,
                     help="hloc: 'name qw qx qy qz tx ty tz' lines as hloc writes and reads; json; csv; text: "
                          "the printed table (default: from the --output suffix, .json, .csv, else hloc; "
                          "text when printing)")
    loc.add_argument("--convention", choices=CONVENTIONS,
                     help="world-to-camera (COLMAP, hloc, kapture: x_cam = R x_world + t) or camera-to-world "
                          "(the library's: rotation to world, t = camera centre) (default: world-to-camera "
                          "for hloc, which is defined so, camera-to-world otherwise)")
    loc.add_argument("--confidence", action="store_true",
                     help="append each pose's confidence in (0, 1] (higher = more trustworthy; not in hloc)")
    loc.add_argument("--force", action="store_true", help="overwrite an existing --output file")
    loc.add_argument("--no-refine", action="store_true",
                     help="keep SASSE's poses when the model has a landmark map (default: refine with it)")
    loc.add_argument("--sequence", action="store_true",
                     help="the images are one sequence, in order: each frame's prior is the previous refined "
                          "pose (Localizer.track), relocalizing globally when tracking is lost")
    loc.add_argument("--camera", metavar="'MODEL W H PARAMS...'",
                     help="the query images' camera in COLMAP's syntax, e.g. 'PINHOLE 800 600 fx fy cx cy' "
                          "(default: the mapping camera; an image of another size is refused)")
    loc.add_argument("--test-list", metavar="FILE",
                     help="an hloc query list: lines 'name' or 'name MODEL W H PARAMS...' (the image's own "
                          "camera), names relative to the list's folder; localized after the IMAGES (default: none)")
    loc.add_argument("--jobs", type=int, default=1, help="processes for feature extraction")
    loc.set_defaults(func=_cmd_localize)

    info = command("info")
    info.add_argument("model", help="a model file")
    info.set_defaults(func=_cmd_info)

    up = command("update", [quiet])
    up.add_argument("model", help="a model file written by 'sasse train --keep-stats'")
    up.add_argument("frames", help="a descriptor store (with poses) or a dataset folder (its training split)")
    up.add_argument("-o", "--output", help="model file to write (default: the model, replaced atomically)")
    up.add_argument("--scheduler", default="none", metavar="none|local|tcp://HOST:8786",
                    help="Dask scheduler of the new frames' extraction and statistics (docs/cluster.md)")
    up.add_argument("--jobs", type=int, default=1, help="processes for the new frames' landmark-map features")
    up.add_argument("--force", action="store_true",
                    help="overwrite an existing -o file, and merge frames the checks refuse: of another scene, "
                         "described with another descriptor or codebook, or that the landmark map cannot take "
                         "(a store, a model without its landmark pool, another camera, no landmark source: the "
                         "map is kept as it is)")
    up.set_defaults(func=_cmd_update)
    stp = command("strip")
    stp.add_argument("model", help="a model file")
    stp.add_argument("-o", "--output", help="model file to write (default: the model, replaced atomically)")
    stp.add_argument("--force", action="store_true", help="overwrite an existing -o file")
    stp.set_defaults(func=_cmd_strip)

    render = command("render", [quiet])
    render.add_argument("out", help="output folder (created; see --force)")
    render.add_argument("--scene", default="room", choices=["room", "hall"],
                        help="built-in scene: room (6 x 5 m) or hall (24 x 12 m, turning cameras)")
    render.add_argument("--frames", type=int, default=250, help="frames per sequence (30 Hz)")
    render.add_argument("--sequences", type=int, default=4, help="sequences (the last quarter are the test split)")
    render.add_argument("--seed", type=int, default=0, help="seed of the room, the trajectories and the noise")
    render.add_argument("--jobs", type=int, default=2, help="rendering processes (the output is the same)")
    render.add_argument("--force", action="store_true", help="allow a non-empty output folder")
    render.add_argument("--no-depth", action="store_true",
                        help="leave out the depth images (default: a frame-XXXXXX.depth.png beside every colour "
                             "image, uint16 millimetres, as 7-Scenes has them; the landmark map is built from them)")
    render.add_argument("--camera", metavar='"MODEL W H PARAMS..."', default=None,
                        help="render through this camera (COLMAP syntax: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, "
                             "RADIAL, OPENCV; written to camera.txt); default: the built-in 640 x 480 pinhole")
    render.set_defaults(func=_cmd_render)

    from sasse.experiments.cli import add_parser as add_experiment_parser

    add_experiment_parser(sub, formatter_class=HelpFormatter)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    raise_if_interrupted()                              # a Ctrl-C that an import swallowed
    args, extra = parser.parse_known_args(argv)
    if extra and getattr(args, "command", None) == "localize" and not any(e.startswith("-") for e in extra):
        args.images = list(args.images) + extra         # images after the options
    elif extra:
        parser.error("unrecognized arguments: " + " ".join(extra))
    args.argv = list(sys.argv[2:] if argv is None else argv[1:])
    if args.cmake_dir or args.cmake_prefix_path:
        from sasse import cmake

        print(cmake.cmake_dir() if args.cmake_dir else cmake.cmake_prefix_path())
        return 0
    if args.command is None:
        parser.print_usage(sys.stderr)
        print("\n" + command_list() + "\n", file=sys.stderr)
        parser.exit(2, "sasse: error: a command is required (see the list above; 'sasse --help' for more)\n")
    return run_command(args)


def _one_line(e) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def run_command(args) -> int:
    """The one top-level handler (module docstring): exit 0, 2 (bad input), 130
    (interrupted) or 1 (a bug)."""
    import warnings

    name = f"sasse {args.command}"
    old_show = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"{name}: warning: {_one_line(message)}", file=sys.stderr, flush=True)

    if not args.debug:
        warnings.showwarning = show
    try:
        if getattr(args, "max_image_pixels", None) is not None:
            if args.max_image_pixels < 1:
                raise ValueError(f"--max-image-pixels must be >= 1, got {args.max_image_pixels}")
            os.environ["SASSE_MAX_IMAGE_PIXELS"] = str(args.max_image_pixels)   # seen by worker processes too
        return args.func(args)
    except KeyboardInterrupt:
        if args.debug:
            raise
        return interrupted(name)
    except BrokenPipeError:               # `sasse info m.sasse | head`: the reader left; say nothing
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())           # no second error when Python flushes stdout
        return 141                                      # 128 + SIGPIPE, as a shell reports it
    except (ValueError, OSError) as e:    # bad input or an OS error: one line, no traceback
        if args.debug:
            raise
        if caused_by_interrupt(e):        # a cleanup that failed while a Ctrl-C unwound
            return interrupted(name)
        if isinstance(e, OSError) and e.filename is not None and e.strerror:
            msg = f"{e.filename}: {e.strerror}"
        else:
            msg = _one_line(e)
        print(f"{name}: error: {msg}", file=sys.stderr, flush=True)
        return 2
    except (MemoryError, ImportError) as e:
        from sasse.scale import MissingExtraError
        from sasse.scale.memory import InsufficientMemoryError

        if args.debug or not isinstance(e, (MissingExtraError, InsufficientMemoryError)):
            return _internal_error(name, e, args.debug)
        print(f"{name}: error: {_one_line(e)}", file=sys.stderr, flush=True)
        return 2
    except Exception as e:                # a bug: one line asking for a report
        return _internal_error(name, e, args.debug)
    finally:
        warnings.showwarning = old_show


def _internal_error(name, e, debug) -> int:
    if debug:
        raise e
    if caused_by_interrupt(e):            # e.g. a RuntimeError wrapping a Ctrl-C in an import
        return interrupted(name)
    print(f"{name}: internal error ({type(e).__name__}: {_one_line(e)}). This is a bug in sasse "
          f"{__version__}: please report it with the command line; --debug shows the traceback.",
          file=sys.stderr, flush=True)
    return 1


if __name__ == "__main__":
    sys.exit(main())
