"""The paper's experiments and the peer comparison, and the frontier.

Each function is ``fn(ctx, out) -> Section`` and is registered under its name; see
:mod:`sasse.experiments.registry`.  Every accuracy table holds the peers of
:meth:`Context.peer_rows` fitted on the same descriptors in the same run.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sasse import plots
from sasse.experiments.context import EXTERNAL, sasse_label, summary_columns
from sasse.experiments.fit import fit_power_law
from sasse.experiments.registry import Section, register
from sasse.report import write_csv

__all__ = ["TABLE_COLUMNS", "fmt_bytes", "write_rows", "pareto_front", "budget_winners", "crossover",
           "sasse_storage_estimate"]

TABLE_COLUMNS = [
    ("method", "method", "{}"),
    ("median_t_m", "median t (m)", "{:.3f}"),
    ("t_spread", "t over seeds", "{}"),
    ("median_r_deg", "median r (°)", "{:.2f}"),
    ("r_spread", "r over seeds", "{}"),
    ("within_0.5m_5deg", "≤50cm,5°", "{:.1%}"),
    ("storage_bytes", "storage (B)", "{:,.0f}"),
    ("train_s", "train (s)", "{:.2f}"),
]


def fmt_bytes(b) -> str:
    if b is None or not np.isfinite(b):
        return "–"
    for unit, f in (("MB", 1e6), ("kB", 1e3)):
        if b >= f:
            return f"{b / f:.3g} {unit}"
    return f"{b:.0f} B"


def _spread(row):
    """'min–max' over seeds, for the tables."""
    out = dict(row)
    for key, lo, hi, f in (("t_spread", "median_t_min", "median_t_max", "{:.3f}–{:.3f}"),
                           ("r_spread", "median_r_min", "median_r_max", "{:.2f}–{:.2f}")):
        ok = row.get("seeds", 1) and row.get("seeds", 1) > 1 and np.isfinite(row.get(lo, np.nan))
        out[key] = f.format(row[lo], row[hi]) if ok else "–"
    if row.get("status", "ok") != "ok":
        out["method"] = f"{row['method']} ({row['status'][:80]})"
    return out


def table_rows(rows):
    return [_spread(r) for r in rows]


def write_rows(rows, path, experiment: str):
    """CSV of result rows (private per-frame keys dropped), the experiment named in a column."""
    rows = [{**{k: v for k, v in r.items() if not k.startswith("_")}, "experiment": experiment} for r in rows]
    extra = sorted({k for r in rows for k in r} - set(summary_columns()) - {"params"})
    return write_csv(rows, path, columns=summary_columns() + extra)


def _ok(rows):
    return [r for r in rows if r.get("status", "ok") == "ok" and np.isfinite(r.get("median_t_m", np.nan))]


def _peer_refs(peers, key):
    """The reference lines of a sweep plot: top-1 retrieval, the smallest compressed
    retrieval, the sparsest subsampled retrieval and direct ridge (all peers are in the
    table and the frontier figure)."""
    out = {}
    ok = _ok(peers)
    for fam, pick in (("retrieval", min), ("interpolated retrieval", min), ("compressed retrieval", min),
                      ("subsampled retrieval", min),
                      ("direct ridge", min)):
        rows = [r for r in ok if r["family"] == fam]
        if rows:
            r = pick(rows, key=lambda r: r["storage_bytes"])
            out[f"{r['method']}, {fmt_bytes(r['storage_bytes'])}"] = r[key]
    return out


def _peer_points(peers, key="median_t_m"):
    pts = {}
    for r in _ok(peers):
        name = r["family"] if r["family"] in ("compressed retrieval", "subsampled retrieval") else r["method"]
        s, e = pts.setdefault(name, ([], []))
        s.append(r["storage_bytes"])
        e.append(r[key])
    return pts


def _sweep_section(ctx, out, name, title, xname, xs, rows, peers, note):
    sec = Section(title)
    write_rows(rows + peers, out / f"{name}.csv", name)
    ok = [(x, r) for x, r in zip(xs, rows) if r["status"] == "ok"]
    if ok:
        x = np.array([v for v, _ in ok], float)
        rr = [r for _, r in ok]
        label = rr[0]["method"].rsplit(f" {xname}=", 1)[0].replace(f" {xname}=", " ") + f" (vs {xname})"
        t = {label: [r["median_t_m"] for r in rr]}
        ro = {label: [r["median_r_deg"] for r in rr]}
        ts = {label: ([r["median_t_min"] for r in rr], [r["median_t_max"] for r in rr])}
        rs = {label: ([r["median_r_min"] for r in rr], [r["median_r_max"] for r in rr])}
        top = (x, [fmt_bytes(r["storage_bytes"]) for r in rr], "storage (float16)")
        sec.image(plots.sweep(x, t, ro, out / f"{name}_errors.png", xname, top_axis=top, t_spread=ts,
                              r_spread=rs, t_refs=_peer_refs(peers, "median_t_m"),
                              r_refs=_peer_refs(peers, "median_r_deg"),
                              title=f"{ctx.dataset.name}: errors vs {xname} "
                                    f"(median over {len(ctx.seeds)} seeds, band: min-max)"),
                  f"median errors vs {xname}")
        pts = {label: ([r["storage_bytes"] for r in rr], [r["median_t_m"] for r in rr]), **_peer_points(peers)}
        spread = {label: ts[label]}
        sec.image(plots.frontier(pts, out / f"{name}_frontier.png", peers=set(_peer_points(peers)),
                                 spread=spread,
                                 title=f"{ctx.dataset.name}: {xname} sweep and peers"),
                  f"{xname} sweep against the peers by storage")
    sec.text(note)
    sec.table(table_rows(rows + peers), TABLE_COLUMNS)
    sec.csv(out / f"{name}.csv")
    return sec


def _descriptor_note(ctx, name=None):
    d = ctx.descriptors(name)
    return (f"Descriptor {d.name} (d = {d.dim}; its own parameters, {fmt_bytes(d.param_bytes)}, are needed by "
            f"every method and not counted); {ctx.train_idx.size} training / {ctx.test_idx.size} test frames; "
            f"SASSE over seeds {list(ctx.seeds)}.")


# ---------------------------------------------------------------- 1. r
def experiment_r(ctx, out):
    """Median translation and rotation error vs r at k = 1, storage on a second axis."""
    rs = [5, 20, 50] if ctx.quick else [5, 10, 20, 30, 50, 75, 100]
    rows = [ctx.evaluate_sasse(r=r, n_clusters=1, precision=16, encoding="ieee") for r in rs]
    note = (_descriptor_note(ctx) + " IEEE b = 16 (L = 112 label bits); the estimator keeps at most the "
            "rank of the centred labels (constant bits carry nothing), so the largest r may cost less than "
            "r (d + 7b) suggests.")
    return _sweep_section(ctx, out, "r", "Embedding size r (k = 1)", "r", rs, rows, ctx.peer_rows(), note)


# ---------------------------------------------------------------- 2. k
def experiment_k(ctx, out):
    """The same vs the number of parts k at r = 50."""
    ks = [1, 2, 4] if ctx.quick else [1, 2, 4, 8, 16]
    rows = [ctx.evaluate_sasse(r=50, n_clusters=k, precision=16, encoding="ieee") for k in ks]
    note = (_descriptor_note(ctx) + " IEEE b = 16, r = 50; parts by k-means on the descriptors, routed by "
            "the linear SVM.  A k the estimator refuses (a part below 10 frames) is listed with the reason.")
    return _sweep_section(ctx, out, "k", "Clusters k (r = 50)", "k", ks, rows, ctx.peer_rows(), note)


# ---------------------------------------------------------------- 5. precision
def experiment_precision(ctx, out):
    """Accuracy vs storage for IEEE half, single and double precision labels."""
    rs = [50] if ctx.quick else [20, 50, 100]
    rows = [ctx.evaluate_sasse(r=r, n_clusters=1, precision=b, encoding="ieee") for b in (16, 32, 64) for r in rs]
    peers = ctx.peer_rows()
    sec = Section("Precision b ∈ {16, 32, 64}")
    write_rows(rows + peers, out / "precision.csv", "precision")
    for key, fname, yl in (("median_t_m", "precision_t.png", "median translation error (m)"),
                           ("median_r_deg", "precision_r.png", "median rotation error (°)")):
        pts, spread = {}, {}
        lo_key, hi_key = ("median_t_min", "median_t_max") if key == "median_t_m" else ("median_r_min", "median_r_max")
        for b in (16, 32, 64):
            rb = [r for r in _ok(rows) if r["b"] == b]
            if rb:
                nm = f"sasse ieee b={b} k=1, r={','.join(str(r['r']) for r in rb)}"
                pts[nm] = ([r["storage_bytes"] for r in rb], [r[key] for r in rb])
                spread[nm] = ([r[lo_key] for r in rb], [r[hi_key] for r in rb])
        pts.update(_peer_points(peers, key))
        sec.image(plots.frontier(pts, out / fname, peers=set(_peer_points(peers)), ylabel=yl, spread=spread,
                                 title=f"{ctx.dataset.name}: precision b, accuracy vs storage"), f"{yl} vs storage")
    sec.text(_descriptor_note(ctx) + " k = 1.  b sets the label bits (L = 7b), so Z (r x 7b) and the "
             "biases grow with b while W (d x r) does not.")
    sec.table(table_rows(rows + peers), TABLE_COLUMNS)
    sec.csv(out / "precision.csv")
    return sec


# ---------------------------------------------------------------- 4. descriptors
def experiment_descriptors(ctx, out):
    """VLAD-SIFT, VLAD-RootSIFT, VLAD-ORB, Fisher (RootSIFT) and an external .npy descriptor."""
    sec = Section("Descriptors")
    rows, compact, t_err, r_err = [], [], {}, {}
    for name in ctx.descriptor_names():
        d = ctx.descriptors(name)
        label = ctx.external_label() if name == EXTERNAL else name
        s = ctx.default_sasse(descriptor=name)
        peers = ctx.peer_rows(descriptor=name)
        rows += [s] + peers
        if s["status"] == "ok":
            t_err[f"sasse, {label}"] = s["_t"]
            r_err[f"sasse, {label}"] = s["_r"]
        by = {p["family"]: p for p in _ok(peers)}
        cr = min((p for p in _ok(peers) if p["family"] == "compressed retrieval"),
                 key=lambda p: p["storage_bytes"], default=None)
        compact.append({"descriptor": label, "d": d.dim, "param": fmt_bytes(d.param_bytes),
                        "sasse": f"{s['median_t_m']:.3f} m, {s['median_r_deg']:.1f}° ({fmt_bytes(s['storage_bytes'])}, "
                                 f"{s['method'].removeprefix('sasse ')})",
                        "top1": _tr(by.get("retrieval")), "cr": _tr(cr), "ridge": _tr(by.get("direct ridge"))})
    ret = next((p for p in _ok(ctx.peer_rows()) if p["family"] == "retrieval"), None)
    if ret is not None:
        t_err[f"top-1 retrieval, {ctx.descriptor}"] = ret["_t"]
        r_err[f"top-1 retrieval, {ctx.descriptor}"] = ret["_r"]
    write_rows(rows, out / "descriptors.csv", "descriptors")
    if t_err:
        sec.image(plots.error_cdf(t_err, out / "descriptors_cdf_t.png",
                                  title=f"{ctx.dataset.name}: cumulative translation error (SASSE per descriptor)"),
                  "cumulative translation error per descriptor")
        sec.image(plots.error_cdf(r_err, out / "descriptors_cdf_r.png", xlabel="rotation error (°)",
                                  title=f"{ctx.dataset.name}: cumulative rotation error"),
                  "cumulative rotation error per descriptor")
    ext = ctx.descriptors(EXTERNAL) if EXTERNAL in ctx.descriptor_names() else None
    sec.text(f"SASSE at its default configuration (IEEE b = 16, r = 50, k = 4, lowered if a part is too "
             f"small), over seeds {list(ctx.seeds)}; CDFs pool the frames of all seeds.  Each descriptor's "
             f"peers are fitted on that descriptor.  "
             + ("" if ext is None else
                f"The external descriptor is read from a .npy with `features.load_descriptors` ({Path(ext.source).name}); "
                + ("the user's file." if ctx.external is not None else
                   "it is a tiny image: the grey frame resized by area averaging to 24 x 18, minus its mean, "
                   "L2-normalized (d = 432), computed by `sasse.experiments.context.tiny_image_descriptor`."))
             + "  Peer columns: median translation, rotation error (storage).")
    sec.table(compact, [("descriptor", "descriptor", "{}"), ("d", "d", "{}"), ("param", "descriptor params", "{}"),
                        ("sasse", "sasse", "{}"), ("top1", "top-1 retrieval fp16", "{}"),
                        ("cr", "smallest PCA+PQ retrieval", "{}"), ("ridge", "direct ridge", "{}")])
    sec.csv(out / "descriptors.csv")
    return sec


def _tr(row):
    if row is None:
        return "–"
    return f"{row['median_t_m']:.3f} m, {row['median_r_deg']:.1f}° ({fmt_bytes(row['storage_bytes'])})"


# ---------------------------------------------------------------- frontier
def frontier_configs(quick: bool):
    """SASSE configurations of the frontier: (encoding, b, r, k)."""
    if quick:
        return [dict(encoding="ieee", precision=16, r=r, n_clusters=1) for r in (10, 50)] + \
            [dict(encoding="gray", precision=8, r=20, n_clusters=1), dict(encoding="continuous", n_clusters=1),
             dict(encoding="thermometer", precision=32, r=10, n_clusters=1)]
    out = [dict(encoding="ieee", precision=16, r=r, n_clusters=k) for k in (1, 4) for r in (5, 10, 20, 50, 100)]
    out += [dict(encoding="ieee", precision=32, r=r, n_clusters=1) for r in (20, 50)]
    out += [dict(encoding="gray", precision=8, r=r, n_clusters=k) for k in (1, 4) for r in (10, 20, 50)]
    out += [dict(encoding="continuous", n_clusters=k) for k in (1, 4, 8)]
    out += [dict(encoding="thermometer", precision=32, r=r, n_clusters=k) for k in (1, 4) for r in (10, 20, 50)]
    return out


def pareto_front(rows, key="median_t_m"):
    """Rows not dominated in (storage, ``key``): nothing else is at most as large in both
    and smaller in one.  Sorted by storage."""
    ok = sorted(_ok(rows), key=lambda r: (r["storage_bytes"], r[key]))
    front, best = [], np.inf
    for r in ok:
        if r[key] < best:
            front.append(r)
            best = r[key]
    return front


#: Relative difference under which two methods' median errors are a tie in
#: :func:`budget_winners` (continuous SASSE at k = 1 and direct ridge are the same
#: estimator: their medians differ in the fourth digit).
TIE_RELATIVE = 0.01


def is_tie(sasse_row, peer_row, key) -> bool:
    """Whether two rows' ``key`` errors are a tie: within :data:`TIE_RELATIVE` of the
    larger, or the peer's inside the SASSE row's range over seeds (``key`` min-max)."""
    a, b = float(sasse_row[key]), float(peer_row[key])
    if abs(a - b) <= TIE_RELATIVE * max(abs(a), abs(b)):
        return True
    lo, hi = ("median_t_min", "median_t_max") if key == "median_t_m" else ("median_r_min", "median_r_max")
    lo, hi = sasse_row.get(lo), sasse_row.get(hi)
    try:
        return lo is not None and hi is not None and float(lo) <= b <= float(hi)
    except (TypeError, ValueError):
        return False


def budget_winners(rows, key="median_t_m"):
    """For storage budgets 1-2-5 x 10^j spanning the rows: the best SASSE row and the
    best peer (lowest ``key``) within the budget, and which is better ('sasse', 'peer',
    or 'tie' by :func:`is_tie`).  Both sides are the best *on the rows given* (the test
    split in the frontier): an oracle choice of configuration for SASSE and the peers
    alike, not what a validation search would pick."""
    ok = _ok(rows)
    if not ok:
        return []
    smin = min(r["storage_bytes"] for r in ok)
    smax = max(r["storage_bytes"] for r in ok)
    budgets = [m * 10.0 ** e for e in range(int(np.floor(np.log10(smin))), int(np.ceil(np.log10(smax))) + 1)
               for m in (1, 2, 5)]
    budgets = [b for b in budgets if smin <= b <= smax * 2] or [smax]
    out = []
    for b in budgets:
        s = [r for r in ok if r["storage_bytes"] <= b and r["family"] == "sasse"]
        p = [r for r in ok if r["storage_bytes"] <= b and r["family"] != "sasse"]
        bs = min(s, key=lambda r: r[key], default=None)
        bp = min(p, key=lambda r: r[key], default=None)
        if bs is None and bp is None:
            continue
        if bs is not None and bp is not None and is_tie(bs, bp, key):
            win = "tie"
        else:
            win = "sasse" if bp is None or (bs is not None and bs[key] < bp[key]) else "peer"
        out.append({"budget": b, "sasse": bs, "peer": bp, "winner": win})
    return out


def experiment_frontier(ctx, out):
    """Every method's accuracy against its storage, one figure; where SASSE is ahead."""
    rows = [ctx.evaluate_sasse(**p) for p in frontier_configs(ctx.quick)]
    peers = ctx.peer_rows()
    allrows = rows + peers
    write_rows(allrows, out / "frontier.csv", "frontier")
    sec = Section("Accuracy vs storage: SASSE and its peers")
    for key, fname, yl in (("median_t_m", "frontier_t.png", "median translation error (m)"),
                           ("median_r_deg", "frontier_r.png", "median rotation error (°)")):
        lo_key, hi_key = ("median_t_min", "median_t_max") if key == "median_t_m" else ("median_r_min", "median_r_max")
        pts, spread = {}, {}
        for r in _ok(rows):
            p = r["params"]
            nm = (f"sasse continuous (k)" if p["encoding"] == "continuous"
                  else f"sasse {p['encoding']} b={p['precision']} k={p['n_clusters']} (r)")
            s, e = pts.setdefault(nm, ([], []))
            lo, hi = spread.setdefault(nm, ([], []))
            s.append(r["storage_bytes"])
            e.append(r[key])
            lo.append(r[lo_key])
            hi.append(r[hi_key])
        pts.update(_peer_points(peers, key))
        sec.image(plots.frontier(pts, out / fname, peers=set(_peer_points(peers)), ylabel=yl, spread=spread,
                                 title=f"{ctx.dataset.name}: accuracy vs storage, n = {ctx.train_idx.size}"),
                  f"{yl} vs storage, every method")
    lines = []
    for key, what in (("median_t_m", "translation"), ("median_r_deg", "rotation")):
        front = pareto_front(allrows, key)
        ns = sum(r["family"] == "sasse" for r in front)
        lines.append(f"- **Pareto front ({what})**: {len(front)} of {len(_ok(allrows))} points, {ns} of them "
                     "SASSE: " + "; ".join(f"{r['method']} ({fmt_bytes(r['storage_bytes'])}, "
                                            f"{r[key]:.3g})" for r in front) + ".")
    sec.text(_descriptor_note(ctx) + "  SASSE points are medians over seeds (bars: min-max).  A point is on "
             "the Pareto front when no other method is at most as large and at most as wrong, in one metric.\n\n"
             + "\n".join(lines))
    winners_section(sec, allrows)
    sec.table(table_rows(allrows), TABLE_COLUMNS)
    sec.csv(out / "frontier.csv")
    return sec


