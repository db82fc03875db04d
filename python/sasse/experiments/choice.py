"""``sasse experiment select``: the configuration :func:`sasse.select` picks at the
default budget, chosen on held-out training sequences, against every peer on the test
split.

The selection sees the training frames only (its validation split is carved from the
training sequences); the test frames are used once, at the end, to evaluate the chosen
configuration (median over the context's seeds, like every other row) and the peers of
:meth:`Context.peer_rows` on the same descriptors.  Storage is the pose model's
parameters at float16 for SASSE and the peers' own count (descriptor parameters, the
same for all, excluded on both sides).
"""
from __future__ import annotations

import time

import numpy as np

from sasse.experiments.registry import Section, register
from sasse.experiments.standard import TABLE_COLUMNS, fmt_bytes, table_rows, write_rows
from sasse.report import write_csv

__all__ = ["experiment_select", "peer_verdicts"]


def peer_verdicts(chosen: dict, peers: list) -> list[dict]:
    """Per peer: its errors and storage, whether it is no larger than ``chosen``, and
    whether ``chosen`` beats it in translation, in rotation, in both (medians)."""
    out = []
    for p in peers:
        if not np.isfinite(p.get("median_t_m", np.nan)):
            continue
        beats_t = chosen["median_t_m"] < p["median_t_m"]
        beats_r = chosen["median_r_deg"] < p["median_r_deg"]
        out.append({"peer": p["method"], "family": p["family"], "median t (m)": f"{p['median_t_m']:.3f}",
                    "median r (°)": f"{p['median_r_deg']:.2f}", "storage": fmt_bytes(p["storage_bytes"]),
                    "no larger": "yes" if p["storage_bytes"] <= chosen["storage_bytes"] else "no",
                    "sasse better in t": "yes" if beats_t else "no", "in r": "yes" if beats_r else "no",
                    "in both": "yes" if beats_t and beats_r else "no"})
    return out


def experiment_select(ctx, out) -> Section:
    """The configuration selected at the default budget on validation sequences, and the peers."""
    from sasse.estimator import RECOMMENDED, SASSE
    from sasse.selection import DEFAULT_BUDGET, SearchSpace, select

    sec = Section("Selection at the default budget, against the peers")
    Xtr, Ptr, Xte, Pte = ctx.data()
    groups = ctx.dataset.sequences[ctx.train_subset()]
    t0 = time.perf_counter()
    SASSE(**RECOMMENDED, random_state=0).fit(Xtr, Ptr)
    one_fit = time.perf_counter() - t0
    space = SearchSpace(r=(10, 50), n_clusters=(1, 2)) if ctx.quick else SearchSpace()
    sel = select(Xtr, Ptr, DEFAULT_BUDGET, groups=groups, space=space, random_state=0, refit=False, log=ctx.log)
    write_csv(sel.rows(), out / "select_candidates.csv")
    sec.csv(out / "select_candidates.csv")
    chosen = ctx.evaluate_sasse(label=f"{sel.best.label()} (selected)", **sel.params)
    peers = ctx.peer_rows()
    rows = [chosen] + peers
    write_rows(rows, out / "select.csv", "select")
    sec.csv(out / "select.csv")
    verdicts = peer_verdicts(chosen, peers)
    small = [v for v in verdicts if v["no larger"] == "yes" and v["family"] != "floor"]
    lost = [v["peer"] for v in small if v["in both"] == "no"]
    sec.data.update(selection=sel.metadata(), chosen=chosen, verdicts=verdicts, one_fit_s=one_fit)
    sec.text(f"Budget {fmt_bytes(sel.budget_bytes)}, objective `{sel.objective}`, validation on "
             f"{sel.split}; {len(sel.candidates)} candidates ({sum(c.evaluated for c in sel.candidates)} fitted, "
             f"the rest over the budget by their weights alone) in {sel.seconds:.1f} s, against "
             f"{one_fit:.1f} s for one fit of the recommended configuration on the same frames "
             f"({sel.seconds / one_fit:.1f}x).  Chosen: **{sel.best.label()}** ({fmt_bytes(sel.best.storage_bytes)}; "
             f"validation {sel.best.t_median:.3f} m / {sel.best.R_median:.2f}°).")
    sec.text("The ten best candidates on the validation frames (the test split is not read here):")
    sec.text(sel.table(top=10))
    sec.text(f"On the test split (median over {len(ctx.seeds)} seeds), the chosen configuration and the peers on "
             "the same descriptors:")
    sec.table(table_rows(rows), TABLE_COLUMNS)
    sec.text("Peer by peer (\"no larger\": the peer's storage is at most the chosen model's):")
    if verdicts:
        sec.table(verdicts, [(k, k, "{}") for k in verdicts[0]])
    if small:
        sec.text(f"Of the {len(small)} peers no larger than the chosen model (the mean pose aside), it beats "
                 f"{len(small) - len(lost)} in both median errors"
                 + (f"; not {', '.join(lost)}." if lost else "."))
    return sec


register("select", "Selection at the default budget, against the peers")(experiment_select)
