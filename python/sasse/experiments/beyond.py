"""Beyond the paper: label encodings and partitions at matched
storage, and the per-query confidence.

Registered as ``sasse experiment encodings`` and ``sasse experiment confidence``; see
:mod:`sasse.experiments.registry`.

How a configuration is judged (stated once, used by both the tables and the choice of
the library's default): each row has the median translation error t (m) and the median
rotation error r (degrees) on the test frames, medians over seeds.  One configuration
*dominates* another when it is no worse in both.  To rank configurations that trade one
error for the other, the score is the geometric mean ``sqrt(t * r)``: scale-free, so
halving either error improves it by the same factor whatever the units.
"""
from __future__ import annotations

import numpy as np

from sasse import plots
from sasse.experiments.registry import Section, register
from sasse.experiments.standard import TABLE_COLUMNS, _ok, _peer_points, fmt_bytes, table_rows, write_rows
from sasse.report import write_csv

__all__ = ["ENCODING_FAMILIES", "ROTATION_FAMILIES", "encoding_grid", "score", "matched_storage",
           "experiment_encodings", "experiment_confidence", "experiment_rotation", "rotation_gains", "sparsification"]

#: (label, encoding, precision, decoder) of the encodings compared.  ``gray`` b = 8 and
#: ``thermometer`` b = 32 are the sizes that measured best per byte on the demo scene
#: (b = 6..12 and 16..64 were swept; docs/results.md).
ENCODING_FAMILIES = (
    ("ieee (paper)", "ieee", 16, "sign"),
    ("ieee, range decoding", "ieee", 16, "range"),
    ("gray fixed point", "gray", 8, "sign"),
    ("thermometer", "thermometer", 32, "sign"),
    ("continuous", "continuous", 16, "sign"),
)

#: Storage budgets (bytes) of the matched-storage table.
BUDGETS = (32_000, 64_000, 128_000, 256_000, 512_000)


def score(row) -> float:
    """Geometric mean of the median errors, ``sqrt(t_m * r_deg)`` (lower is better)."""
    return float(np.sqrt(row["median_t_m"] * row["median_r_deg"]))


def encoding_grid(quick: bool):
    """``(family label, SASSE params)`` of every configuration: each encoding at several
    r, k in {1, 4} (quick: {1, 2}), and for k > 1 parts by k-means on the descriptors
    (the paper) and on the camera positions."""
    rs = (10, 50) if quick else (10, 20, 50)
    ks = (1, 2) if quick else (1, 4)
    out = []
    for label, enc, b, dec in ENCODING_FAMILIES:
        for k in ks:
            for on in (("descriptors",) if k == 1 else ("descriptors", "positions")):
                for r in ((7,) if enc == "continuous" else rs):
                    out.append((label, dict(encoding=enc, precision=b, decoder=dec, r=r, n_clusters=k,
                                            cluster_on=on)))
    return out


def _label(family, p):
    s = f"{family}: " + (f"k={p['n_clusters']}" if p["encoding"] == "continuous" else
                          f"b={p['precision']} r={p['r']} k={p['n_clusters']}")
    return s + (" (position parts)" if p["cluster_on"] == "positions" else "")


def matched_storage(rows, budgets=BUDGETS):
    """For each budget and each family, the best-scoring row that fits in the budget."""
    out = []
    fams = list(dict.fromkeys(r["family_label"] for r in rows))
    for b in budgets:
        line = {"budget": fmt_bytes(b)}
        for f in fams:
            fit = [r for r in rows if r["family_label"] == f and r["storage_bytes"] <= b]
            if fit:
                best = min(fit, key=score)
                line[f] = (f"{best['median_t_m']:.3f} m, {best['median_r_deg']:.1f}° "
                           f"({best['method'].split(': ', 1)[1]}, {fmt_bytes(best['storage_bytes'])})")
            else:
                line[f] = "–"
        out.append(line)
    return out, fams


