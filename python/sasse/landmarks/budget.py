"""The one validation search over map settings: a model file (or a landmark map) that
fits a byte budget on disk, its settings chosen on validation frames carved from the
training sequences (:func:`select_map`).

A candidate is a :class:`MapSetting`: the split of the budget between the SASSE part
(pose model, descriptor, metadata) and the map, the map's PQ layout and landmark count,
and the candidate mode of the query (:data:`CANDIDATE_MODES`).  Later settings (the
query's feature extractor, shards) are new fields of that dataclass with a default, and
new values in the list the search tries; not new searches.

Bytes of a map as written (:func:`map_bytes`, each section with its 16-byte header and
padding to 8 bytes): ``CAMK`` 40, ``LMPQ`` 16 + 2 * 2**bits * D (float16 codebook),
``LMKS`` 44 + n (6 + m), D = 128 (RootSIFT); a built map is measured exactly
(:func:`sasse.model_io.sections_bytes` of its sections) and shrunk if it is over.

Score of a candidate: the share of validation frames refined *and* within 5 cm / 5 deg
(a frame that falls back counts as infinitely wrong), then the lower median translation
error.  Candidates whose share is within one standard error (``sqrt(p (1 - p) / V)`` of
the best share p on V frames) of the best tie; among them, those within one standard
error of the best share within 2 cm / 2 deg tie again (the finer threshold decides
where the coarse one saturates: at 100 % its band is empty and every setting that
reaches it ties), and that tie goes to the cheaper query (:meth:`MapSetting.cost`: the
candidate mode, then fewer landmarks, then fewer PQ sub-quantizers, then the smaller
file).  Successive halving: every setting is first localized on :data:`FIRST_RUNG` of
the validation frames, and the choice is made among the :data:`KEEP_FINAL` survivors
localized on all of them.

Validation split: the one rule, :func:`sasse.selection.validation_split` (whole
sequences when there are three or more, else blocks of each with a gap of frames
around them, so no near-duplicate neighbour of a validation frame is in the map).
Test frames are never seen.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from sasse.selection import parse_bytes  # noqa: F401  (the one byte-size parser: KB = 1000, KiB = 1024)
from sasse.selection import validation_split  # noqa: F401  (the one validation rule)

__all__ = ["PQ_GRID", "CANDIDATE_MODES", "SASSE_SHARES", "COUNT_FRACTIONS", "MapSetting", "map_bytes",
           "landmarks_for_budget", "map_within", "validation_split", "select_map", "parse_bytes"]

#: PQ layouts the budget search tries: (m sub-quantizers, bits per code).
PQ_GRID = ((8, 4), (16, 4), (8, 6), (16, 6), (32, 6), (16, 8), (32, 8))
#: The fewest landmarks a candidate may have (below it the layout is skipped).
MIN_LANDMARKS = 200
#: Candidate modes of a refined query, cheapest first: the landmarks visible from the
#: SASSE prior; those, then every landmark when that falls back; every landmark.
#: Values: the ``LandmarkMap.localize`` options of the mode.
CANDIDATE_MODES = {"prior": {"restrict_to_prior": True, "retry_all": False},
                   "prior then all": {"restrict_to_prior": True, "retry_all": True},
                   "all": {"restrict_to_prior": False, "retry_all": False}}
#: Shares of a whole-file budget offered to the SASSE part (pose model, descriptor and
#: metadata) in the split search; the map gets the bytes the chosen SASSE file leaves.
SASSE_SHARES = (0.12, 0.2, 0.35)
#: Landmark counts tried per kept layout, as fractions of the largest count that fits.
COUNT_FRACTIONS = (1.0, 0.5)
#: Bytes of a whole-file budget kept for the search's record in the file's metadata
#: (``report["metadata"]``, what ``sasse train`` stores as ``map_search``).
MAP_META_BYTES = 256
#: Layouts kept from the first stage (every layout at the largest count, mode "all").
KEEP_LAYOUTS = 2
#: Validation frames of the first rung of the successive halving: every setting is
#: localized on this many (evenly spaced), the :data:`KEEP_FINAL` survivors on all.
FIRST_RUNG = 20
KEEP_FINAL = 4
#: Validation frames the survivors are localized on (evenly spaced, at most): enough
#: for the acceptance's cap of 1 % wrong refined frames to mean something.  On 60
#: frames that cap is "no wrong frame", which a 5 % wrong rate passes with probability
#: 0.95^60 = 0.05 and a 2 % rate with 0.30; on 200 it allows 2, which a 5 % rate passes
#: with probability 0.002 (binomial).
MAX_VALIDATION = 200


@dataclass(frozen=True)
class MapSetting:
    """One candidate of :func:`select_map`.

    ``sasse_budget``: bytes on disk offered to the SASSE part (None: the map has a budget
    of its own); ``pq_m`` x ``pq_bits``: the PQ layout; ``n_landmarks``; ``mode``: a key
    of :data:`CANDIDATE_MODES`.  A field added here (with a default) is a new dimension
    of the one search.
    """
    pq_m: int
    pq_bits: int
    n_landmarks: int
    mode: str = "prior then all"
    sasse_budget: int | None = None

    def __post_init__(self):
        if self.mode not in CANDIDATE_MODES:
            raise ValueError(f"candidate mode must be one of {tuple(CANDIDATE_MODES)}, got {self.mode!r}")

    def cost(self) -> tuple:
        """The tie order, cheaper first: mode, landmarks, sub-quantizers, SASSE bytes."""
        return (list(CANDIDATE_MODES).index(self.mode), self.n_landmarks, self.pq_m, self.pq_bits,
                self.sasse_budget or 0)

    def label(self) -> str:
        s = f"PQ {self.pq_m}x{self.pq_bits}, {self.n_landmarks} landmarks, mode '{self.mode}'"
        return s if self.sasse_budget is None else f"SASSE <= {self.sasse_budget:,} B, " + s


def map_bytes(n: int, m: int, bits: int, dim: int = 128) -> int:
    """Bytes on disk of the three map sections for n landmarks, PQ m x bits: bodies,
    16-byte section headers and padding (see module doc)."""
    from sasse.landmarks.mapfile import _CAM, _LM, _PQ
    from sasse.model_io import SECTION_HEADER_BYTES as H

    def pad(b):
        return b + (-b) % 8

    return (H + pad(_CAM.size)) + (H + pad(_PQ.size + 2 * (1 << bits) * dim)) + (H + pad(_LM.size + n * (6 + m)))


def landmarks_for_budget(budget_bytes: int, m: int, bits: int, dim: int = 128) -> int:
    """The largest n with ``map_bytes(n, m, bits) <= budget_bytes`` (0 if none)."""
    n = max(0, (int(budget_bytes) - map_bytes(0, m, bits, dim)) // (6 + m))
    while map_bytes(n + 1, m, bits, dim) <= budget_bytes:         # padding: a row may fit in it
        n += 1
    while n > 0 and map_bytes(n, m, bits, dim) > budget_bytes:
        n -= 1
    return n


def map_within(pool, n_frames, intrinsics, n, m, bits, limit, *, min_per_frame=20, max_features=1000, seed=0):
    """``(map, stats, bytes on disk)``: :func:`sasse.landmarks.build.map_from_pool` of ``n``
    landmarks, PQ m x bits, shrunk while its sections (:func:`sasse.model_io.sections_bytes`)
    are over ``limit`` bytes."""
    from sasse import model_io
    from sasse.landmarks.build import map_from_pool

    while True:
        data, stats = map_from_pool(pool, n_frames, intrinsics, n_landmarks=n, pq_m=m, pq_bits=bits,
                                    min_per_frame=min_per_frame, max_features=max_features, seed=seed)
        nbytes = model_io.sections_bytes(data.sections())
        if nbytes <= limit or n <= 1:
            return data, stats, nbytes
        n = len(data) - -(-(nbytes - limit) // (6 + m))


def _errors(data, feats, truth, priors, mode="all", n_jobs=1, acceptance=None):
    """(translation errors (V,), rotation errors (V,) in metres and degrees; inf where
    the query falls back) of a map localizing ``feats`` from ``priors`` in ``mode``,
    refining under ``acceptance`` ``(min_inliers, min_inlier_ratio)`` (None: the
    header's); in ``n_jobs`` threads."""
    from sasse._core.landmarks import LandmarkQueryOptions
    from sasse.landmarks.acceptance import localize_frames, refined_errors

    size = (int(data.intrinsics["width"]), int(data.intrinsics["height"]))
    opts = LandmarkQueryOptions(image_width=size[0], image_height=size[1], **CANDIDATE_MODES[mode])
    if acceptance is not None:
        opts.min_inliers, opts.min_inlier_ratio = int(acceptance[0]), float(acceptance[1])
    return refined_errors(localize_frames(data, feats, priors, opts, n_jobs), truth)


def _score(data, feats, truth, priors=None, mode="all", threshold_m=0.05, threshold_deg=5.0, per_frame=False,
           n_jobs=1, acceptance=None):
    """(share refined and within the thresholds, median translation error; with
    ``per_frame`` also the boolean per frame) of a map localizing ``feats`` from
    ``priors`` (default the true poses, used only by the prior modes) in ``mode``, under
    ``acceptance`` (:func:`_errors`)."""
    te, re = _errors(data, feats, truth, truth if priors is None else priors, mode, n_jobs, acceptance)
    ok = (te < threshold_m) & (re < threshold_deg)
    out = (float(np.mean(ok)), float(np.median(te)))
    return out + (ok,) if per_frame else out


def _tied(rows, key):
    """The rows whose share ``key`` is within one standard error (``sqrt(p (1 - p) / V)``,
    V the validation frames) of the best share p among them."""
    p = max(r[key] for r in rows)
    se = math.sqrt(p * (1 - p) / max(1, max(r["validation_frames"] for r in rows)))
    return [r for r in rows if r[key] >= p - se - 1e-12]


def _tie(rows):
    """The rows the tie rule chooses among (module doc): tied within 5 cm / 5 deg, then
    among those, tied within 2 cm / 2 deg."""
    return _tied(_tied(rows, "val_within_5cm_5deg"), "val_within_2cm_2deg")


def _survivors(rows, keep):
    """The rows of a first rung that go on to every validation frame: at most ``keep``,
    half of them the cheapest (:meth:`MapSetting.cost`) of the tie (:func:`_tie`, what
    the tie rule would take), the rest the best by share, then share within 2 cm / 2 deg,
    then median error."""
    if not rows:
        return []
    tied = sorted(_tie(rows), key=lambda r: r["setting"].cost())
    out = tied[:max(1, keep // 2)]
    for r in sorted(rows, key=lambda r: (-r["val_within_5cm_5deg"], -r["val_within_2cm_2deg"], r["val_median_m"],
                                         r["setting"].cost())):
        if len(out) >= keep:
            break
        if all(r is not o for o in out):
            out.append(r)
    return out


def _inputs(train, source):
    """(images, poses, sequences, intrinsics, source, pool kwargs) of a Dataset or a dict."""
    from sasse.landmarks.build import dataset_sources

    if hasattr(train, "image_paths"):
        src, kw = dataset_sources(train, source)
        return list(train.image_paths), np.asarray(train.poses, float), np.asarray(train.sequences), \
            dict(train.intrinsics), src, kw
    need = ("images", "poses", "sequences", "intrinsics")
    missing = [k for k in need if k not in train]
    if missing:
        raise ValueError(f"select_map needs a Dataset or a dict with {need}; missing {missing}")
    src = train.get("source", source)
    if src == "auto":
        src = "depth" if train.get("depths") is not None else "sfm" if train.get("sfm") is not None else "triangulate"
    kw = {k: train[k] for k in ("depths", "sfm") if train.get(k) is not None}
    return list(train["images"]), np.asarray(train["poses"], float), np.asarray(train["sequences"]), \
        dict(train["intrinsics"]), src, kw


def _depth_pools(feats, depths, poses, intrinsics, fit, voxel):
    """``{"fit": pool, "all": pool}`` of the depth source (:func:`sasse.landmarks.build.landmark_pool`
    of the fit frames and of every frame) from one pass over the depth maps, each read,
    back-projected and dropped in turn (a map of 640 x 480 float32 is 1.2 MB: a thousand
    of them held at once were most of the training's peak memory).  An observation is
    kept as (frame, keypoint index), its descriptor read from ``feats`` where the
    deduplication needs it (:class:`_FeatureRows`), not copied into the pool (the
    observations of a thousand frames are several hundred MB of float32 descriptors).
    The observations of a frame do not depend on the others, so the fit pool is the
    deduplication of the fit frames' observations, frames renumbered in fit order: the
    pools ``landmark_pool(..., counts=True)`` gives, element for element."""
    from sasse.datasets.camera import camera_of
    from sasse.landmarks.build import landmarks_from_depth, read_depth_png, voxel_dedupe

    camera = camera_of(intrinsics)
    K = np.array(camera.K)
    if len(depths) != len(poses):
        raise ValueError("source 'depth' needs one depth map per frame")
    P, KI, F = [], [], []
    for f, (feat, d, pose) in enumerate(zip(feats, depths, poses)):
        z = d if isinstance(d, np.ndarray) else read_depth_png(d)
        # the keypoints' indices ride along as a one-column "descriptor": the kept rows
        idx = np.arange(len(feat[0]), dtype=np.float64)[:, None]
        p, ki, _ = landmarks_from_depth([(feat[0], idx)], [z], pose[None], K, camera=camera)
        P.append(p)
        KI.append(ki[:, 0].astype(np.int64))
        F.append(np.full(len(p), f))
    P, KI, F = np.concatenate(P), np.concatenate(KI), np.concatenate(F)
    renumber = np.full(len(poses), -1)
    renumber[fit] = np.arange(len(fit))
    keep = np.flatnonzero(renumber[F] >= 0)
    keep = keep[np.argsort(renumber[F[keep]], kind="stable")]
    fit_pool = voxel_dedupe(P[keep], _FeatureRows(feats, F[keep], KI[keep]), renumber[F[keep]], voxel, counts=True)
    all_pool = voxel_dedupe(P, _FeatureRows(feats, F, KI), F, voxel, counts=True)
    return {"fit": fit_pool[:3] + (len(keep), fit_pool[3]), "all": all_pool[:3] + (len(P), all_pool[3])}


class _FeatureRows:
    """Descriptors of observations ``(frame[i], index[i])`` of per-frame features
    ``feats`` (``(keypoints, descriptors)``), gathered when indexed: ``rows[c]`` is
    ``[feats[frame[j]][1][index[j]] for j in c]``, what
    :func:`sasse.landmarks.build.voxel_dedupe` reads, without a stacked copy."""

    def __init__(self, feats, frame, index):
        self.feats, self.frame, self.index = feats, np.asarray(frame), np.asarray(index)
        first = next((f[1] for f in feats if len(f[1])), np.zeros((0, 128), np.float32))
        self.shape, self.dtype = (len(self.frame), first.shape[1]), first.dtype

    def __len__(self):
        return len(self.frame)

    def __getitem__(self, rows):
        frame, index = self.frame[rows], self.index[rows]
        if np.ndim(frame) == 0:
            return self.feats[int(frame)][1][int(index)]
        out = np.empty((len(frame),) + self.shape[1:], self.dtype)
        for j, (f, k) in enumerate(zip(frame, index)):
            out[j] = self.feats[f][1][k]
        return out

    def __array__(self, dtype=None, copy=None):
        out = self[np.arange(len(self))]
        return out if dtype is None else out.astype(dtype)


def _choose(rows):
    """The chosen row of scored candidates: the best share within 5 cm / 5 deg, then
    within 2 cm / 2 deg, ties within one standard error going to the cheaper setting
    (module doc)."""
    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        return None
    # settings whose acceptance keeps the wrong refined frames under the cap come first
    ok = [r for r in ok if r.get("acceptance_met", True)] or ok
    return min(_tie(ok), key=lambda r: (r["setting"].cost(), -r["val_within_5cm_5deg"], -r["val_within_2cm_2deg"],
                                        r["val_median_m"]))


def _row(setting, within, med, n_val, nbytes, status="ok", within_2cm=float("nan")):
    return {"setting": setting, **asdict(setting), "bytes": nbytes, "validation_frames": n_val,
            "val_within_5cm_5deg": within, "val_within_2cm_2deg": within_2cm, "val_median_m": med, "status": status}


def select_map(train, budget_bytes, *, source: str = "auto", validation=None, features=None,
               pq_grid=PQ_GRID, max_validation: int = MAX_VALIDATION, max_features: int = 1000, voxel: float = 0.02,
               min_per_frame: int = 20, seed: int = 0, pools=None, log=None, descriptor=None,
               sasse_shares=SASSE_SHARES, count_fractions=COUNT_FRACTIONS, modes=None,
               keep_layouts: int = KEEP_LAYOUTS, priors=None, metadata=None, dataset=None, select_kw=None,
               n_jobs: int = 1, cache_dir=None, refit_chosen: bool = True, first_rung: int = FIRST_RUNG,
               keep_final: int = KEEP_FINAL, pool_out=None):
    """The one validation search over map settings, within ``budget_bytes`` on disk (int
    or ``"256KB"``): ``(map, report)``.

    train : the training split (a :class:`sasse.datasets.Dataset`) or a dict with
        ``images, poses, sequences, intrinsics`` and ``depths`` or ``sfm`` (see
        :func:`sasse.landmarks.build.landmark_pool`).
    descriptor : None: ``budget_bytes`` bounds the map's sections alone (``--map-budget``),
        and the modes that need a SASSE prior are tried only with ``priors`` (a (T, 7)
        pose per training frame, from a model that did not see it).  An
        :class:`~sasse.features.descriptor.ImageDescriptor`: ``budget_bytes`` bounds the
        whole file, and the split is searched too: the SASSE part is selected
        (:func:`sasse.selection.select_images_within`) at each share of
        ``sasse_shares`` on the fit frames, the map gets the bytes it leaves, and its
        priors are what the candidate modes start from; the chosen share is selected
        again on every training frame (``report["localizer"]``, ``report["selection"]``;
        the map is attached; ``metadata`` and ``dataset`` are what the caller's
        ``Localizer.save`` adds, counted in the file).
    validation : (fit indices, validation indices) into ``train``; default the one rule,
        :func:`sasse.selection.validation_split` of its sequences.  At most
        ``max_validation`` validation frames (evenly spaced) are localized per candidate.
    features : precomputed :func:`~sasse.landmarks.build.rootsift` per training frame.
    pools : a dict that keeps the landmark pools (keys ``fit``, ``all``) between calls on
        the same frames, features and source (a budget sweep builds them once).
    pool_out : a dict that receives the pool of every training frame the map is selected from
        and the selection's settings (:func:`sasse.landmarks.build.keep_pool`; for
        ``sasse update``).

    The search, pruned before anything is localized twice: (1) every PQ layout of
    ``pq_grid`` at the largest landmark count that fits the largest map budget, mode
    "all"; (2) the ``keep_layouts`` best of them at each split (a share whose SASSE
    model is a smaller share's again is not tried twice), each fraction of
    ``count_fractions`` of the largest count, each candidate mode of ``modes`` (default
    every mode a prior allows); (1) and (2) are localized on ``first_rung`` evenly spaced
    validation frames, and only ``keep_final`` survivors (:func:`_survivors`) on every
    validation frame (successive halving; the others are listed as pruned).  One landmark
    pool (the depth source: one pass over the depth maps, :func:`_depth_pools`) and one
    feature extraction serve every candidate; validation frames are localized in
    ``n_jobs`` threads.  The chosen setting (:func:`_choose`, over the survivors) is
    rebuilt from every training frame; with ``refit_chosen`` the SASSE configuration
    chosen at its share is refitted on every training frame instead of searched for
    again (the search again if the refit no longer fits).

    Returns ``(map, report)``: report has ``budget_bytes``, ``source``, ``chosen`` (m,
    bits, n, bytes on disk, mode, sasse_budget, setting), ``line`` (one line saying what
    was chosen), ``candidates`` (one row per setting with its validation score), ``split``
    and ``seconds``.  ValueError when no setting fits the budget.
    """
    from sasse.landmarks.acceptance import OUTCOME_KEYS, FrameOutcomes, choose_acceptance, matching_outcomes
    from sasse.landmarks.build import keep_pool, landmark_pool, rootsift

    t0 = time.perf_counter()
    budget = parse_bytes(budget_bytes)
    log = log or (lambda *_: None)
    if modes is None:
        modes = tuple(CANDIDATE_MODES) if (descriptor is not None or priors is not None) else ("all",)
    for mode in modes:
        MapSetting(1, 1, 1, mode)                                   # an unknown mode is an error
    if any(m != "all" for m in modes) and descriptor is None and priors is None:
        raise ValueError(f"candidate modes {tuple(m for m in modes if m != 'all')} need a SASSE prior: give "
                         f"descriptor= (the split search) or priors=")
    images, poses, seqs, intr, src, kw = _inputs(train, source)
    T = len(poses)
    feats = features if features is not None else [rootsift(im, max_features) for im in images]
    if len(feats) != T:
        raise ValueError(f"features must have one entry per training frame ({T}), got {len(feats)}")
    if validation is not None:
        fit, val = validation
        split = "given fit and validation frames"
    else:
        fit, val, split = validation_split(len(seqs), seqs)
    fit, val = np.asarray(fit, int), np.asarray(val, int)
    if np.intersect1d(fit, val).size:
        raise ValueError("the fit and validation frames overlap")
    val_q = val[np.unique(np.linspace(0, len(val) - 1, min(max_validation, len(val))).round().astype(int))]
    if priors is not None:
        priors = np.asarray(priors, float)
        if priors.shape != (T, 7):
            raise ValueError(f"priors must have shape ({T}, 7), one pose per training frame, got {priors.shape}")

    def sub_kw(idx):
        out = {}
        if "depths" in kw:
            out["depths"] = [kw["depths"][i] for i in idx]
        if "sfm" in kw:
            from sasse.landmarks.sfm import SfmTracks

            t = kw["sfm"]
            new = np.full(T, -1)
            new[idx] = np.arange(len(idx))
            keep = new[t.frame] >= 0
            out["sfm"] = SfmTracks(t.xyz, t.point[keep], new[t.frame[keep]], t.xy[keep])
        return out

    pools = {} if pools is None else pools
    if src == "depth" and not ("fit" in pools and "all" in pools):
        pools.update(_depth_pools(feats, kw["depths"], poses, intr, fit, voxel))
    if "fit" not in pools:
        pools["fit"] = landmark_pool([feats[i] for i in fit], poses[fit], seqs[fit], intr, source=src,
                                     voxel=voxel, **sub_kw(fit))
    fit_pool = pools["fit"]
    val_feats, val_truth = [feats[i] for i in val_q], poses[val_q]

    def build(pool, n_frames, n, m, bits, limit):
        """A map of at most ``limit`` bytes on disk (shrunk when the sections say it is over)."""
        return map_within(pool, n_frames, intr, n, m, bits, limit, min_per_frame=min_per_frame,
                          max_features=max_features, seed=seed)

    # The split: the SASSE part at each share, fitted on the fit frames; its file bytes
    # leave the map budget, its poses of the validation frames are the priors.
    shares = {None: (budget, priors[val_q] if priors is not None else val_truth)}
    sasse_kw = dict(select_kw or {})
    if descriptor is not None:
        from sasse.features.extract import extract
        from sasse.selection import SELECTION_META_BYTES, localizer_file_bytes, select_images_within

        # One extraction: a descriptor on the map's features takes the map's descriptors.
        shared = descriptor.local.kind == "rootsift-map" and descriptor.local.max_features == max_features
        dlocs = [f[1] for f in feats] if shared else None
        budgets = sorted({int(round(f * budget)) for f in sasse_shares})
        fitted = select_images_within([images[i] for i in fit], poses[fit], descriptor, budgets,
                                      groups=seqs[fit], n_jobs=n_jobs, cache_dir=cache_dir, seed=seed,
                                      metadata=metadata, dataset=dataset,
                                      local_descriptors=None if dlocs is None else [dlocs[i] for i in fit],
                                      **sasse_kw)
        vlocs = [dlocs[i] for i in val_q] if shared else \
            extract([images[i] for i in val_q], descriptor.local, n_jobs=n_jobs, cache_dir=cache_dir).descriptors
        shares = {}
        inner = {b: None if got is None else got[1] for b, got in zip(budgets, fitted)}
        inner_desc = {b: None if got is None else got[0].descriptor for b, got in zip(budgets, fitted)}
        for b, got in zip(budgets, fitted):
            if got is None:
                log(f"  split: no SASSE configuration fits {b:,} B; that share is not tried")
                continue
            loc = got[0]
            used = localizer_file_bytes(loc.estimator, loc.descriptor, metadata=metadata,
                                        dataset=dataset) + SELECTION_META_BYTES + MAP_META_BYTES
            pr = loc.core.predict_batch(np.asarray(loc.descriptor.aggregator.transform(vlocs), np.float32))
            same = next((c for c, (left, p) in shares.items() if left == budget - used and np.array_equal(p, pr)), None)
            if same is not None:               # the smaller share's model again: the same candidates
                log(f"  split: SASSE <= {b:,} B chose the model of {same:,} B ({used:,} B on disk); not tried again")
                continue
            shares[b] = (budget - used, pr)
            log(f"  split: SASSE <= {b:,} B takes {used:,} B on disk, {budget - used:,} B left for the map")
    if not shares:
        raise ValueError(f"no SASSE configuration fits any share {tuple(sasse_shares)} of {budget:,} bytes")
    largest = max(left for left, _ in shares.values())
    rows, maps, outs = [], {}, {}
    # Successive halving over the validation frames: every setting is localized on the
    # first rung (evenly spaced frames), only the survivors (:func:`_survivors`) on all.
    rung = np.unique(np.linspace(0, len(val_q) - 1, min(first_rung, len(val_q))).round().astype(int))
    every = np.arange(len(val_q))

    def _outcomes(done, data, at, pr):
        """The outcome arrays of the frames ``at`` of one matching (restricted to the
        visible landmarks of ``pr``, or with None every landmark), localizing only the
        frames not yet in ``done`` (frame -> outcome)."""
        todo = [int(i) for i in at if int(i) not in done]
        if todo:
            o = matching_outcomes(data, [val_feats[i] for i in todo], val_truth[todo],
                                  None if pr is None else np.asarray(pr)[todo], n_jobs=n_jobs)
            done.update({i: {k: v[j] for k, v in o.items()} for j, i in enumerate(todo)})
        return {k: np.array([done[int(i)][k] for i in at]) for k in OUTCOME_KEYS}

    def scored(m, bits, n, mode, b, limit, pr, frac, at=rung):
        """The row of one setting on the validation frames ``at``; a map is built once per
        (layout, count), and a frame is localized once per map, mode and (for the prior
        modes) split."""
        if (m, bits, n) not in maps:
            maps[m, bits, n] = build(fit_pool, len(fit), n, m, bits, limit)
        data, _, nbytes = maps[m, bits, n]
        # Two localizations per validation frame and map (every landmark; the prior's
        # visible ones) give every mode under every acceptance rule (landmarks/acceptance.py);
        # a frame is localized once per map (and split), on the rung that first needs it.
        every_ = _outcomes(outs.setdefault((m, bits, n), {}), data, at, None)
        restricted = None if mode == "all" else _outcomes(outs.setdefault((m, bits, n, b), {}), data, at, pr)
        acc = choose_acceptance(FrameOutcomes(restricted, every_), mode)
        within, med = acc["within"], acc["median_m"]
        setting = MapSetting(m, bits, len(data), mode, b)
        row = _row(setting, within, med, len(at), nbytes, within_2cm=acc["within_2cm"])
        row.update(count_fraction=frac, min_inliers=acc["min_inliers"], min_inlier_ratio=acc["min_inlier_ratio"],
                   val_refined=acc["refined"], val_refined_wrong=acc["wrong"], acceptance_met=acc["met"],
                   args=(m, bits, n, mode, b, limit, pr, frac))
        log(f"  {setting.label()} (map {nbytes:,} B): {within:.0%} within 5 cm / 5 deg ({acc['within_2cm']:.0%} "
            f"within 2 cm / 2 deg) on {len(at)} validation frames, accepting >= {acc['min_inliers']} inliers "
            f"and ratio >= {acc['min_inlier_ratio']:g} ({acc['wrong']} of {acc['refined']} refined wrong)")
        return row

    # (1) every layout at the largest count of the largest map budget, mode "all".
    b_largest = max(shares, key=lambda b: shares[b][0])
    first = []
    for m, bits in pq_grid:
        n = min(landmarks_for_budget(largest, m, bits), len(fit_pool[0]))
        if n < max(MIN_LANDMARKS, 1 << bits):
            rows.append(_row(MapSetting(m, bits, n, "all", b_largest), float("nan"), float("nan"), len(val_q),
                             map_bytes(n, m, bits), "too few landmarks in the budget"))
            continue
        row = scored(m, bits, n, "all", b_largest, largest, shares[b_largest][1], 1.0)
        rows.append(row)
        first.append(row)
    if not first:
        raise ValueError(f"no PQ layout of {tuple(pq_grid)} fits {largest:,} bytes with >= {MIN_LANDMARKS} "
                         f"landmarks")
    ranked = sorted(first, key=lambda r: (r["val_within_5cm_5deg"], r["val_within_2cm_2deg"], -r["val_median_m"]),
                    reverse=True)
    kept = [(r["pq_m"], r["pq_bits"]) for r in ranked[:keep_layouts]]
    # (2) the kept layouts at each split, count and mode.
    done = {(r["pq_m"], r["pq_bits"], r["n_landmarks"], r["mode"], r["sasse_budget"]) for r in rows}
    for b, (left, pr) in shares.items():
        for m, bits in kept:
            top_n = min(landmarks_for_budget(left, m, bits), len(fit_pool[0]))
            for frac in count_fractions:
                n = int(top_n * frac)
                if n < max(MIN_LANDMARKS, 1 << bits):
                    continue
                for mode in modes:
                    if (m, bits, n, mode, b) not in done:
                        rows.append(scored(m, bits, n, mode, b, left, pr, frac))
    if len(rung) < len(val_q):
        # (3) the survivors of the first rung on every validation frame; the others stay
        # in the table as pruned.
        ok = [r for r in rows if r["status"] == "ok" and r["mode"] in modes]
        keep = {id(r) for r in _survivors(ok, keep_final)}
        for i, r in enumerate(rows):
            if id(r) in keep:
                rows[i] = scored(*r["args"], at=every)
            elif r["status"] == "ok":
                r["status"] = f"pruned on {len(rung)} validation frames"
    for r in rows:
        r.pop("args", None)
    rows = [r for r in rows if r["mode"] in modes or r["status"] != "ok"]
    best = _choose(rows)
    if best is None:
        raise ValueError(f"no map setting fits {budget:,} bytes with >= {MIN_LANDMARKS} landmarks")
    chosen = best["setting"]
    frac = best["count_fraction"]
    # The chosen setting from every training frame.
    report = {"budget_bytes": budget, "source": src, "fit_frames": len(fit), "validation_frames": len(val_q),
              "split": split}
    limit = budget
    if descriptor is not None:
        from sasse.selection import SELECTION_META_BYTES, chosen_space, localizer_file_bytes, select_images

        common = dict(groups=seqs, n_jobs=n_jobs, cache_dir=cache_dir, seed=seed, metadata=metadata,
                      dataset=dataset, local_descriptors=dlocs)
        loc = None
        if refit_chosen and inner.get(chosen.sasse_budget) is not None:
            # The configuration chosen on validation at that share, refitted on every
            # training frame (its codebook too), not searched for again.
            # The validated codebook is kept: only the regressor sees the new frames.
            space, sizes = chosen_space(inner[chosen.sasse_budget])
            given = {} if sizes is None else {"vlad_sizes": sizes,
                                              "fitted": {sizes[0]: inner_desc[chosen.sasse_budget]}}
            try:
                loc, sel = select_images(images, poses, descriptor, chosen.sasse_budget,
                                         **common, **{**sasse_kw, "space": space, **given})
                log(f"  refit on all {T} training frames: {sel.best.label()}, chosen on validation, its codebook kept")
            except ValueError as e:
                log(f"  the chosen configuration does not fit once refitted on all frames ({e}); searching again")
        if loc is None:
            loc, sel = select_images(images, poses, descriptor, chosen.sasse_budget, **common, **sasse_kw)
        limit = budget - (localizer_file_bytes(loc.estimator, loc.descriptor, metadata=metadata, dataset=dataset)
                          + SELECTION_META_BYTES + MAP_META_BYTES)
        report.update(localizer=loc, selection=sel)
    if "all" not in pools or (pool_out is not None and len(pools["all"]) < 5):
        pools["all"] = landmark_pool(feats, poses, seqs, intr, source=src, voxel=voxel, counts=True, **kw)
    pool = pools["all"]
    n = int(frac * min(landmarks_for_budget(limit, chosen.pq_m, chosen.pq_bits), len(pool[0])))
    data, stats, nbytes = build(pool, T, n, chosen.pq_m, chosen.pq_bits, limit)
    keep_pool(pool_out, pool, T, source=src, n_landmarks=n, pq_m=chosen.pq_m, pq_bits=chosen.pq_bits,
              min_per_frame=min_per_frame, max_features=max_features, seed=seed, voxel=voxel, map_bytes=limit)
    if descriptor is not None:
        report["localizer"].set_landmarks(data)
    report.update(
        chosen={"m": chosen.pq_m, "bits": chosen.pq_bits, "n": len(data), "bytes": nbytes, "mode": chosen.mode,
                "sasse_budget": chosen.sasse_budget, "val_within_5cm_5deg": best["val_within_5cm_5deg"],
                "val_within_2cm_2deg": best["val_within_2cm_2deg"],
                "min_inliers": best["min_inliers"], "min_inlier_ratio": best["min_inlier_ratio"],
                "count_fraction": frac, "setting": asdict(chosen)},
        candidates=[{k: v for k, v in r.items() if k != "setting"} for r in rows], map_stats=stats, seconds=time.perf_counter() - t0)
    report["metadata"] = {"mode": chosen.mode, "acceptance": [best["min_inliers"], best["min_inlier_ratio"]],
                          "pq": [chosen.pq_m, chosen.pq_bits], "landmarks": len(data),
                          "sasse_budget": chosen.sasse_budget, "map_bytes": nbytes, "budget_bytes": budget,
                          "val_within_5cm_5deg": round(best["val_within_5cm_5deg"], 4),
                          "validation_frames": len(val_q), "settings_tried": len(rows)}
    report["line"] = (f"map search: {chosen.label()}, refined when >= {best['min_inliers']} inliers and inlier "
                      f"ratio >= {best['min_inlier_ratio']:g} ({best['val_within_5cm_5deg']:.0%} within 5 cm / 5 deg, "
                      f"{best['val_within_2cm_2deg']:.0%} within 2 cm / 2 deg on {len(val_q)} validation frames, "
                      f"{best['val_refined_wrong']} of {best['val_refined']} refined more than 25 cm / 5 deg off, {len(rows)} settings tried); rebuilt from {T} frames: "
                      f"{len(data)} landmarks, map {nbytes:,} B of {budget:,}")
    return data, report