def winners_section(sec, allrows) -> None:
    """The frontier's table of the best SASSE row and the best peer within each storage
    budget (:func:`budget_winners`), and the counts, added to ``sec``."""
    bw = budget_winners(allrows, "median_t_m")
    bw_r = {b["budget"]: b for b in budget_winners(allrows, "median_r_deg")}
    table = []
    for b in bw:
        br = bw_r.get(b["budget"])
        table.append({"budget": f"≤ {fmt_bytes(b['budget'])}", "sasse": _short(b["sasse"], "median_t_m"),
                      "peer": _short(b["peer"], "median_t_m"), "win_t": b["winner"],
                      "win_r": br["winner"] if br else "–",
                      "sasse_r": _short(br["sasse"], "median_r_deg") if br else "–",
                      "peer_r": _short(br["peer"], "median_r_deg") if br else "–"})
    sec.text("Best method within each storage budget (lowest median error among the methods that fit).  Both "
             "columns take the best configuration *on the test split*: an oracle choice, for SASSE and the peers "
             "alike; what `sasse train` picks on validation is in the selection section.  A tie: medians within "
             f"{TIE_RELATIVE:.0%} of each other, or the peer's inside SASSE's range over seeds.")
    sec.table(table, [("budget", "budget", "{}"), ("sasse", "best sasse (t)", "{}"), ("peer", "best peer (t)", "{}"),
                      ("win_t", "t winner", "{}"), ("sasse_r", "best sasse (r)", "{}"),
                      ("peer_r", "best peer (r)", "{}"), ("win_r", "r winner", "{}")])
    nt = sum(b["winner"] == "sasse" for b in bw)
    nr = sum(b["winner"] == "sasse" for b in bw_r.values())
    paper = [r for r in allrows if r["family"] != "sasse" or r.get("encoding") == "ieee"]
    pt = sum(b["winner"] == "sasse" for b in budget_winners(paper, "median_t_m"))
    pr = sum(b["winner"] == "sasse" for b in budget_winners(paper, "median_r_deg"))
    tt = sum(b["winner"] == "tie" for b in bw)
    tr_ = sum(b["winner"] == "tie" for b in bw_r.values())
    sec.text(f"SASSE (any encoding) is ahead in translation at {nt} of {len(bw)} budgets (tied at {tt}) and in "
             f"rotation at {nr} of {len(bw_r)} (tied at {tr_}).  Counting only the paper's IEEE encoding against "
             f"the same peers: ahead at {pt} budgets in translation and {pr} in rotation.")
    sec.data.update(budgets_t=nt, budgets_r=nr, budgets_ieee_t=pt, budgets_ieee_r=pr, n_budgets=len(bw),
                    ties_t=tt, ties_r=tr_)