def experiment_encodings(ctx, out):
    """IEEE bits, range decoding, Gray fixed point, thermometer and continuous targets,
    crossed with parts on descriptors vs on positions, at matched storage."""
    rows = []
    for family, p in encoding_grid(ctx.quick):
        row = ctx.evaluate_sasse(_label(family, p), **p)
        row["family_label"] = family
        row["decoder"] = p["decoder"]
        rows.append(row)
    peers = ctx.peer_rows()
    ok = _ok(rows)
    sec = Section("Encodings and partitions (beyond the paper)")
    write_rows(rows + peers, out / "encodings.csv", "encodings")
    for key, fname, yl in (("median_t_m", "encodings_t.png", "median translation error (m)"),
                           ("median_r_deg", "encodings_r.png", "median rotation error (°)")):
        pts = {}
        for f, *_ in ENCODING_FAMILIES:
            fr = [r for r in ok if r["family_label"] == f and r["cluster_on"] == "descriptors"]
            if fr:
                pts[f] = ([r["storage_bytes"] for r in fr], [r[key] for r in fr])
        pts.update(_peer_points(peers, key))
        sec.image(plots.frontier(pts, out / fname, peers=set(_peer_points(peers)), ylabel=yl,
                                 title=f"{ctx.dataset.name}: encodings, accuracy vs storage"), f"{yl} vs storage")
    sec.text(
        "Every encoding at r in the grid and k in {1, 4} (descriptor parts; the position-part variants are in "
        "the CSV and the partition table).  `thermometer` is this library's encoding: b thresholds over the "
        "part's training range, bit j = 'the component exceeds threshold j', decoded by counting ones; "
        "`range decoding` reads IEEE scores as the best-matching bit pattern inside the training range.  "
        "Ranking score: sqrt(median t x median r), lower is better.")
    if ok:
        mt, fams = matched_storage(ok)
        sec.text("**At matched storage**: the best configuration of each encoding within each budget "
                 "(median t, median r).")
        sec.table(mt, [("budget", "budget", "{}")] + [(f, f, "{}") for f in fams])
        paper = [r for r in ok if r["encoding"] == "ieee" and r["decoder"] == "sign" and r["r"] == 50
                 and r["k"] == max(x["k"] for x in ok) and r["cluster_on"] == "descriptors"]
        best = min(ok, key=score)
        lines = [f"Best score overall: **{best['method']}**, {best['median_t_m']:.3f} m / "
                 f"{best['median_r_deg']:.2f}° at {fmt_bytes(best['storage_bytes'])}."]
        if paper:
            pp = paper[0]
            dom = [r for r in ok if r["median_t_m"] <= pp["median_t_m"] and r["median_r_deg"] <= pp["median_r_deg"]]
            small = min(dom, key=lambda r: r["storage_bytes"])
            lines.append(f"The paper's configuration ({pp['method']}) gives {pp['median_t_m']:.3f} m / "
                         f"{pp['median_r_deg']:.2f}° at {fmt_bytes(pp['storage_bytes'])}; the smallest "
                         f"configuration at least as good in both errors is {small['method']} at "
                         f"{fmt_bytes(small['storage_bytes'])} ({pp['storage_bytes'] / small['storage_bytes']:.1f}x "
                         "less storage).")
        for fam in ("retrieval", "interpolated retrieval", "direct ridge"):
            pr = [p for p in _ok(peers) if p["family"] == fam]
            if pr:
                p = pr[0]
                beat = [r for r in ok if r["median_t_m"] <= p["median_t_m"] and r["median_r_deg"] <= p["median_r_deg"]]
                lines.append(f"{p['method']} ({p['median_t_m']:.3f} m / {p['median_r_deg']:.2f}°, "
                             f"{fmt_bytes(p['storage_bytes'])}): " +
                             (f"{len(beat)} SASSE configurations are at least as good in both errors, the "
                              f"smallest {min(beat, key=lambda r: r['storage_bytes'])['method']} at "
                              f"{fmt_bytes(min(r['storage_bytes'] for r in beat))}." if beat else
                              "no SASSE configuration is as good in both errors."))
        sec.text("\n".join(f"- {x}" for x in lines))
        # Partitions: the same configuration with descriptor parts and with position parts.
        pairs = []
        for r in ok:
            if r["cluster_on"] != "positions":
                continue
            twin = [x for x in ok if x["cluster_on"] == "descriptors" and x["family_label"] == r["family_label"]
                    and x["r"] == r["r"] and x["k"] == r["k"]]
            if twin:
                d = twin[0]
                pairs.append({"config": d["method"], "descriptor parts": f"{d['median_t_m']:.3f} m, {d['median_r_deg']:.2f}°",
                              "position parts": f"{r['median_t_m']:.3f} m, {r['median_r_deg']:.2f}°",
                              "better": "descriptors" if score(d) < score(r) else "positions"})
        if pairs:
            wins = sum(p["better"] == "descriptors" for p in pairs)
            sec.text(f"**Partitions**: k-means on descriptors scored better than on positions in {wins} of "
                     f"{len(pairs)} paired configurations.")
            sec.table(pairs, [(k, k, "{}") for k in ("config", "descriptor parts", "position parts", "better")])
    sec.table(table_rows(rows + peers), TABLE_COLUMNS)
    sec.csv(out / "encodings.csv")
    sec.data["rows"] = rows
    return sec


