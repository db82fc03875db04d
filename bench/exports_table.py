"""The table of bench/default_command_exports.sh: each export's training record and
evaluation beside its source's on the 7-Scenes layout (bench/default_command.sh).

    python bench/exports_table.py WORKDIR --out bench/results/default_command_exports.json [--formats colmap ...]

Reads bench/results/default_command_exports_train.json (the last record of each label
``SCENE FORMAT``), WORKDIR/eval-SCENE-FORMAT.json, and for the sources
bench/results/train_default.json and default_command_eval_SOURCE.json.  The source of
a COLMAP export with points3D is the scene with depth (its points come from the depth);
of the others, the scene without depth (triangulation).  Writes the rows as JSON and
prints the markdown table.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
#: format -> the source's suffix (bench/default_command.sh's folders).  ``colmap-corner``:
#: the COLMAP export with COLMAP's pixel origin; ``kapture-onesequence``: the kapture
#: export trained and evaluated by the loader before a camera's folders were sequences.
SOURCE = {"colmap": "", "colmap-corner": "", "colmap-nopoints": "-nodepth", "kapture": "-nodepth",
          "kapture-onesequence": "-nodepth"}
FORMATS = tuple(SOURCE)


def _refined_row(rows):
    return next(r for r in rows if r["method"] == "sasse + landmarks")


def _last(records, key, value):
    found = [r for r in records if r.get(key) == value]
    return found[-1] if found else None


def rows(workdir: Path, formats=FORMATS) -> list:
    train = json.loads((RESULTS / "default_command_exports_train.json").read_text())
    source_train = json.loads((RESULTS / "train_default.json").read_text())
    out = []
    for scene in ("room", "hall"):
        for fmt in formats:
            rec = _last(train, "label", f"{scene} {fmt}")
            ev = workdir / f"eval-{scene}-{fmt}.json"
            if rec is None or not ev.is_file():
                continue
            e = _refined_row(json.loads(ev.read_text()))
            src = scene + SOURCE[fmt]
            s = _refined_row(json.loads((RESULTS / f"default_command_eval_{src}.json").read_text()))
            st = next(r for r in reversed(source_train) if Path(r["data"]).name == src)
            out.append({
                "scene": scene, "format": fmt, "argv": rec["argv"], "landmarks": rec.get("landmarks"),
                "landmark_source": rec.get("landmark_source"), "file_bytes": rec.get("file_bytes"),
                "train_wall_s": rec["wall_s"], "train_cpu_s": rec["cpu_s"], "map_search": rec.get("map_search"),
                "selection": rec.get("selection"), "eval": e,
                "source": {"data": src, "file_bytes": st.get("file_bytes"), "map_search": st.get("map_search"),
                           "eval": s},
                "ratio_within_5cm_5deg": e["within_0.05m_5deg"] / s["within_0.05m_5deg"],
            })
    return out


def table(rs) -> str:
    head = ("| scene | format | landmark source as logged | file on disk | test within 5 cm / 5° | ratio to its "
            "source | refined | median (refined row) | source on main: within / refined / median |\n"
            "|---|---|---|---:|---:|---:|---:|---:|---|\n")
    lines = []
    for r in rs:
        e, s = r["eval"], r["source"]["eval"]
        lines.append(
            f"| {r['scene']} | {r['format']} | `{r['landmarks']}` | {r['file_bytes']:,} B | "
            f"**{100 * e['within_0.05m_5deg']:.1f} %** | {r['ratio_within_5cm_5deg']:.2f}x | "
            f"{100 * e['refined']:.1f} % | {1000 * e['median_t_m']:.1f} mm / {e['median_r_deg']:.2f}° | "
            f"{r['source']['data']}: {100 * s['within_0.05m_5deg']:.1f} % / {100 * s['refined']:.1f} % / "
            f"{1000 * s['median_t_m']:.1f} mm / {s['median_r_deg']:.2f}° |")
    return head + "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("workdir", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--formats", nargs="+", choices=FORMATS, default=FORMATS,
                    help="the exports to tabulate (default all; a run of some exports leaves the others' "
                         "records as the code that ran them made them)")
    args = ap.parse_args(argv)
    rs = rows(args.workdir, args.formats)
    args.out.write_text(json.dumps(rs, indent=1) + "\n")
    print(table(rs), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
