"""The ``sasse`` command.  Parsing and printing only; the work is in the library."""
from __future__ import annotations

import argparse
import json
import sys

from sasse import __version__

COLUMNS = [("method", "{:<34}"), ("median_t_m", "{:>8.3f}"), ("median_r_deg", "{:>8.2f}"),
           ("within_0.5m_5deg", "{:>9.1%}"), ("storage_bytes", "{:>10,d}"), ("query_us", "{:>9.1f}"),
           ("train_s", "{:>8.2f}")]
HEADERS = ["method", "med t m", "med r °", "≤.5m,5°", "bytes", "query µs", "train s"]


def format_table(rows) -> str:
    widths = [34, 8, 8, 9, 10, 9, 8]
    lines = ["  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(HEADERS, widths)))]
    for row in rows:
        cells = []
        for key, fmt in COLUMNS:
            v = row[key]
            cells.append(fmt.format(int(v) if key == "storage_bytes" else v))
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


def _cmd_demo(args) -> int:
    from sasse.demo import run_demo

    out = _check_out_dir(args.out, args.force) if args.out else None
    rows = run_demo(out=out, n_sequences=args.sequences, frames=args.frames, seed=args.seed,
                    n_jobs=args.jobs, local=args.features)
    print()
    print(format_table(rows))
    return 0


def _cmd_train(args) -> int:
    from pathlib import Path

    from sasse.workflow import train

    out = Path(args.output)
    if out.exists() and not args.force:
        raise ValueError(f"{out} exists; pass --force to overwrite it")
    res = train(args.dataset, out, fmt=args.format, descriptor=args.descriptor, r=args.r,
                clusters=args.clusters, precision=args.precision, encoding=args.encoding,
                n_jobs=args.jobs, cache_dir=args.cache, seed=args.seed, dtype=args.dtype)
    print(f"{res['model']}: {res['file_bytes']:,} bytes ({res['storage_bytes']:,} of parameters incl. the "
          f"descriptor), trained on {res['train_images']} images in {res['train_s']:.1f} s")
    return 0


def _cmd_eval(args) -> int:
    from sasse.workflow import evaluate

    if args.relative_poses and not args.pgo:
        raise ValueError("--relative-poses needs --pgo")
    rows = evaluate(args.model, args.dataset, fmt=args.format, pgo=args.pgo,
                    relative_poses=args.relative_poses, n_jobs=args.jobs)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(format_table(rows))
    return 0


def _cmd_render(args) -> int:
    from sasse.datasets.render import render_dataset

    out = _check_out_dir(args.out, args.force)
    render_dataset(out, n_sequences=args.sequences, frames_per_sequence=args.frames, seed=args.seed)
    print(f"{out}: {args.sequences} sequences x {args.frames} frames in the 7-Scenes layout")
    return 0


def _cmd_info(args) -> int:
    from sasse.model_io import describe

    info = describe(args.model)
    st = info["storage_bytes"]
    print(f"{info['path']}: sasse model, {info['file_bytes']:,} bytes on disk")
    print(f"  d = {info['dim']}, k = {info['parts']}, encoding = {info['encoding']}, b = {info['bits']}, "
          f"L = {info['label_dim']}, weights {info['storage']}, descriptor {info['descriptor']}, "
          f"kernel {info['kernel']}")
    print(f"  {'part':>4} {'r':>4} {'W':>10} {'Z':>10} {'biases':>8} {'bounds':>7}")
    for p in info["per_part"]:
        print(f"  {p['part']:>4} {p['r']:>4} {p['W']:>10,} {p['Z']:>10,} {p['biases']:>8,} {p['bounds']:>7,}")
    print(f"  router {st['router']:,} bytes; total {st['total']:,} bytes "
          f"(W {st['W']:,}, Z {st['Z']:,}, biases {st['biases']:,}, bounds {st['bounds']:,})")
    print(f"  paper formula 8(k r (d+7b) + (k-1)(d+1)) = {info['paper_formula_bytes']:,} bytes at float64; "
          f"{info['paper_formula_at_storage_dtype']:,} at {info['storage']}; file {info['file_bytes']:,}")
    if info["extra_sections"]:
        print("  optional sections: " + ", ".join(f"{t} {n:,} bytes" for t, n in info["extra_sections"].items()))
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
    demo = sub.add_parser("demo", help="render the built-in scene, train, evaluate, compare with baselines")
    demo.add_argument("--sequences", type=int, default=4, help="rendered sequences (the last is the test)")
    demo.add_argument("--frames", type=int, default=250, help="frames per sequence (30 Hz)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--jobs", type=int, default=2, help="processes for feature extraction")
    demo.add_argument("--features", default="rootsift", choices=["sift", "rootsift", "orb"])
    demo.add_argument("--out", help="keep the rendered scene in this folder (default: a temporary one)")
    demo.add_argument("--force", action="store_true", help="allow --out to be a non-empty folder")
    demo.set_defaults(func=_cmd_demo)
    render = sub.add_parser("render", help="render the demo scene into a folder (7-Scenes layout)")
    render.add_argument("out")
    render.add_argument("--frames", type=int, default=250, help="frames per sequence (30 Hz)")
    render.add_argument("--sequences", type=int, default=4)
    render.add_argument("--seed", type=int, default=0)
    render.add_argument("--force", action="store_true", help="allow a non-empty output folder")
    render.set_defaults(func=_cmd_render)
    from sasse.workflow import DESCRIPTORS, FORMATS

    tr = sub.add_parser("train", help="fit a model on a dataset's training split and save it")
    tr.add_argument("dataset", help="7-Scenes or Cambridge scene folder, or a .csv/.json image list")
    tr.add_argument("-o", "--output", required=True, help="model file to write")
    tr.add_argument("--format", default="auto", choices=FORMATS)
    tr.add_argument("--descriptor", default="vlad-rootsift", choices=DESCRIPTORS)
    tr.add_argument("--r", type=int, default=50, help="embedding size")
    tr.add_argument("--clusters", type=int, default=4, help="parts k")
    tr.add_argument("--precision", type=int, default=16, help="bits per pose component")
    tr.add_argument("--encoding", default="ieee", choices=["ieee", "gray", "continuous"])
    tr.add_argument("--dtype", default="float16", choices=["float16", "float32"], help="weight storage")
    tr.add_argument("--jobs", type=int, default=2, help="processes for feature extraction")
    tr.add_argument("--cache", help="folder of the feature cache")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--force", action="store_true", help="overwrite an existing model file")
    tr.set_defaults(func=_cmd_train)
    ev = sub.add_parser("eval", help="errors of a model on a dataset's test split")
    ev.add_argument("model")
    ev.add_argument("dataset")
    ev.add_argument("--format", default="auto", choices=FORMATS)
    ev.add_argument("--pgo", action="store_true",
                    help="also refine with sliding-window PGO on each sequence's vo.txt")
    ev.add_argument("--relative-poses", metavar="FILE",
                    help="VO for --pgo: lines 'sequence frame qw qx qy qz tx ty tz' (default: "
                         "each sequence folder's vo.txt)")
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
    if args.cmake_dir or args.cmake_prefix_path:
        from sasse import cmake

        print(cmake.cmake_dir() if args.cmake_dir else cmake.cmake_prefix_path())
        return 0
    if args.command is None:
        parser.error("a command is required (demo, render, train, eval, info, localize)")
    try:
        return args.func(args)
    except ValueError as e:       # bad input: a clear message and a non-zero exit, no traceback
        print(f"sasse {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