def _short(row, key):
    if row is None:
        return "–"
    unit = "m" if key == "median_t_m" else "°"
    return f"{row['method']}: {row[key]:.3g} {unit} ({fmt_bytes(row['storage_bytes'])})"


# ---------------------------------------------------------------- 3. scaling
def sasse_storage_estimate(p, d):
    """Float16 storage of a configuration before fitting (the search order): per part
    W (d r) and Z (r L) at 2 bytes, biases (r + L) and bounds (3 x 7 doubles), router
    (k - 1)(d + 1) at 2 bytes; r capped at L."""
    from sasse import codec

    L = codec.label_dim(p["encoding"], codec.check_precision(p["encoding"], p.get("precision", 16)))
    r = min(p.get("r", 7), L) if p["encoding"] != "continuous" else L
    k = p["n_clusters"]
    return k * (2 * d * r + 2 * r * L + 4 * (r + L) + 168) + 2 * (k - 1) * (d + 1)


def scaling_grid(quick: bool):
    """Search space of the scaling study: (name, configs).  ``sasse (ieee)`` is the paper's
    (r, k, b) space; ``sasse (thermometer)`` the library's default encoding over (r, k);
    ``sasse (any encoding)`` all of them with Gray fixed point and continuous targets."""
    rs = [4, 16, 64] if quick else [4, 8, 16, 32, 64, 100]
    ks = [1, 2] if quick else [1, 4]
    bs = [16] if quick else [16, 32]
    ieee = [dict(encoding="ieee", precision=b, r=r, n_clusters=k) for b in bs for k in ks for r in rs]
    gray = [dict(encoding="gray", precision=8, r=r, n_clusters=k) for k in ks for r in rs if r <= 56]
    cont = [dict(encoding="continuous", n_clusters=k) for k in (ks if quick else [1, 2, 4, 8])]
    thermo = [dict(encoding="thermometer", precision=32, r=r, n_clusters=k) for k in ks for r in rs if r <= 64]
    return [("sasse (ieee, paper)", ieee), ("sasse (thermometer)", thermo),
            ("sasse (any encoding)", ieee + gray + cont + thermo)]