def sparsification(confidence, err, fractions=np.linspace(0.1, 1.0, 10)):
    """Median error of the most confident ``f`` of the frames, for each fraction f."""
    o = np.argsort(-np.asarray(confidence, float), kind="stable")
    e = np.asarray(err, float)[o]
    return np.array([np.median(e[:max(1, int(round(f * len(e))))]) for f in fractions])


def experiment_confidence(ctx, out):
    """Per-query confidence: does it rank the errors?  ROC AUC and sparsification curves."""
    from sasse.estimator import SASSE
    from sasse.evaluation import confidence_auc, pose_errors

    Xtr, Ptr, Xte, Pte = ctx.data()
    rows, curves_t, curves_r = [], {}, {}
    fr = np.linspace(0.1, 1.0, 10)
    for family, enc, b, dec in ENCODING_FAMILIES:
        for k in (1, 4):
            p = dict(encoding=enc, precision=b, decoder=dec, r=20 if enc == "thermometer" else 50, n_clusters=k)
            aucs, conf_all, t_all, r_all = [], [], [], []
            for s in ctx.seeds:
                try:
                    est = SASSE(random_state=s, **p).fit(Xtr, Ptr)
                except ValueError as e:
                    aucs = None
                    status = f"refused: {e}"
                    break
                P, conf = est.predict_with_confidence(Xte)
                t, r = pose_errors(P, Pte)
                aucs.append(confidence_auc(conf, t, r))
                conf_all.append(conf)
                t_all.append(t)
                r_all.append(r)
            label = _label(family, {**p, "cluster_on": "descriptors"})
            if aucs is None:
                rows.append({"method": label, "status": status})
                continue
            conf, t, r = np.concatenate(conf_all), np.concatenate(t_all), np.concatenate(r_all)
            rows.append({"method": label, "auc_t": float(np.median([a["translation"] for a in aucs])),
                         "auc_r": float(np.median([a["rotation"] for a in aucs])),
                         "auc_t_min": float(min(a["translation"] for a in aucs)),
                         "auc_r_min": float(min(a["rotation"] for a in aucs)),
                         "median_t_all": float(np.median(t)), "median_t_top50": float(sparsification(conf, t, [0.5])[0]),
                         "median_r_all": float(np.median(r)), "median_r_top50": float(sparsification(conf, r, [0.5])[0]),
                         "seeds": len(ctx.seeds), "status": "ok"})
            curves_t[label] = sparsification(conf, t, fr)
            curves_r[label] = sparsification(conf, r, fr)
    sec = Section("Per-query confidence (beyond the paper)")
    write_csv(rows, out / "confidence.csv")
    if curves_t:
        sec.image(plots.lines(fr, curves_t, out / "confidence_t.png", "fraction of frames kept (most confident first)",
                              "median translation error (m)", title=f"{ctx.dataset.name}: sparsification"),
                  "median translation error of the most confident frames")
        sec.image(plots.lines(fr, curves_r, out / "confidence_r.png", "fraction of frames kept (most confident first)",
                              "median rotation error (°)", title=f"{ctx.dataset.name}: sparsification"),
                  "median rotation error of the most confident frames")
    good = [r for r in rows if r.get("status") == "ok"]
    sec.text("`SASSE.predict_with_confidence` (and the C++ `Model::predict_with_confidence`): ROC AUC of the "
             "confidence for telling frames with an error below the median from the rest (0.5 = chance), "
             f"median over {len(ctx.seeds)} seeds (min in the CSV); and the median error of the 50% most "
             "confident frames against all frames." +
             (f"  AUC above 0.5 for translation in {sum(r['auc_t'] > 0.5 for r in good)} of {len(good)} "
              f"configurations, for rotation in {sum(r['auc_r'] > 0.5 for r in good)}." if good else ""))
    cols = [("method", "method", "{}"), ("auc_t", "AUC t", "{:.3f}"), ("auc_r", "AUC r", "{:.3f}"),
            ("median_t_all", "median t all", "{:.3f}"), ("median_t_top50", "median t top 50%", "{:.3f}"),
            ("median_r_all", "median r all", "{:.2f}"), ("median_r_top50", "median r top 50%", "{:.2f}"),
            ("status", "status", "{}")]
    sec.table(rows, cols)
    sec.csv(out / "confidence.csv")
    sec.data["rows"] = rows
    return sec


