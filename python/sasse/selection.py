"""The best SASSE configuration for a scene and a storage budget, chosen on held-out
training data (docs/architecture.md, "Model selection").

>>> sel = sasse.select(X, poses, budget_bytes=200_000, groups=sequences)   # doctest: +SKIP
>>> sel.estimator.predict(X_query)          # refit on all of X            # doctest: +SKIP
>>> print(sel.table())                      # every candidate              # doctest: +SKIP

The rows of ``X`` must be in acquisition order.  The validation split is carved from
them, never from a test split (the caller passes only training data), by the one rule
of :func:`validation_split`: whole sequences when there are three or more, else
contiguous blocks of each sequence with a gap of frames around them.

Every candidate is fitted on the rest and scored on the held-out rows; the best
candidate whose storage fits the budget is refitted on all rows.  The score is
relative to the mean pose of the selection's training rows (``t_ref``, ``R_ref``: its
median translation and rotation errors on the held-out rows):

* ``"both"`` (default): ``median_i (t_i / t_ref) (R_i / R_ref)``;
* ``"translation"``: ``median_i t_i / t_ref``; ``"rotation"``: ``median_i R_i / R_ref``.

Lower is better; 1 is as good as answering the mean pose.  The budget bounds the bytes
on disk of the file the result writes (:func:`select`, ``budget_bytes``), not the
parameters alone.

Fits share what does not depend on a parameter: the k-means partition and the router
of a (k, cluster space) serve every encoding and r; per part, the descriptor Gram
matrix and its ridge Cholesky factor serve every encoding and r; the label statistics
and their eigendecomposition serve every r.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from sasse import codec, embedding
from sasse.pose import as_poses, mean_rotation, rotation_error_deg, translation_error

__all__ = ["select", "select_images", "select_images_within", "chosen_space", "localizer_file_bytes", "VLAD_SIZES", "Selection", "SearchSpace", "validation_split", "parse_bytes", "DEFAULT_BUDGET",
           "OBJECTIVES"]

#: Budget of ``sasse train`` and :func:`select` when none is given: 256,000 bytes on disk
#: for the whole file (header, sections, metadata; with a landmark map, the map too:
#: :func:`sasse.landmarks.budget.select_map` splits it).  It holds the paper's
#: configuration on a d = 1,024 descriptor at k = 4 (about 470 KB at float16) out, and
#: everything the demo's table lists as small in.
DEFAULT_BUDGET = 256_000
#: Bytes of a budget kept for the selection's record (:meth:`Selection.metadata`) in the
#: file's metadata; a candidate counts its file without the record, plus this.
SELECTION_META_BYTES = 2048
OBJECTIVES = ("both", "translation", "rotation")
#: VLAD codebook sizes K that :func:`select_images` (``sasse train``) tries with a VLAD
#: descriptor: d = 128 K for SIFT.  A larger K gives a longer descriptor, so fewer
#: weights per dimension fit a budget.
VLAD_SIZES = (8, 16, 32)
#: Share of the groups (or blocks) held out for validation.
VALIDATION_FRACTION = 0.2
#: Contiguous blocks of each group's rows when there are fewer than MIN_GROUPS_WHOLE groups.
N_BLOCKS = 10
#: Groups (sequences) from which whole ones are held out; with fewer, blocks of each
#: are (holding out one of two sequences would leave half the frames to fit).
MIN_GROUPS_WHOLE = 3


@dataclass(frozen=True)
class SearchSpace:
    """The configurations :func:`select` tries: the product of the fields.

    ``codes`` are ``(encoding, b)`` pairs (b is ignored by continuous); ``r`` values
    above a part's informative label columns give the same model and are tried once.
    Parts by k-means on the descriptors are tried at every ``n_clusters``; on the camera
    positions (``"positions"`` in ``cluster_on``) at the k of ``position_clusters`` that
    are also in ``n_clusters`` (k = 1 has no partition).  Each (k, space) costs a k-means,
    a router and a ridge factorization per part, the bulk of a fit, so the default tries
    positions at k = 4 only: descriptor parts scored better in 12 of 13 paired
    configurations on the demo scene (docs/results.md, "Encodings and partitions"); and
    k = 2 is left out (its router and parts cost about a fit; on the built-in scenes its
    best candidate ranked 4th and 9th on validation, never first).
    The codes are the paper's (ieee b = 16), gray b = 8 and thermometer b = 16 and 32
    (the sizes that measured best per byte there; docs/results.md); thermometer b = 64 and
    gray b = 16 double L, hence the cost of the label statistics, and are left to a user
    who adds them.
    """
    codes: tuple = (("ieee", 16), ("gray", 8), ("thermometer", 16), ("thermometer", 32), ("continuous", 0))
    r: tuple = (10, 20, 35, 50, 75, 100)
    n_clusters: tuple = (1, 4, 8)
    cluster_on: tuple = ("descriptors", "positions")
    position_clusters: tuple = (4,)
    rotations: tuple = ("quaternion", "hemisphere", "matrix")
    #: Successive halving over the labels: the first partition (k = 1) tries every
    #: (encoding, b, rotation); the others only the ``keep_codes`` of them with the best
    #: validation score there (None: all).  Per partition, the label statistics and the
    #: r sweep of each kept code are most of the work that does not depend on k.
    keep_codes: int | None = 3

    def __post_init__(self):
        from sasse.estimator import CLUSTER_ON

        for enc, b in self.codes:
            codec.check_precision(enc, b if enc != "continuous" else 16)
        if not self.rotations:
            raise ValueError("search space rotations must not be empty")
        if self.keep_codes is not None and (isinstance(self.keep_codes, bool) or
                                            not isinstance(self.keep_codes, (int, np.integer)) or self.keep_codes < 1):
            raise ValueError(f"search space keep_codes must be None or an integer >= 1, got {self.keep_codes!r}")
        for rot in self.rotations:
            codec.check_rotation(rot)
        for name, values, low in (("r", self.r, 1), ("n_clusters", self.n_clusters, 1),
                                  ("position_clusters", self.position_clusters or (1,), 1)):
            if not values or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low
                                 for v in values):
                raise ValueError(f"search space {name} must be a non-empty tuple of integers >= {low}, "
                                 f"got {values!r}")
        if not self.codes or not self.cluster_on or any(c not in CLUSTER_ON for c in self.cluster_on):
            raise ValueError(f"search space needs codes and cluster_on values in {CLUSTER_ON}, "
                             f"got {self.codes!r}, {self.cluster_on!r}")

    def partitions(self):
        """``(k, cluster_on)`` pairs: k = 1 once, then each k on the descriptors and, where
        ``position_clusters`` has it, on the positions."""
        out = []
        for k in sorted(set(int(k) for k in self.n_clusters)):
            if k == 1:
                out.append((1, self.cluster_on[0]))
                continue
            out += [(k, on) for on in self.cluster_on if on == "descriptors" or k in self.position_clusters]
        return out


def parse_bytes(text) -> int:
    """``"200KB"``, ``"1.5MB"``, ``"256KiB"``, ``"65536"`` -> bytes (KB = 1000, KiB = 1024)."""
    if isinstance(text, (int, np.integer)) and not isinstance(text, bool):
        value = int(text)
    else:
        s = str(text).strip().replace(" ", "")
        units = {"": 1, "b": 1, "kb": 1000, "k": 1000, "kib": 1024, "mb": 1000**2, "m": 1000**2, "mib": 1024**2}
        num = s.rstrip("kKmMiIbB")
        unit = s[len(num):].lower()
        try:
            if unit not in units or not num or not np.isfinite(float(num)):
                raise ValueError
            value = int(round(float(num) * units[unit]))
        except (ValueError, OverflowError):
            raise ValueError(f"a storage size must be a number of bytes with an optional unit B, KB, KiB, MB "
                             f"or MiB (e.g. 200KB), got {text!r}") from None
    if value <= 0:
        raise ValueError(f"a storage size must be positive, got {text!r}")
    return value


def validation_split(n: int, groups=None, *, gap: int | None = None):
    """``(train_rows, validation_rows, description)`` of ``n`` training rows in acquisition
    order: the one validation rule of the selection, the map search
    (:func:`sasse.landmarks.budget.select_map`), the latency study and the experiments.

    * ``groups`` (the sequence of each row) with :data:`MIN_GROUPS_WHOLE` or more distinct
      values: whole groups, about a fifth of them (:data:`VALIDATION_FRACTION`, at least
      one), evenly spaced in sorted order;
    * otherwise within each group (every row one group when ``groups`` is None): its rows
      cut into :data:`N_BLOCKS` contiguous blocks in order, blocks 2 and 7 held out, and
      ``gap`` rows (default ``max(2, rows of the group // 100)``) on each side of a
      held-out block left out of training: neighbouring frames are near-duplicates.

    No training row lies within ``gap`` rows of a validation row of the same group.
    Raises ValueError for fewer than ``2 * N_BLOCKS`` rows, a ``groups`` of another
    length, or a negative ``gap``.
    """
    n = int(n)
    if gap is not None and (isinstance(gap, bool) or not isinstance(gap, (int, np.integer)) or gap < 0):
        raise ValueError(f"gap must be an integer >= 0, got {gap!r}")
    g = np.zeros(n, np.intp) if groups is None else np.asarray(groups)
    if g.shape != (n,):
        raise ValueError(f"groups must have one entry per row, shape ({n},), got {g.shape}")
    names = np.unique(g)
    if names.size >= MIN_GROUPS_WHOLE:
        h = max(1, int(round(VALIDATION_FRACTION * names.size)))
        held = names[[int((i + 0.5) * names.size / h) for i in range(h)]]
        val = np.flatnonzero(np.isin(g, held))
        train = np.flatnonzero(~np.isin(g, held))
        return train, val, f"held-out sequence(s) {', '.join(map(str, held))} ({val.size} of {n} frames)"
    if n < 2 * N_BLOCKS:
        raise ValueError(f"selection needs at least {2 * N_BLOCKS} training frames to hold out validation "
                         f"blocks, got {n}")
    h = max(1, int(round(VALIDATION_FRACTION * N_BLOCKS)))
    held = [int((i + 0.5) * N_BLOCKS / h) for i in range(h)]
    val_mask = np.zeros(n, bool)
    drop = np.zeros(n, bool)
    gaps = set()
    for name in names:
        rows = np.flatnonzero(g == name)                 # acquisition order within the group
        m = rows.size
        gp = max(2, m // 100) if gap is None else int(gap)
        gaps.add(gp)
        edges = np.linspace(0, m, N_BLOCKS + 1).astype(np.intp)
        for b in held:
            val_mask[rows[edges[b]:edges[b + 1]]] = True
            drop[rows[max(0, edges[b] - gp):min(m, edges[b + 1] + gp)]] = True
    val = np.flatnonzero(val_mask)
    train = np.flatnonzero(~drop)
    if val.size == 0 or train.size == 0:
        raise ValueError(f"cannot carve validation blocks with a gap of {max(gaps)} frames from {n} training "
                         f"frames")
    gap_text = "/".join(str(x) for x in sorted(gaps))
    if names.size == 1:
        edges = np.linspace(0, n, N_BLOCKS + 1).astype(np.intp)
        where = "frames " + ", ".join(f"{edges[b]}-{edges[b + 1] - 1}" for b in held)
    else:
        where = f"blocks {', '.join(map(str, held))} (from 0) of {N_BLOCKS} of each of {names.size} sequences"
    return train, val, (f"held-out contiguous blocks of {where} ({val.size} of {n} frames; "
                        f"{gap_text} frames on each side left out)")


@dataclass
class Candidate:
    """One configuration and its validation result."""
    params: dict
    descriptor: object = None          # key of X when select() got several descriptors
    storage_bytes: int = 0
    within_budget: bool = True
    t_median: float = float("nan")     # metres, on the validation rows
    R_median: float = float("nan")     # degrees
    score: float = float("nan")        # the objective (lower is better)
    r_effective: tuple = ()            # r of each part after the rank cap
    #: False: not fitted, because W and the router alone (``storage_bytes`` then holds
    #: that lower bound) exceed the budget.
    evaluated: bool = True

    def label(self) -> str:
        from sasse.estimator import preset_label

        p = self.params
        s = preset_label(p)
        rot = p.get("rotation", "quaternion")
        if p["encoding"] == "continuous" and self.r_effective and max(self.r_effective) < codec.label_dim(
                "continuous", 0, rot):
            s = s.replace("continuous", f"continuous r={max(self.r_effective)}")   # fewer columns than values
        if self.descriptor is not None:
            s += f" [{self.descriptor}]"
        return s

    def row(self) -> dict:
        return {"configuration": self.label(), **self.params,
                "descriptor": "" if self.descriptor is None else str(self.descriptor),
                "storage_bytes": self.storage_bytes, "within_budget": self.within_budget,
                "evaluated": self.evaluated, "val_t_median_m": self.t_median, "val_R_median_deg": self.R_median, "score": self.score}


@dataclass
class Selection:
    """What :func:`select` found.  ``estimator``: the best candidate refitted on all rows
    (None with ``refit=False``); ``candidates``: every configuration tried, best first."""
    params: dict                 # SASSE parameters of the chosen candidate (with decoder)
    descriptor: object
    best: Candidate
    candidates: list
    budget_bytes: int
    objective: str
    split: str
    t_ref: float
    R_ref: float
    seconds: float
    estimator: object = None
    skipped: list = field(default_factory=list)   # (configuration, reason)

    def within(self, budget_bytes, refit) -> "Selection":
        """This search restricted to a smaller budget, without searching again: the best
        candidate whose file fits ``budget_bytes``, refitted by ``refit(candidate) ->
        (estimator, bytes on disk)`` (:func:`select`'s ``refit``)."""
        budget = parse_bytes(budget_bytes)
        if budget > self.budget_bytes:
            raise ValueError(f"a selection within {_kb(self.budget_bytes)} cannot answer for a larger budget "
                             f"({_kb(budget)})")
        cands = [replace(c, within_budget=c.evaluated and c.storage_bytes <= budget) for c in self.candidates]
        cands.sort(key=lambda c: (not c.within_budget, c.score, c.storage_bytes))
        if not cands or not cands[0].within_budget:
            small = min(self.candidates, key=lambda c: c.storage_bytes)
            raise ValueError(f"no configuration fits the budget of {_kb(budget)}: the smallest, {small.label()}, "
                             f"takes {_kb(small.storage_bytes)}")
        best, est = _refit_first(cands, budget, refit, lambda *_: None)
        return replace(self, params={**best.params, "decoder": self.params.get("decoder", "sign")},
                       descriptor=best.descriptor, best=best, candidates=cands, budget_bytes=budget,
                       estimator=est)

    def reason(self) -> str:
        """One paragraph: what was chosen and why."""
        within = [c for c in self.candidates if c.within_budget]
        b = self.best
        runner = next((c for c in within if c is not b), None)
        text = (f"{b.label()}: the best validation score ({self.objective}: {b.score:.3g}; median "
                f"{b.t_median:.3g} m / {b.R_median:.3g} deg, mean pose {self.t_ref:.3g} m / {self.R_ref:.3g} deg) "
                f"of {len(within)} candidates within {_kb(self.budget_bytes)} ({len(self.candidates)} tried, "
                f"{self.split}); {_kb(b.storage_bytes)}")
        if runner is not None:
            text += (f"; next: {runner.label()}, score {runner.score:.3g} ({runner.t_median:.3g} m / "
                     f"{runner.R_median:.3g} deg, {_kb(runner.storage_bytes)})")
        return text

    def table(self, top: int | None = None) -> str:
        """Markdown table of the candidates, best first (``top``: only the first rows)."""
        rows = self.candidates if top is None else self.candidates[:top]
        lines = ["| configuration | storage | within budget | val t (m) | val R (deg) | score |",
                 "|---|---:|:---:|---:|---:|---:|"]
        for c in rows:
            if not c.evaluated:
                lines.append(f"| {c.label()} | >= {_kb(c.storage_bytes)} | no | not fitted | | |")
                continue
            lines.append(f"| {c.label()} | {_kb(c.storage_bytes)} | {'yes' if c.within_budget else 'no'} | "
                         f"{c.t_median:.3f} | {c.R_median:.2f} | {c.score:.4f} |")
        return "\n".join(lines)

    def rows(self) -> list[dict]:
        return [c.row() for c in self.candidates]

    def metadata(self) -> dict:
        """What the model file's META keeps (``sasse info`` shows it): at most
        :data:`SELECTION_META_BYTES` - 64 bytes of JSON (the top candidates are cut to
        fit), so the file stays within the budget the candidates were counted under."""
        import json

        m = self._metadata()
        while m["top"] and len(json.dumps(m, sort_keys=True)) > SELECTION_META_BYTES - 64:
            m["top"].pop()
        return m

    def _metadata(self) -> dict:
        return {"budget_bytes": int(self.budget_bytes), "objective": self.objective, "split": self.split,
                "chosen": self.best.label(), "params": self.params,
                "descriptor": None if self.descriptor is None else str(self.descriptor),
                "validation": {"t_median_m": self.best.t_median, "R_median_deg": self.best.R_median,
                               "score": self.best.score, "mean_pose_t_m": self.t_ref, "mean_pose_R_deg": self.R_ref},
                "storage_bytes": int(self.best.storage_bytes), "candidates": len(self.candidates),
                "within_budget": sum(c.within_budget for c in self.candidates), "seconds": round(self.seconds, 2),
                "top": [{"configuration": c.label(), "storage_bytes": int(c.storage_bytes), "score": c.score,
                         "t_median_m": c.t_median, "R_median_deg": c.R_median}
                        for c in [x for x in self.candidates if x.within_budget][:5]]}


def _kb(n) -> str:
    """'30.2 KB'; below 1 KB the bytes ('10 B', not '0.0 KB')."""
    return f"{n / 1000:.1f} KB" if n >= 1000 else f"{int(n)} B"


def _score(t, R, t_ref, R_ref, objective):
    if objective == "translation":
        return float(np.median(t / t_ref))
    if objective == "rotation":
        return float(np.median(R / R_ref))
    return float(np.median((t / t_ref) * (R / R_ref)))


def _check_objective(objective):
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    return objective


def select(X, poses, budget_bytes=DEFAULT_BUDGET, *, groups=None, objective: str = "both",
           space: SearchSpace | None = None, descriptor_bytes=0, dtype: str = "float16", alpha: float = 0.1,
           decoder: str = "sign", random_state=0, n_jobs=None, refit=True, gap: int | None = None,
           log=None, file_bytes=None) -> Selection:
    """Search ``space`` for the configuration with the best validation score whose file
    fits ``budget_bytes`` on disk, and refit it on all rows.

    X : (n, d) descriptors in acquisition order, or a dict ``name -> (n, d_name)`` of
        descriptor candidates of the same frames (e.g. VLAD codebook sizes); then
        ``descriptor_bytes`` is a dict ``name -> bytes`` of each descriptor.
    poses : (n, 7) or (n, 4, 4).  groups : (n,) sequence of each row, or None.
    budget_bytes : int or a string such as "200KB" (:func:`parse_bytes`): bytes on disk of
        the file the result writes, header, section table, padding and metadata included.
        A candidate counts :func:`sasse.model_io.file_bytes` of its model (what
        ``model_io.save`` writes) plus ``descriptor_bytes`` (bytes the descriptor adds to
        the file; 0 for external descriptors) plus :data:`SELECTION_META_BYTES` for the
        selection's record (``Selection.metadata``) in the file's metadata.
    file_bytes : None, or ``file_bytes(estimator, descriptor key) -> int``, the bytes on
        disk of the file the caller writes for a candidate (without the selection's
        record); ``descriptor_bytes`` then serves only the lower bounds that prune
        candidates before they are fitted.
    refit : True: the best candidate refitted on all rows (``Selection.estimator``);
        False: none; a callable ``refit(candidate) -> (estimator, bytes on disk)`` refits
        (e.g. with a descriptor codebook refitted on all images, :func:`select_images`).
        On all rows a part may keep more label columns than on the selection's rows, so
        the first candidate, best first, whose refit still fits the budget is taken.
    Raises ValueError when no candidate fits the budget (naming the smallest one).
    """
    from sasse import model_io
    from sasse.estimator import MIN_PART_SAMPLES, SASSE, PartTooSmallError, _check_X, check_rows

    t_start = time.perf_counter()
    budget = parse_bytes(budget_bytes)
    _check_objective(objective)
    space = SearchSpace() if space is None else space
    if not isinstance(space, SearchSpace):
        raise ValueError(f"space must be a SearchSpace, got {type(space).__name__}")
    SASSE._check_dtype(dtype)
    log = log or (lambda *_: None)
    Xs = dict(X) if isinstance(X, dict) else {None: X}
    if not Xs:
        raise ValueError("X must hold at least one descriptor matrix")
    dbytes = dict(descriptor_bytes) if isinstance(descriptor_bytes, dict) else {None: descriptor_bytes}
    P = as_poses(poses)
    n = P.shape[0]
    for key in list(Xs):
        Xs[key] = np.asarray(_check_X(Xs[key], name="X" if key is None else f"X[{key!r}]"), dtype=np.float64)
        if Xs[key].shape[0] != n:
            raise ValueError(f"X{'' if key is None else f'[{key!r}]'} has {Xs[key].shape[0]} rows but poses has {n}")
        if key not in dbytes:
            raise ValueError(f"descriptor_bytes has no entry for descriptor {key!r}")

    def on_disk(est, key):
        """Bytes on disk of a candidate's file, the selection's record included."""
        base = model_io.file_bytes(est) + int(dbytes[key]) if file_bytes is None else int(file_bytes(est, key))
        return base + SELECTION_META_BYTES
    tr, va, split = validation_split(n, groups, gap=gap)
    Ptr, Pva = P[tr], P[va]
    # The reference: the mean pose of the selection's training rows.
    ref = np.concatenate([mean_rotation(Ptr[:, :4]), Ptr[:, 4:].mean(axis=0)])
    t_ref = max(float(np.median(translation_error(np.broadcast_to(ref[4:], Pva[:, 4:].shape), Pva[:, 4:]))), 1e-9)
    R_ref = max(float(np.median(rotation_error_deg(np.broadcast_to(ref[:4], Pva[:, :4].shape), Pva[:, :4]))), 1e-9)

    candidates, skipped, floors = [], [], []
    all_codes = [(c, rot) for rot in space.rotations for c in space.codes]
    wbytes = 2 if dtype == "float16" else 4          # W and router bytes per weight
    for key, Xall in Xs.items():
        Xtr, Xva = Xall[tr], np.ascontiguousarray(Xall[va], np.float32)
        d = Xall.shape[1]
        codes = all_codes
        for k, on in space.partitions():
            tag = f"k={k}" + (" (positions)" if on == "positions" else "") + ("" if key is None else f" [{key}]")
            proto = SASSE(n_clusters=k, cluster_on=on, alpha=alpha, random_state=random_state, dtype=dtype,
                          decoder=decoder, n_jobs=n_jobs)
            if len(tr) < k * MIN_PART_SAMPLES:
                skipped.append((tag, f"{len(tr)} training frames are too few for {k} parts"))
                continue
            floor = (k * d + (k - 1) * (d + 1)) * wbytes + int(dbytes[key])
            if floor > budget:
                skipped.append((tag, f"the router and one column per part take {_kb(floor)} at least, over "
                                     f"the budget"))
                floors.append((tag, floor))
                continue
            seeds = proto.part_seeds(k)
            try:
                labels, centers, router = proto.partition(Xtr, Ptr, k, seeds[k])
            except PartTooSmallError as e:
                skipped.append((tag, str(e)))
                continue
            svms = getattr(proto, "router_svms_", None)
            parts = [_PartData(Xtr[labels == j], Ptr[labels == j], alpha) for j in range(k)]
            check_X = Xtr[check_rows(len(tr))]
            if codes is not all_codes and len(codes) < len(all_codes):
                left = [c for c in all_codes if c not in codes]
                skipped.append((tag, f"not tried with {len(left)} of {len(all_codes)} (encoding, b, rotation): "
                                     f"outside the {len(codes)} best of the first partition"))
            first = len(candidates)
            for (enc, b), rot in codes:
                bits = codec.check_precision(enc, b if enc != "continuous" else 16)
                stats = [p.label_stats(enc, bits, rot) for p in parts]
                summaries = [p.summary(rot) for p in parts]
                eigs = [s_.cached("syy_eig", lambda s_=s_: embedding.eig_desc(s_.Syy)) for s_ in stats]
                seen = set()
                for r in sorted(set(int(x) for x in space.r)):
                    # Columns each part keeps (the rank cap); an r above every part's rank
                    # is the same model as the smallest r that reaches it: tried once.
                    r_eff = tuple(embedding.columns_kept(s_.Syy, r, e) for s_, e in zip(stats, eigs))
                    if r_eff in seen:
                        continue
                    seen.add(r_eff)
                    params = dict(encoding=enc, precision=b if enc != "continuous" else 16, r=r,
                                  n_clusters=k, cluster_on=on, rotation=rot)
                    # W and the router alone, at the storage dtype: a lower bound of the
                    # storage, so a candidate above the budget by it is not fitted.
                    floor = (sum(r_eff) * d + (k - 1) * (d + 1)) * wbytes + int(dbytes[key])
                    if floor > budget:
                        candidates.append(Candidate(params=params, descriptor=key, storage_bytes=floor,
                                                    within_budget=False, r_effective=r_eff, evaluated=False))
                        continue
                    est = SASSE(**params, alpha=alpha, random_state=random_state, dtype=dtype, decoder=decoder,
                                n_jobs=n_jobs)
                    est.solve(stats, summaries, labels=labels, cluster_centers=centers, router=router,
                              n_features=d, part_seeds=seeds, check_X=check_X)
                    if svms is not None:
                        est.router_svms_ = svms
                    nbytes = on_disk(est, key)
                    pred = est.predict(Xva)
                    t = translation_error(pred[:, 4:], Pva[:, 4:])
                    R = rotation_error_deg(pred[:, :4], Pva[:, :4])
                    candidates.append(Candidate(params=params, descriptor=key, storage_bytes=nbytes,
                                                within_budget=nbytes <= budget, t_median=float(np.median(t)),
                                                R_median=float(np.median(R)),
                                                score=_score(t, R, t_ref, R_ref, objective),
                                                r_effective=tuple(int(x) for x in est.r_)))
            if codes is all_codes and space.keep_codes is not None and len(all_codes) > space.keep_codes:
                codes = _best_codes(candidates[first:], all_codes, space.keep_codes)
            log(f"selection: {tag} done, {len(candidates)} candidates, {time.perf_counter() - t_start:.1f} s")
    if not candidates and floors:
        tag, floor = min(floors, key=lambda f: f[1])
        raise ValueError(f"no configuration fits the budget of {_kb(budget)}: the smallest, {tag}, takes at least "
                         f"{_kb(floor)}")
    if not candidates:
        raise ValueError("no configuration of the search space could be fitted: "
                         + "; ".join(f"{t}: {why}" for t, why in skipped))
    candidates.sort(key=lambda c: (not c.within_budget, c.score, c.storage_bytes))
    if not candidates[0].within_budget:
        small = min(candidates, key=lambda c: c.storage_bytes)
        raise ValueError(f"no configuration fits the budget of {_kb(budget)}: the smallest, {small.label()}, "
                         f"takes {_kb(small.storage_bytes)}")
    best, estimator = candidates[0], None
    if refit is True:
        def refit(c):
            est = SASSE(**c.params, alpha=alpha, random_state=random_state, dtype=dtype, decoder=decoder,
                        n_jobs=n_jobs).fit(Xs[c.descriptor], P)
            return est, on_disk(est, c.descriptor)
    if refit:
        best, estimator = _refit_first(candidates, budget, refit, log)
    sel = Selection(params={**best.params, "decoder": decoder}, descriptor=best.descriptor, best=best, candidates=candidates,
                    budget_bytes=budget, objective=objective, split=split, t_ref=t_ref, R_ref=R_ref,
                    seconds=0.0, skipped=skipped, estimator=estimator)
    sel.seconds = time.perf_counter() - t_start
    return sel


def _refit_first(candidates, budget, refit, log):
    """``(candidate, estimator)``: the first of ``candidates`` (best first) within
    ``budget`` whose refit (``refit(c) -> (estimator, bytes on disk)``) still fits it."""
    for c in (c for c in candidates if c.evaluated and c.storage_bytes <= budget):
        est, nbytes = refit(c)
        if nbytes <= budget:
            return c, est
        log(f"selection: {c.label()} takes {_kb(nbytes)} refitted on all frames, over the budget; next")
    raise ValueError(f"no configuration fits the budget of {_kb(budget)} once refitted on all frames")


def _best_codes(cands, all_codes, keep):
    """The ``keep`` (code, rotation) pairs of ``all_codes`` with the lowest best score
    among ``cands`` (those within the budget if any, else every fitted one), in their
    order in ``all_codes``."""
    def key_of(enc, b, rot):
        return enc, 16 if enc == "continuous" else int(b), rot

    fitted = [c for c in cands if c.evaluated]
    pool = [c for c in fitted if c.within_budget] or fitted
    best = {}
    for c in pool:
        key = key_of(c.params["encoding"], c.params["precision"], c.params.get("rotation", "quaternion"))
        best[key] = min(best.get(key, np.inf), c.score)
    scored = [(best[key_of(e, b, rot)], i) for i, ((e, b), rot) in enumerate(all_codes) if key_of(e, b, rot) in best]
    chosen = sorted(i for _, i in sorted(scored)[:keep])
    return [all_codes[i] for i in chosen] or list(all_codes)


class _PartData:
    """One part's training rows with what every candidate of its partition shares: the
    centred descriptors, the ridge solver of their Gram matrix (primal, or dual when the
    part has fewer rows than d), the pose summary of each rotation representation."""

    def __init__(self, X, P, alpha):
        from sasse.stats import ridge_solver, ridge_solver_dual

        self.P = P
        self._summaries = {}
        self.mean_x = X.mean(axis=0)
        self.Xc = X - self.mean_x
        n, d = X.shape
        self.Sxx = None if n < d else self.Xc.T @ self.Xc
        self.solver = ridge_solver_dual(self.Xc, alpha) if n < d else ridge_solver(self.Sxx, alpha)
        self.alpha = float(alpha)

    def summary(self, rotation):
        from sasse.stats import PoseSummary

        if rotation not in self._summaries:
            self._summaries[rotation] = PoseSummary.from_poses(self.P, rotation)
        return self._summaries[rotation]

    def label_stats(self, encoding, bits, rotation):
        """:class:`PartStats` of this part's labels under an encoding and a rotation
        representation, sharing the descriptor statistics and the ridge solver with
        every other one (the labels as :func:`sasse.stats.accumulate` makes them)."""
        from sasse.stats import PartStats

        sm = self.summary(rotation)
        Y = np.asarray(codec.encode(sm.components(self.P), encoding, bits, sm.lo, sm.hi), np.float64)
        s = PartStats(self.Xc.shape[1], Y.shape[1])
        s.n, s.mean_x, s.Sxx = self.Xc.shape[0], self.mean_x, self.Sxx
        s.mean_y = Y.mean(axis=0)
        Yc = Y - s.mean_y
        s.Sxy = self.Xc.T @ Yc
        s.Syy = Yc.T @ Yc
        s._cache[("ridge", self.alpha)] = self.solver
        return s


def select_images(images, poses, descriptor, budget_bytes=DEFAULT_BUDGET, *, groups=None, vlad_sizes=VLAD_SIZES,
                  n_jobs: int = 1, cache_dir=None, progress: bool = False, seed: int = 0, log=None,
                  metadata=None, dataset=None, local_descriptors=None, **select_kw):
    """:func:`select` from training images: ``(Localizer, Selection)``.

    The local features are extracted once (``descriptor.local``).  With a VLAD
    descriptor every codebook size of ``vlad_sizes`` is a descriptor candidate; other
    descriptors (Fisher vectors) are used as given.  Each codebook is fitted on the
    selection's training rows only, so the held-out rows see neither the regressor nor
    the codebook, and the chosen one is kept: the regressor is refitted on all images'
    descriptors under it.  (A codebook is k-means on at most ``max_samples`` sampled
    local features, 100,000 by default, so refitting it on all images would change
    little and cost a k-means per candidate size.)  ``budget_bytes`` bounds the file
    ``Localizer.save(path, metadata={**metadata, "selection": sel.metadata()}, dataset=dataset)`` writes
    (:func:`localizer_file_bytes`).  ``local_descriptors``: the images' ``descriptor.local``
    features when already extracted.  ``select_kw`` go to :func:`select`.
    """
    return select_images_within(images, poses, descriptor, [budget_bytes], groups=groups, vlad_sizes=vlad_sizes,
                                n_jobs=n_jobs, cache_dir=cache_dir, progress=progress, seed=seed, log=log,
                                metadata=metadata, dataset=dataset, local_descriptors=local_descriptors,
                                **select_kw)[0]


def select_images_within(images, poses, descriptor, budgets, *, groups=None, vlad_sizes=VLAD_SIZES,
                         n_jobs: int = 1, cache_dir=None, progress: bool = False, seed: int = 0, log=None,
                         metadata=None, dataset=None, local_descriptors=None, codebook_samples=None,
                         fitted=None, **select_kw):
    """:func:`select_images` at each budget of ``budgets``: a list of ``(Localizer,
    Selection)``, from one extraction (or ``local_descriptors``, the images' features
    already extracted), one codebook per size and one search (at the largest budget;
    each smaller one takes the best candidate within it, :meth:`Selection.within`); None
    for a budget that nothing fits (of several).  ``fitted``: ``{K: fitted
    ImageDescriptor}`` of codebook sizes already fitted (by an earlier selection), used
    as they are; ``codebook_samples``: local descriptors sampled for each codebook's
    k-means (default the descriptor's ``max_samples``)."""
    from sasse import model_io
    from sasse.features.descriptor import ImageDescriptor
    from sasse.features.extract import extract
    from sasse.features.vlad import VLAD
    from sasse.localizer import Localizer

    images = list(images)
    P = as_poses(poses)
    if len(images) != P.shape[0]:
        raise ValueError(f"got {len(images)} images but {P.shape[0]} poses")
    budgets = [parse_bytes(b) for b in budgets]
    if not budgets:
        raise ValueError("budgets must not be empty")
    log = log or (lambda *_: None)
    tr, _, _ = validation_split(len(images), groups, gap=select_kw.get("gap"))
    locs = local_descriptors if local_descriptors is not None else \
        extract(images, descriptor.local, n_jobs=n_jobs, cache_dir=cache_dir, progress=progress).descriptors
    is_vlad = isinstance(descriptor.aggregator, VLAD)
    sizes = tuple(vlad_sizes) if is_vlad else (None,)
    if is_vlad and (not sizes or any(isinstance(K, bool) or not isinstance(K, (int, np.integer)) or K < 1
                                     for K in sizes)):
        raise ValueError(f"vlad_sizes must be positive integers, got {vlad_sizes!r}")

    def make(K):
        if K is None:
            return descriptor
        agg = descriptor.aggregator
        return ImageDescriptor(descriptor.local, VLAD(n_clusters=int(K), intra_norm=agg.intra_norm,
                                                      power_norm=agg.power_norm, l2_norm=agg.l2_norm,
                                                      max_samples=agg.max_samples if codebook_samples is None
                                                      else int(codebook_samples), backend=agg.backend,
                                                      random_state=seed))

    select_kw.setdefault("random_state", seed)
    Xs, dbytes, descs = {}, {}, {}
    # Every codebook size fits on the same sample (the one each VLAD would draw itself),
    # gathered once without stacking every training descriptor.
    fitted = dict(fitted or {})
    sample = None
    if is_vlad and any(K not in fitted for K in sizes):
        sample = _codebook_sample([locs[i] for i in tr], make(sizes[0]).aggregator.max_samples, seed)
        log(f"selection: each VLAD codebook is k-means on the same {len(sample):,} sampled local descriptors")
    for K in sizes:
        desc = fitted[K] if K in fitted else make(K).fit(sample if is_vlad else [locs[i] for i in tr])
        name = None if K is None else f"VLAD K={int(K)}"
        Xs[name] = desc.aggregator.transform(locs)
        dbytes[name] = model_io.sections_bytes(desc.sections())       # a lower bound of what it adds
        descs[name] = desc
        log(f"selection: descriptor {desc.kind if K is None else name}, d = {desc.dim}")
    meta = dict(metadata or {})

    def file_bytes(est, key):
        return localizer_file_bytes(est, descs[key], metadata=meta, dataset=dataset)

    def refit(c):
        est = _sasse(c, select_kw).fit(Xs[c.descriptor], P)
        return est, file_bytes(est, c.descriptor) + SELECTION_META_BYTES

    top = max(budgets)
    sel = select(Xs, P, top, groups=groups, descriptor_bytes=dbytes, refit=refit if len(budgets) == 1 else False,
                 log=log, file_bytes=file_bytes, **select_kw)
    out = []
    for b in budgets:
        try:
            s = sel if sel.estimator is not None and b == top else sel.within(b, refit)
        except ValueError as e:
            if len(budgets) == 1:
                raise
            log(f"selection: nothing within {_kb(b)}: {e}")
            out.append(None)
            continue
        out.append((Localizer(s.estimator, descs[s.descriptor]), s))
    return out


def _codebook_sample(locals_, max_samples, seed) -> np.ndarray:
    """The rows :func:`sasse.features.vlad.sample_descriptors` draws from a list of
    ``(n_i, D)`` local descriptors (at most ``max_samples``, seeded), gathered from the
    list without stacking it first: the training's largest temporary (1,000 images of
    1,000 RootSIFT features stack to 512 MB) becomes the sample's size."""
    arrs = [np.asarray(a) for a in locals_]
    if not arrs:
        raise ValueError("need local descriptors of at least one image, got none")
    dims = {a.shape[1] for a in arrs if a.ndim == 2}
    if len(dims) != 1 or any(a.ndim != 2 for a in arrs):
        raise ValueError(f"local descriptors must all have shape (n_i, D) with one D, got D in {sorted(dims)}")
    starts = np.cumsum([0] + [len(a) for a in arrs])
    N = int(starts[-1])
    rows = np.arange(N) if N <= max_samples else \
        np.sort(np.random.default_rng(seed).choice(N, max_samples, replace=False))
    img = np.searchsorted(starts, rows, side="right") - 1
    out = np.empty((len(rows), dims.pop()), np.float32)
    for i in np.unique(img):
        sel = img == i
        out[sel] = arrs[i][rows[sel] - starts[i]]
    if not np.isfinite(out).all():
        raise ValueError("local descriptors must be finite")
    return out


def chosen_space(selection) -> tuple:
    """``(SearchSpace, vlad_sizes)`` holding only ``selection``'s chosen configuration (its
    code, r, partition and rotation; its VLAD codebook size, or None for another
    descriptor): :func:`select_images` over it refits that configuration on other frames
    without searching again."""
    p = selection.params
    k, on = int(p["n_clusters"]), p.get("cluster_on", "descriptors")
    space = SearchSpace(codes=((p["encoding"], int(p["precision"]) if p["encoding"] != "continuous" else 0),),
                        r=(int(p["r"]),), n_clusters=(k,), cluster_on=(on,),
                        position_clusters=(k,) if on == "positions" else (), rotations=(p.get("rotation", "quaternion"),),
                        keep_codes=None)
    name = selection.descriptor
    sizes = None if name is None else (_vlad_size(name),)
    return space, sizes


def _vlad_size(name) -> int:
    """K of a descriptor candidate's name (``"VLAD K=16"``, as :func:`select_images_within` names them)."""
    return int(str(name).rsplit("=", 1)[1])


def localizer_file_bytes(estimator, descriptor=None, landmarks=None, metadata=None, dataset=None) -> int:
    """Bytes on disk of the file ``Localizer(estimator, descriptor)`` with ``landmarks``
    writes (``Localizer.save``: the descriptor's metadata and sections, then the map's
    sections; ``metadata`` merged over them)."""
    from sasse import model_io

    meta = {"descriptor": {"kind": "external"} if descriptor is None else descriptor.metadata()}
    meta.update(metadata or {})
    extra = [] if descriptor is None else descriptor.sections()
    if landmarks is not None:
        extra += landmarks.sections()
    kind = "external" if descriptor is None else descriptor.kind
    return model_io.file_bytes(estimator, metadata=meta, dataset=dataset, descriptor=kind, extra_sections=extra)


def _sasse(c, kw):
    from sasse.estimator import SASSE

    keep = {k: kw[k] for k in ("alpha", "dtype", "decoder", "n_jobs") if k in kw}
    return SASSE(**c.params, random_state=kw["random_state"], **keep)