def _passes(row, target):
    return row["status"] == "ok" and row["median_t_m"] <= target[0] and row["median_r_deg"] <= target[1]


def _min_storage(candidates, target):
    """Evaluate ``(estimate, fn)`` in ascending estimated storage until one passes the target;
    then the remaining ones whose estimate is below the found storage.  Returns the
    passing row of least measured storage (or None) and the number evaluated."""
    best, n_eval = None, 0
    for i, (est, fn) in enumerate(sorted(candidates, key=lambda c: c[0])):
        if best is not None and est >= best["storage_bytes"]:
            break
        row = fn()
        n_eval += 1
        if _passes(row, target) and (best is None or row["storage_bytes"] < best["storage_bytes"]):
            # The cheapest configuration of the search space: a smaller one might pass too.
            best = {**row, "grid_edge": i == 0}
    return best, n_eval


def crossover(n, s_sasse, s_peer):
    """The database size above which SASSE's smallest storage reaching the target is below
    the peer's (NaN: not reached).  Returns a dict: ``kind`` is "none" (SASSE never
    reached the target where the peer did, or nowhere both did), "below range" (SASSE
    smaller at every size where both reached it), "at" (smaller from the measured size
    ``n_star`` on, bigger just before; ``n_interp`` is the linear interpolation of the
    storage difference between the two sizes) or "not in range" (SASSE bigger at the
    largest measured size)."""
    n = np.asarray(n, float)
    a, b = np.asarray(s_sasse, float), np.asarray(s_peer, float)
    both = np.isfinite(a) & np.isfinite(b)
    only_peer = np.isfinite(b) & ~np.isfinite(a)
    if not both.any():
        return {"kind": "none", "reason": "no size where both reached the target"}
    nb, diff = n[both], a[both] - b[both]
    if diff[-1] >= 0:
        return {"kind": "not in range", "reason": f"SASSE needs more storage at the largest common size n = {nb[-1]:.0f}"}
    j = len(diff) - 1
    while j > 0 and diff[j - 1] < 0:
        j -= 1
    if only_peer[n >= nb[j]].any():
        return {"kind": "none", "reason": "SASSE misses the target at a size above the candidate crossover"}
    if j == 0:
        return {"kind": "below range", "n_star": float(nb[0]),
                "reason": f"SASSE is smaller at every common size from n = {nb[0]:.0f}"}
    n0, n1, d0, d1 = nb[j - 1], nb[j], diff[j - 1], diff[j]
    return {"kind": "at", "n_star": float(n1), "n_interp": float(n0 + (n1 - n0) * d0 / (d0 - d1)),
            "reason": f"SASSE is bigger at n = {n0:.0f} and smaller from n = {n1:.0f} on"}


