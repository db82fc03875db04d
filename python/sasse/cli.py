"""The ``sasse`` command.  Parsing and printing only; the work is in the library."""
from __future__ import annotations

import argparse
import json
import sys

from sasse import __version__

COLUMNS = [("method", "{}"), ("median_t_m", "{:>8.3f}"), ("median_r_deg", "{:>8.2f}"),
           ("within_0.5m_5deg", "{:>9.1%}"), ("storage_bytes", "{:>10,d}"), ("query_us", "{:>9.1f}"),
           ("train_s", "{:>8.2f}")]
HEADERS = ["method", "med t m", "med r °", "≤.5m,5°", "bytes", "query µs", "train s"]
#: Where ``sasse demo`` writes without ``--out``: a fresh ``run-N`` inside it.
DEMO_DIR = "sasse-demo"


def format_table(rows) -> str:
    rows = list(rows)
    widths = [max([34] + [len(str(r["method"])) for r in rows]), 8, 8, 9, 10, 9, 8]
    lines = ["  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(HEADERS, widths)))]
    for row in rows:
        cells = []
        for key, fmt in COLUMNS:
            v = row[key]
            cells.append(fmt.format(int(v) if key == "storage_bytes" else v))
        cells[0] = cells[0].ljust(widths[0])
        lines.append("  ".join(cells))
    return "\n".join(lines)


def _check_out_dir(path, force: bool):
    from pathlib import Path

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{p} exists and is not a folder")
    if p.is_dir() and any(p.iterdir()) and not force:
        raise ValueError(f"{p} is not empty; pass --force to write into it (files may be overwritten)")
    return p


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

    created = args.out is None or not Path(args.out).exists()
    out = _check_out_dir(args.out, args.force) if args.out else _next_run_dir(DEMO_DIR)
    out.mkdir(parents=True, exist_ok=True)
    scene = out / "scene" if args.keep_scene else None
    log = _log(args)
    log(f"writing into {out}")
    try:
        res = run_demo(scene_dir=scene, n_sequences=args.sequences, frames=args.frames, seed=args.seed,
                       n_jobs=args.jobs, local=args.features, progress=_progress(args), log=log)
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


def train_config(args) -> dict:
    """SASSE parameters of ``sasse train``: the recommended configuration
    (``sasse.RECOMMENDED``), or the paper's with ``--paper``; any of --encoding,
    --precision, --r, --clusters, --decoder given explicitly overrides it."""
    from sasse.estimator import PAPER, RECOMMENDED

    cfg = dict(PAPER if args.paper else RECOMMENDED)
    for key, arg in (("encoding", "encoding"), ("precision", "precision"), ("r", "r"),
                     ("n_clusters", "clusters"), ("decoder", "decoder")):
        if getattr(args, arg) is not None:
            cfg[key] = getattr(args, arg)
    return cfg


def _cmd_train(args) -> int:
    from pathlib import Path

    from sasse.workflow import train

    out = Path(args.output)
    if out.exists() and not args.force:
        raise ValueError(f"{out} exists; pass --force to overwrite it")
    cfg = train_config(args)
    from sasse.scale.workflow import uses_store

    if uses_store(args.scheduler, args.dataset, args.format, args.keep_stats, args.store):
        from sasse.estimator import SASSE
        from sasse.features.descriptor import make_descriptor
        from sasse.scale.workflow import train_scaled

        res = train_scaled(args.dataset, out, estimator=SASSE(random_state=args.seed, **cfg),
                           descriptor=make_descriptor(args.descriptor, 1000, args.seed), scheduler=args.scheduler,
                           store_dir=args.store, fmt=args.format, descriptor_name=args.descriptor, dtype=args.dtype, keep_stats=args.keep_stats,
                           progress=_progress(args), log=_log(args))
        print(f"{res['model']}: {res['file_bytes']:,} bytes ({res['storage_bytes']:,} of parameters incl. the "
              f"descriptor), trained on {res['train_images']} images in {res['train_s']:.1f} s; "
              f"descriptors in {res['store']}")
        return 0
    res = train(args.dataset, out, fmt=args.format, descriptor=args.descriptor, r=cfg["r"],
                clusters=cfg["n_clusters"], precision=cfg["precision"], encoding=cfg["encoding"],
                decoder=cfg["decoder"], n_jobs=args.jobs, cache_dir=args.cache, seed=args.seed, dtype=args.dtype,
                progress=_progress(args), log=_log(args))
    print(f"{res['model']}: {res['file_bytes']:,} bytes ({res['storage_bytes']:,} of parameters incl. the "
          f"descriptor), trained on {res['train_images']} images in {res['train_s']:.1f} s")
    return 0


def _cmd_update(args) -> int:
    from sasse.scale.incremental import update
    from sasse.scale.workflow import connect, resolve_scheduler

    with connect(resolve_scheduler(args.scheduler, 0)) as client:
        res = update(args.model, args.frames, args.output, client=client, progress=_progress(args), log=_log(args))
    print(f"{res['model']}: added {res['added']:,} frames, {res['total']:,} in all (per part "
          + ", ".join(f"{n:,}" for n in res["per_part"]) + ")"
          + (f"; {res['clamped']:,} new poses outside their part's range were clamped" if res["clamped"] else ""))
    return 0


def _cmd_strip(args) -> int:
    from sasse.scale.incremental import strip

    res = strip(args.model, args.output)
    print(f"{res['model']}: {res['before']:,} -> {res['after']:,} bytes ({res['removed']:,} of training "
          f"statistics removed)")
    return 0


def _cmd_eval(args) -> int:
    from sasse.workflow import evaluate

    if args.relative_poses and not args.pgo:
        raise ValueError("--relative-poses needs --pgo")
    plots = _check_out_dir(args.plots, args.force) if args.plots else None
    rows = evaluate(args.model, args.dataset, fmt=args.format, pgo=args.pgo,
                    relative_poses=args.relative_poses, n_jobs=args.jobs, baselines=args.baselines,
                    plots=plots, progress=_progress(args))
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(format_table(rows))
        if args.baselines:
            print("(query µs: sasse's includes computing the descriptor from the image; the baselines' is the "
                  "prediction from descriptors only)")
    if plots is not None and not args.json:
        print(f"\nfigures: {plots}")
    return 0


def _cmd_render(args) -> int:
    from sasse.datasets.render import render_dataset

    out = _check_out_dir(args.out, args.force)
    render_dataset(out, n_sequences=args.sequences, frames_per_sequence=args.frames, seed=args.seed,
                   n_jobs=args.jobs, progress=_progress(args))
    print(f"{out}: {args.sequences} sequences x {args.frames} frames in the 7-Scenes layout")
    return 0


def _cmd_info(args) -> int:
    from sasse.model_io import describe

    info = describe(args.model)
    st = info["storage_bytes"]
    print(f"{info['path']}: sasse model, {info['file_bytes']:,} bytes on disk")
    print(f"  d = {info['dim']}, k = {info['parts']}, encoding = {info['encoding']}, b = {info['bits']}, "
          f"decoder {info['decoder']}, L = {info['label_dim']}, weights {info['storage']}, "
          f"descriptor {info['descriptor']}, "
          f"kernel {info['kernel']}")
    print(f"  {'part':>4} {'r':>4} {'W':>10} {'Z':>10} {'biases':>8} {'bounds':>7}")
    for p in info["per_part"]:
        print(f"  {p['part']:>4} {p['r']:>4} {p['W']:>10,} {p['Z']:>10,} {p['biases']:>8,} {p['bounds']:>7,}")
    print(f"  router {st['router']:,} bytes; total {st['total']:,} bytes "
          f"(W {st['W']:,}, Z {st['Z']:,}, biases {st['biases']:,}, bounds {st['bounds']:,})")
    print(f"  paper formula 8(k r (d+7b) + (k-1)(d+1)) = {info['paper_formula_bytes']:,} bytes at float64; "
          f"{info['paper_formula_at_storage_dtype']:,} at {info['storage']}; file {info['file_bytes']:,}")
    if "STAT" in info["extra_sections"]:
        print(f"  training statistics (STAT) {info['extra_sections']['STAT']:,} bytes: for `sasse update`, not "
              f"needed to localize; `sasse strip` removes them")
    if info["extra_sections"]:
        extra = info["extra_sections"]
        print("  optional sections: " + ", ".join(f"{t} {n:,} bytes" for t, n in extra.items())
              + f"; pose model + sections {st['total'] + sum(extra.values()):,} bytes")
    print("  metadata: " + json.dumps(info["metadata"], indent=2, sort_keys=True).replace("\n", "\n  "))
    return 0


def _cmd_localize(args) -> int:
    from sasse.localizer import Localizer

    loc = Localizer.load(args.model)
    if args.descriptors is not None:
        if args.images:
            raise ValueError("give images or --descriptors, not both")
        poses, conf = loc.localize_descriptors_with_confidence(args.descriptors)
        names = [f"{args.descriptors}[{i}]" for i in range(len(poses))]
    else:
        if not args.images:
            raise ValueError("no images given")
        poses, conf = loc.localize_batch_with_confidence(args.images, n_jobs=args.jobs, progress=False)
        names = args.images
    print("# image qw qx qy qz tx ty tz" + (" confidence" if args.confidence else ""))
    for name, p, c in zip(names, poses, conf):
        print(name, " ".join(f"{v:.6f}" for v in p) + (f" {c:.4f}" if args.confidence else ""))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="sasse", description=__doc__)
    parser.add_argument("--version", action="version", version=f"sasse {__version__}")
    parser.add_argument("--cmake-dir", action="store_true",
                        help="print the folder of sasseConfig.cmake (for -Dsasse_DIR=) and exit")
    parser.add_argument("--cmake-prefix-path", action="store_true",
                        help="print CMAKE_PREFIX_PATH entries for find_package(sasse) and exit")
    sub = parser.add_subparsers(dest="command")
    quiet = argparse.ArgumentParser(add_help=False)
    quiet.add_argument("-q", "--quiet", action="store_true",
                       help="no progress bars nor log lines (bars are drawn only on a terminal anyway)")
    demo = sub.add_parser("demo", parents=[quiet],
                          help="render the built-in scene, train, evaluate, compare with baselines",
                          description="Render the built-in scene, extract descriptors, fit sasse and the "
                                      "baselines, evaluate; print the table and write report.md, "
                                      "results.csv and PNG figures.")
    demo.add_argument("--sequences", type=int, default=4, help="rendered sequences (the last is the test)")
    demo.add_argument("--frames", type=int, default=250, help="frames per sequence (30 Hz)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--jobs", type=int, default=2, help="processes for rendering and feature extraction")
    demo.add_argument("--features", default="rootsift", choices=["sift", "rootsift", "orb"])
    demo.add_argument("--out", metavar="DIR",
                      help=f"folder of the report, table and figures (default: a new {DEMO_DIR}/run-N)")
    demo.add_argument("--force", action="store_true", help="allow --out to be a non-empty folder")
    demo.add_argument("--keep-scene", action="store_true",
                      help="keep the rendered images in OUT/scene (default: a temporary folder, deleted; "
                           "the default scene takes about 370 MB)")
    demo.set_defaults(func=_cmd_demo)
    render = sub.add_parser("render", parents=[quiet], help="render the demo scene into a folder (7-Scenes layout)")
    render.add_argument("out")
    render.add_argument("--frames", type=int, default=250, help="frames per sequence (30 Hz)")
    render.add_argument("--sequences", type=int, default=4)
    render.add_argument("--seed", type=int, default=0)
    render.add_argument("--jobs", type=int, default=2, help="rendering processes (the output is the same)")
    render.add_argument("--force", action="store_true", help="allow a non-empty output folder")
    render.set_defaults(func=_cmd_render)
    from sasse.datasets import FORMATS
    from sasse.features.descriptor import DESCRIPTORS

    tr = sub.add_parser("train", parents=[quiet], help="fit a model on a dataset's training split and save it")
    tr.add_argument("dataset", help="7-Scenes or Cambridge scene folder, or a .csv/.json image list")
    tr.add_argument("-o", "--output", required=True, help="model file to write")
    tr.add_argument("--format", default="auto", choices=FORMATS)
    tr.add_argument("--descriptor", default="vlad-rootsift", choices=DESCRIPTORS)
    from sasse.codec import ENCODINGS
    from sasse.decoding import DECODERS
    from sasse.estimator import PAPER, RECOMMENDED

    def _cfg(c):
        return ", ".join(f"{k} {v}" for k, v in c.items())

    tr.add_argument("--paper", action="store_true",
                    help=f"the paper's configuration ({_cfg(PAPER)}) instead of the recommended one "
                         f"({_cfg(RECOMMENDED)}); the options below override either")
    tr.add_argument("--r", type=int, help="embedding size")
    tr.add_argument("--clusters", type=int, help="parts k")
    tr.add_argument("--precision", type=int, help="bits per pose component (thermometer: thresholds)")
    tr.add_argument("--encoding", choices=ENCODINGS)
    tr.add_argument("--decoder", choices=DECODERS, help="ieee only: 'range' decodes inside the training range")
    tr.add_argument("--dtype", default="float16", choices=["float16", "float32"], help="weight storage")
    tr.add_argument("--jobs", type=int, default=2, help="processes for feature extraction")
    tr.add_argument("--cache", help="folder of the feature cache")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--force", action="store_true", help="overwrite an existing model file")
    tr.add_argument("--scheduler", default="auto", metavar="auto|none|local|tcp://HOST:8786",
                    help="Dask scheduler of the extraction and the out-of-core fit (docs/cluster.md): none in "
                         "this process, local a LocalCluster, or a scheduler address; auto is local above "
                         "50,000 training images, none below")
    tr.add_argument("--keep-stats", action="store_true",
                    help="store the training statistics in the model (STAT section) for `sasse update`")
    tr.add_argument("--store", metavar="DIR", help="descriptor store of --scheduler/--keep-stats runs "
                                                   "(default OUTPUT.store; an interrupted run resumes from it)")
    tr.set_defaults(func=_cmd_train)
    up = sub.add_parser("update", parents=[quiet], help="add frames to a model trained with --keep-stats")
    up.add_argument("model")
    up.add_argument("frames", help="a descriptor store (with poses) or a dataset folder (its training split)")
    up.add_argument("-o", "--output", help="model file to write (default: the model, replaced atomically)")
    up.add_argument("--scheduler", default="none", metavar="none|local|tcp://HOST:8786",
                    help="Dask scheduler of the new frames' extraction and statistics (docs/cluster.md)")
    up.set_defaults(func=_cmd_update)
    stp = sub.add_parser("strip", help="remove the training statistics (STAT) from a model file")
    stp.add_argument("model")
    stp.add_argument("-o", "--output", help="model file to write (default: the model, replaced atomically)")
    stp.set_defaults(func=_cmd_strip)
    ev = sub.add_parser("eval", parents=[quiet], help="errors of a model on a dataset's test split")
    ev.add_argument("model")
    ev.add_argument("dataset")
    ev.add_argument("--format", default="auto", choices=FORMATS)
    ev.add_argument("--pgo", action="store_true",
                    help="also refine with sliding-window PGO on each sequence's vo.txt")
    ev.add_argument("--relative-poses", metavar="FILE",
                    help="VO for --pgo: lines 'sequence frame qw qx qy qz tx ty tz' (default: "
                         "each sequence folder's vo.txt)")
    ev.add_argument("--baselines", action="store_true",
                    help="also fit mean pose, random pose, top-1 retrieval and direct ridge on the training "
                         "split, with the model's own descriptor, and print them next to sasse")
    ev.add_argument("--plots", metavar="DIR",
                    help="write the error CDFs, top-down trajectory and errors-along-sequence PNGs into DIR")
    ev.add_argument("--force", action="store_true", help="allow --plots to be a non-empty folder")
    ev.add_argument("--json", action="store_true", help="print the rows as JSON")
    ev.add_argument("--jobs", type=int, default=2)
    ev.set_defaults(func=_cmd_eval)
    info = sub.add_parser("info", help="dimensions, storage breakdown and metadata of a model file")
    info.add_argument("model")
    info.set_defaults(func=_cmd_info)
    loc = sub.add_parser("localize", help="poses of images (or of user descriptors) with a model file")
    loc.add_argument("model")
    loc.add_argument("images", nargs="*", help="image files")
    loc.add_argument("--descriptors", metavar="X.npy",
                     help="(n, d) float array of descriptors computed elsewhere, instead of images")
    loc.add_argument("--jobs", type=int, default=1, help="processes for feature extraction")
    loc.add_argument("--confidence", action="store_true",
                     help="append each pose's confidence in (0, 1] (higher = more trustworthy)")
    loc.set_defaults(func=_cmd_localize)
    from sasse.experiments.cli import add_parser as add_experiment_parser

    add_experiment_parser(sub)
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[2:] if argv is None else argv[1:])
    if args.cmake_dir or args.cmake_prefix_path:
        from sasse import cmake

        print(cmake.cmake_dir() if args.cmake_dir else cmake.cmake_prefix_path())
        return 0
    if args.command is None:
        parser.error("a command is required (demo, render, train, eval, info, localize, update, strip)")
    try:
        return args.func(args)
    except ValueError as e:       # bad input: a clear message and a non-zero exit, no traceback
        print(f"sasse {args.command}: error: {e}", file=sys.stderr)
        return 2
    except (MemoryError, ImportError) as e:
        from sasse.scale import MissingExtraError
        from sasse.scale.memory import InsufficientMemoryError

        if not isinstance(e, (MissingExtraError, InsufficientMemoryError)):
            raise
        print(f"sasse {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