#: (label, encoding, precision) of the rotation comparison: the paper's
#: bits, the Gray code, the thermometer and continuous targets, each with every rotation
#: representation of ``sasse.codec.ROTATIONS``.
ROTATION_FAMILIES = (
    ("ieee b=16", "ieee", 16),
    ("gray b=8", "gray", 8),
    ("thermometer b=32", "thermometer", 32),
    ("continuous", "continuous", 16),
)


def rotation_gains(rows):
    """Per (encoding, k) and representation: the median errors and their change against
    the canonical quaternion of the same encoding and k (negative = smaller error)."""
    out = []
    for fam, *_ in ROTATION_FAMILIES:
        for k in sorted({r["k"] for r in rows}):
            base = [r for r in rows if r["family_label"] == fam and r["k"] == k and r["rotation"] == "quaternion"]
            for r in (x for x in rows if x["family_label"] == fam and x["k"] == k):
                line = {"encoding": fam, "k": k, "rotation": r["rotation"], "median_t_m": r["median_t_m"],
                        "median_r_deg": r["median_r_deg"], "storage_bytes": r["storage_bytes"],
                        "status": r.get("status", "ok")}
                if base and r["rotation"] != "quaternion":
                    b = base[0]
                    line["gain_t"] = f"{100 * (r['median_t_m'] / b['median_t_m'] - 1):+.1f}%"
                    line["gain_r"] = f"{100 * (r['median_r_deg'] / b['median_r_deg'] - 1):+.1f}%"
                    line["bytes_ratio"] = f"{r['storage_bytes'] / b['storage_bytes']:.2f}x"
                else:
                    line["gain_t"] = line["gain_r"] = line["bytes_ratio"] = "–"
                out.append(line)
    return out


def experiment_rotation(ctx, out):
    """Rotation representations (quaternion, hemisphere, matrix) per encoding, at the
    recommended r and k in {1, 4}: median errors, bytes and the change against the
    canonical quaternion.  A reported comparison: nothing is chosen from it."""
    from sasse import codec
    from sasse.estimator import RECOMMENDED

    r = RECOMMENDED["r"]
    rows = []
    for family, enc, b in ROTATION_FAMILIES:
        for k in ((1, 2) if ctx.quick else (1, 4)):
            for rot in codec.ROTATIONS:
                p = dict(encoding=enc, precision=b, r=r, n_clusters=k, rotation=rot)
                row = ctx.evaluate_sasse(f"{family} k={k} {rot}", **p)
                row.update(family_label=family, rotation=rot)
                rows.append(row)
    sec = Section("Rotation representations")
    write_rows(rows, out / "rotation.csv", "rotation")
    gains = rotation_gains(rows)
    ok = [g for g in gains if g["status"] == "ok" and g["rotation"] != "quaternion"]
    sec.text(
        f"Each encoding at r = {r} (the recommended r; continuous keeps all of its 7 or 12 columns) and k in "
        f"{{{', '.join(str(k) for k in sorted({x['k'] for x in rows}))}}}, with the rotation regressed as the canonical quaternion (qw >= 0, the paper), the quaternion "
        "aligned to its part's mean rotation (`hemisphere`), or the 9 rotation-matrix entries projected onto "
        "SO(3) (`matrix`, 12 components: L = 12 b).  Median over "
        f"{len(ctx.seeds)} seeds of the per-seed median test errors; bytes of the float16 model.  `gain` is the "
        "change of each median against the canonical quaternion of the same encoding and k (negative: "
        "smaller error).  A reported comparison on the test split: no default is chosen from it.")
    if ok:
        better_r = sum(g["median_r_deg"] < [x for x in gains if x["encoding"] == g["encoding"] and x["k"] == g["k"]
                                              and x["rotation"] == "quaternion"][0]["median_r_deg"] for g in ok)
        sec.text(f"The rotation error is smaller than the canonical quaternion's in {better_r} of {len(ok)} "
                 "(encoding, k, representation) rows.")
    cols = [("encoding", "encoding", "{}"), ("k", "k", "{}"), ("rotation", "rotation", "{}"),
            ("median_t_m", "median t (m)", "{:.3f}"), ("median_r_deg", "median R (°)", "{:.2f}"),
            ("gain_t", "gain t", "{}"), ("gain_r", "gain R", "{}"), ("storage_bytes", "bytes", "{:,.0f}"),
            ("bytes_ratio", "bytes vs quaternion", "{}")]
    sec.table(gains, cols)
    sec.csv(out / "rotation.csv")
    sec.data["rows"] = rows
    sec.data["gains"] = gains
    return sec


register("encodings", "Encodings and partitions")(experiment_encodings)
register("confidence", "Per-query confidence")(experiment_confidence)
register("rotation", "Rotation representations")(experiment_rotation)