def experiment_scaling(ctx, out):
    """Smallest storage reaching the target errors vs n; S = a0 n^a + b fits; crossover."""
    from sasse.baselines import CompressedRetrieval, DirectRidge, InterpolatedRetrieval, Retrieval, pose_bytes
    from sasse.experiments.context import _pq_config

    target = ctx.target
    d = ctx.descriptors().dim
    sizes = ctx.sizes
    memo = {}

    def sasse_eval(n, p):
        key = (n, tuple(sorted(p.items())))
        if key not in memo:
            memo[key] = ctx.evaluate_sasse(n_train=n, stop_above=target, **p)
        return memo[key]

    peers = ["top-1 retrieval fp16", "top-k interpolated retrieval", "subsampled retrieval",
             "compressed retrieval (PCA+PQ)", "direct ridge"]
    methods = [name for name, _ in scaling_grid(ctx.quick)] + peers
    found = {m: [] for m in methods}
    evaluated = []
    for n in sizes:
        ctx.log(f"scaling: n = {n}")
        for name, grid in scaling_grid(ctx.quick):
            cands = [(sasse_storage_estimate(p, d), (lambda p=p: sasse_eval(n, p))) for p in grid]
            best, ne = _min_storage(cands, target)
            found[name].append(best)
        top1 = ctx.evaluate_peer(Retrieval(), family="retrieval", n_train=n)
        evaluated.append(top1)
        found["top-1 retrieval fp16"].append(top1 if _passes(top1, target) else None)
        topk = ctx.evaluate_peer(InterpolatedRetrieval(), family="interpolated retrieval", n_train=n)
        evaluated.append(topk)
        found["top-k interpolated retrieval"].append(topk if _passes(topk, target) else None)
        subs = [1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128]
        cands = [((n // m + 1) * 2 * d + pose_bytes(n // m + 1), (lambda m=m: ctx.evaluate_peer(
            Retrieval(subsample=m), family="subsampled retrieval", n_train=n))) for m in subs if n // m >= 1]
        best, _ = _min_storage(cands, target)
        found["subsampled retrieval"].append(best)
        pq = []
        for dp, m in ((4, 1), (4, 2), (8, 1), (8, 2), (8, 4), (16, 4), (16, 8), (32, 8), (32, 16), (64, 16),
                      (64, 32)):
            c = _pq_config(n, d, dp, m)
            if c is not None and c not in [q for q, _ in pq]:
                est = n * c[1] * c[2] // 8 + pose_bytes(n) + 2 * (c[0] * d + d + 2 ** c[2] * c[0])
                pq.append((c, est))
        cands = [(est, (lambda c=c: ctx.evaluate_peer(CompressedRetrieval(*c), family="compressed retrieval",
                                                      n_train=n))) for c, est in pq]
        best, _ = _min_storage(cands, target)
        found["compressed retrieval (PCA+PQ)"].append(best)
        ridge = ctx.evaluate_peer(DirectRidge(), family="direct ridge", n_train=n)
        evaluated.append(ridge)
        found["direct ridge"].append(ridge if _passes(ridge, target) else None)
    evaluated += list(memo.values())

    S = {m: np.array([r["storage_bytes"] if r is not None else np.nan for r in found[m]], float) for m in methods}
    fits, fit_lines = {}, []
    for m in methods:
        ok = np.isfinite(S[m])
        if ok.sum() >= 3 and np.unique(S[m][ok]).size > 1:
            f = fit_power_law(sizes[ok], S[m][ok])
            fits[m] = f
            fit_lines.append(f"- **{m}**: {f.describe()}")
        elif ok.sum() >= 3:
            fit_lines.append(f"- **{m}**: the same storage at every size that reached the target "
                             f"({fmt_bytes(S[m][ok][0])}): no growth to fit (exponent 0).")
        else:
            fit_lines.append(f"- **{m}**: reached the target at {int(ok.sum())} of {len(sizes)} sizes: "
                             "too few to fit S = a0 n^a + b.")

    rows = []
    for i, n in enumerate(sizes):
        row = {"n_train": int(n)}
        for m in methods:
            r = found[m][i]
            row[m] = "not reached" if r is None else \
                f"{'≤ ' if r.get('grid_edge') else ''}{fmt_bytes(r['storage_bytes'])} " \
                f"({r['method'].removeprefix('sasse ')}; " \
                f"{r['median_t_m']:.3f} m, {r['median_r_deg']:.1f}°)"
        rows.append(row)
    flat = [{"n_train": int(n), "method": m, "storage_bytes": S[m][i],
             "config": None if found[m][i] is None else found[m][i]["method"],
             "median_t_m": None if found[m][i] is None else found[m][i]["median_t_m"],
             "median_r_deg": None if found[m][i] is None else found[m][i]["median_r_deg"],
             "reached": found[m][i] is not None} for i, n in enumerate(sizes) for m in methods]
    write_csv(flat, out / "scaling.csv")
    write_rows(evaluated, out / "scaling_evaluated.csv", "scaling")

    sec = Section("Storage scaling with the database size")
    sec.image(plots.scaling(sizes, S, out / "scaling.png", fits={m: f for m, f in fits.items()},
                            title=f"{ctx.dataset.name}: smallest storage with median ≤ {target[0]:g} m, "
                                  f"{target[1]:g}°"), "storage scaling")
    sec.text(f"For each training size n (frames evenly spaced over the training split; the {ctx.test_idx.size} "
             f"test frames fixed), the smallest storage whose median errors over seeds {list(ctx.seeds)} are at "
             f"most **{target[0]:g} m and {target[1]:g}°**.  Search: SASSE configurations are tried in order of "
             "their storage formula (float16) until one reaches the target; `sasse (ieee, paper)` searches "
             "r, k and b of the paper's IEEE encoding, `sasse (thermometer)` r and k of the default encoding (b = 32), `sasse (any encoding)` all of them with Gray b = 8 and continuous "
             "targets; subsampled retrieval searches the step m, compressed retrieval the PCA size and PQ "
             "code; top-1 retrieval, top-3 interpolated retrieval and direct ridge (clamped) have one "
             "configuration each; every peer is counted at float16, poses included.  'not reached' means no "
             "configuration of the search space reached the target at that n; '≤' marks the cheapest "
             "configuration of the search space (a smaller one outside it might reach the target too).  Descriptor: "
             f"{ctx.descriptors().name} (d = {d}).")
    sec.table(rows, [("n_train", "n", "{}")] + [(m, m, "{}") for m in methods])
    sec.text("Fits of S = a0 n^a + b (bytes) to the sizes that reached the target (the paper reports "
             "a = 0.28 for SASSE, 0.4 for BTRF):\n\n" + "\n".join(fit_lines))
    cx_lines = []
    for m in [nm for nm, _ in scaling_grid(ctx.quick)]:
        for peer in peers:
            c = crossover(sizes, S[m], S[peer])
            desc = {"none": "no crossover", "below range": "crossover below the measured range",
                    "at": f"crossover at n = {c.get('n_star', 0):.0f} (interpolated {c.get('n_interp', 0):.0f})",
                    "not in range": "no crossover in the measured range"}[c["kind"]]
            cx_lines.append(f"- {m} vs {peer}: **{desc}**: {c['reason']}.")
    sec.text("Crossover: the smallest training size n from which on SASSE's smallest storage reaching "
             "the target is below the peer's at every larger measured size (both reaching it); see "
             "docs/results.md for the definition.\n\n" + "\n".join(cx_lines))
    sec.csv(out / "scaling.csv")
    sec.csv(out / "scaling_evaluated.csv")
    sec.data.update(fits=fits, storage=S, sizes=sizes, found=found)
    return sec


# Registered in the order, which is the order of `all` and of report.md.
register("r", "Embedding size r (k = 1)")(experiment_r)
register("k", "Clusters k (r = 50)")(experiment_k)
register("scaling", "Storage scaling with the database size")(experiment_scaling)
register("descriptors", "Descriptors")(experiment_descriptors)
register("precision", "Precision b ∈ {16, 32, 64}")(experiment_precision)
register("frontier", "Accuracy vs storage: SASSE and its peers")(experiment_frontier)
