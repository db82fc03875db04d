"""``sasse experiment NAME DATASET``: the subcommand (parsing and printing only)."""
from __future__ import annotations

import shlex
import sys

from sasse.experiments.registry import EXPERIMENTS

__all__ = ["add_parser"]


def _floats(text):
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--sizes must be comma-separated integers, got {text!r}") from None


def add_parser(sub, formatter_class=None):
    """Add the ``experiment`` subparser to ``sasse``'s subparsers (``sasse.cli`` lists it
    among the commands; ``formatter_class`` is the CLI's help formatter)."""
    from sasse.experiments.runner import experiment_names
    from sasse.datasets import FORMATS
    from sasse.features.descriptor import DESCRIPTORS

    names = experiment_names()
    width = max(len(n) for n in list(EXPERIMENTS) + ["all"]) + 2
    listing = "\n".join(f"  {n.ljust(width)}{e.summary.rstrip('.,;: ')}" for n, e in EXPERIMENTS.items())
    kw = {"formatter_class": formatter_class} if formatter_class is not None else {}
    p = sub.add_parser("experiment", **kw,
                       description="The paper's experiments and the peer comparison; each writes CSV tables, PNG\n"
                                   "figures and a markdown section into OUT/NAME.  Experiments:\n" + listing
                                   + f"\n  {'all'.ljust(width)}every one of them, and report.md")
    p.add_argument("name", metavar="NAME", help=f"one of {', '.join(names)}")
    p.add_argument("dataset", metavar="DATASET",
                   help="a dataset folder (7-Scenes, Cambridge, COLMAP, kapture), a .csv/.json list, or 'demo' / "
                        "'demo:hall' (renders a built-in scene)")
    p.add_argument("--out", default="sasse-experiments", help="output folder (default: sasse-experiments)")
    p.add_argument("--descriptor", default="vlad-rootsift", choices=list(DESCRIPTORS) + ["external"],
                   help="descriptor of every experiment but 'descriptors' (default vlad-rootsift)")
    p.add_argument("--external", metavar="X.npy",
                   help="with --descriptor external: a .npy (len(dataset), d) of your own descriptors, row i = "
                        "frame i (default: none)")
    p.add_argument("--seeds", type=int, default=3, help="SASSE seeds per configuration (default 3)")
    p.add_argument("--quick", action="store_true", help="small grids: a first look in a fraction of the time")
    p.add_argument("--target-t", type=float, default=0.2, help="scaling target, median metres (default 0.2)")
    p.add_argument("--target-r", type=float, default=5.0, help="scaling target, median degrees (default 5)")
    p.add_argument("--sizes", help="scaling training sizes, e.g. 300,400,500,600,750 (default: 5 sizes)")
    p.add_argument("--cache", metavar="DIR",
                   help="cache folder (default OUT/cache): demo scene, local features, descriptors")
    p.add_argument("--jobs", type=int, default=2, help="processes for feature extraction (default 2)")
    p.add_argument("--format", default="auto", choices=list(FORMATS),
                   help="dataset format; auto recognizes each by its files (default auto)")
    p.add_argument("--demo-sequences", type=int, default=4, help="with DATASET=demo (default 4)")
    p.add_argument("--demo-frames", type=int, default=250, help="with DATASET=demo, per sequence (default 250)")
    p.set_defaults(func=_cmd_experiment)
    return p


def _command(args) -> str:
    """The command line that reproduces this run (every option that differs from its default)."""
    parts = ["sasse", "experiment", args.name, args.dataset, "--out", args.out]
    for opt, default in (("descriptor", "vlad-rootsift"), ("external", None), ("seeds", 3), ("quick", False),
                         ("target_t", 0.2), ("target_r", 5.0), ("sizes", None), ("cache", None), ("jobs", 2),
                         ("format", "auto"), ("demo_sequences", 4), ("demo_frames", 250)):
        v = getattr(args, opt)
        if v != default:
            flag = "--" + opt.replace("_", "-")
            parts += [flag] if v is True else [flag, f"{v:g}" if isinstance(v, float) else str(v)]
    return " ".join(shlex.quote(str(p)) for p in parts)


def _cmd_experiment(args) -> int:
    from sasse.experiments.runner import run

    res = run(args.name, args.dataset, args.out, descriptor=args.descriptor, seeds=args.seeds, quick=args.quick,
              cache_dir=args.cache, n_jobs=args.jobs, external=args.external,
              target=(args.target_t, args.target_r), sizes=_floats(args.sizes) if args.sizes else None,
              fmt=args.format, demo_sequences=args.demo_sequences, demo_frames=args.demo_frames,
              command=_command(args),
              log=lambda m: print(m, file=sys.stderr))
    for name, sec in res["sections"].items():
        print(f"{name}: {sec.data['seconds']:.1f} s, {len(sec.files)} files in {args.out}/{name}")
    if res["report"] is not None:
        print(f"report: {res['report']}")
    print(f"total {res['timings']['total']:.1f} s")
    return 0
