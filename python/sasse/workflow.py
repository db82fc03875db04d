"""``sasse train`` / ``sasse eval`` on a dataset folder: the logic behind the CLI.

Dataset detection is in :mod:`sasse.datasets`, the descriptor factory in
:mod:`sasse.features`, VO files and the per-sequence PGO in :mod:`sasse.pgo`, the
figures in :mod:`sasse.plots`."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sasse import model_io
from sasse.datasets import check_same_size, load_dataset
from sasse.evaluation import summarize
from sasse.features.descriptor import make_descriptor

__all__ = ["train", "default_descriptor", "train_plan", "evaluate", "query_cameras", "localize_images", "stage_medians", "STAGES", "check_train", "metadata_mismatches", "check_pgo_inputs", "MetadataWarning"]

#: eval warns when the test positions' bounding box lies further than this fraction of
#: the model's training extent outside the training box (union of the parts' ranges).
POSE_RANGE_SLACK = 0.5


class MetadataWarning(UserWarning):
    """A model evaluated on data that does not look like its training data."""


def _check_jobs(n_jobs):
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, (int, np.integer)) or n_jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {n_jobs!r}")


def check_train(n: int, est, cache_dir=None, n_jobs=1) -> None:
    """Every constraint that ``fit`` would check, on the number of training images
    ``n``, before any image is read: the estimator's parameters, then r and k against n,
    all violations in one ValueError naming the largest r and k that n allows."""
    from sasse import codec
    from sasse.estimator import MIN_PART_SAMPLES

    _check_jobs(n_jobs)
    if cache_dir is not None and Path(cache_dir).exists() and not Path(cache_dir).is_dir():
        raise ValueError(f"cache {cache_dir} exists and is not a folder")
    bits, r, k = est._check_params()
    L = codec.label_dim(est.encoding, bits, est.rotation)
    problems = []
    if n <= min(r, L):
        problems.append(f"r = {r} needs more than {min(r, L)} training images (largest r allowed: {max(n - 1, 0)})")
    if n < k * MIN_PART_SAMPLES:
        problems.append(f"k = {k} parts need at least {k * MIN_PART_SAMPLES} training images, "
                        f"{MIN_PART_SAMPLES} per part (largest k allowed: {n // MIN_PART_SAMPLES})")
    if problems:
        raise ValueError(f"the training split has {n} images: " + "; ".join(problems))


def train_plan(*, paper=False, budget=None, objective="both", r=None, clusters=None, precision=None, encoding=None,
               decoder=None, rotation=None):
    """How ``sasse train`` picks its configuration: ``("fixed", params)`` or
    ``("select", (budget bytes, SearchSpace, decoder))``.

    * ``paper``: the paper's configuration (:data:`sasse.PAPER`), fixed; explicit values
      override it.
    * explicit ``r / clusters / precision / encoding / decoder / rotation`` without ``budget``: fixed,
      the rest from :data:`sasse.RECOMMENDED`.
    * otherwise: :func:`sasse.select` under ``budget`` (default
      :data:`sasse.selection.DEFAULT_BUDGET`), over the default search space narrowed to
      the explicit values.
    """
    from sasse.estimator import PAPER, RECOMMENDED
    from sasse.selection import DEFAULT_BUDGET, SearchSpace, _check_objective, parse_bytes

    _check_objective(objective)
    given = dict(r=r, n_clusters=clusters, precision=precision, encoding=encoding, decoder=decoder, rotation=rotation)
    given = {k: v for k, v in given.items() if v is not None}
    if paper and budget is not None:
        raise ValueError("--paper fixes the configuration and --budget selects one: give one of them")
    if paper or (given and budget is None):
        return "fixed", {**(PAPER if paper else RECOMMENDED), **given}
    space = SearchSpace()
    codes = tuple((e, b) for e, b in space.codes
                  if given.get("encoding", e) == e and (e == "continuous" or given.get("precision", b) == b))
    if "encoding" in given and "precision" in given and not codes:
        codes = ((given["encoding"], given["precision"]),)
    if not codes:
        raise ValueError(f"no encoding of the search space matches --encoding {given.get('encoding')} "
                         f"--precision {given.get('precision')}")
    ks = (given["n_clusters"],) if "n_clusters" in given else space.n_clusters
    space = SearchSpace(codes=codes, r=(given["r"],) if "r" in given else space.r, n_clusters=ks,
                        position_clusters=ks if "n_clusters" in given else space.position_clusters,
                        rotations=(given["rotation"],) if "rotation" in given else space.rotations)
    return "select", (parse_bytes(DEFAULT_BUDGET if budget is None else budget), space,
                      given.get("decoder", "sign"))


def _check_sizes(paths, sizes) -> None:
    """:func:`sasse.datasets.check_same_size` from the sizes an extraction read
    (``(width, height)`` per image), without decoding every image a second time."""
    from sasse.datasets import DatasetError

    first = sizes[0] if sizes else None
    for p, s in zip(paths, sizes):
        if s != first:
            raise DatasetError(f"mixed image sizes: {paths[0]} is {first[0]}x{first[1]}, {p} is {s[0]}x{s[1]}")


def shared_extraction(image_paths, local, *, n_jobs=1, cache_dir=None, progress=False) -> tuple:
    """``(local descriptors per image, map keywords)`` of one extraction per image for the
    global descriptor and the landmark map (``local``: the ``rootsift-map`` features):
    the VLAD's descriptors, and ``{"features": [(keypoints, descriptors)],
    "max_features"}`` for :func:`sasse.landmarks.budget.select_map` and
    :func:`fixed_map`.  Mixed image sizes are refused (:func:`_check_sizes`)."""
    from sasse.features.extract import extract
    from sasse.features.query import QueryFeatureExtractor

    ex = extract(image_paths, QueryFeatureExtractor(local), n_jobs=n_jobs, cache_dir=cache_dir,
                 progress=progress, progress_desc="features")
    feats = [f for f, _ in ex.descriptors]
    _check_sizes(image_paths, [f.image_size for f in feats])
    return ([f.descriptors for f in feats],
            {"features": [(f.keypoints, f.descriptors) for f in feats], "max_features": local.max_features})


class _Stages:
    """Wall and CPU seconds (this process and its reaped workers) of each training stage,
    logged as one line per stage and returned in the summary (``stages``)."""

    def __init__(self, log):
        self.log, self.seconds = log, {}
        self._mark = self._now()

    @staticmethod
    def _now():
        import resource

        s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.perf_counter(), s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime

    def done(self, name):
        now = self._now()
        wall, cpu = now[0] - self._mark[0], now[1] - self._mark[1]
        self._mark = now
        self.seconds[name] = {"wall_s": round(wall, 2), "cpu_s": round(cpu, 2)}
        self.log(f"stage {name}: {wall:.1f} s wall, {cpu:.1f} s CPU")


def default_descriptor(landmarks: str = "none") -> str:
    """The descriptor ``sasse train`` uses when none is named: with a landmark map, VLAD of
    the map's own RootSIFT (``vlad-rootsift-map``), so a query runs one extraction for
    both; without one, ``vlad-rootsift``."""
    return "vlad-rootsift" if landmarks == "none" else "vlad-rootsift-map"


def train(dataset_path, out, *, fmt="auto", images_dir=None, test_list=None, descriptor=None, r=None,
          clusters=None, precision=None, encoding=None, decoder=None, rotation=None, n_jobs=2, cache_dir=None, seed=0, dtype="float16",
          max_features=None, progress=False, log=print, skip_missing=False,
          landmarks="auto", paper=False, budget=None, objective="both", report=None, force=False,
          vlad_sizes=None, map_budget=None, dedupe=False) -> dict:
    """Fit a Localizer on the train split and save it to ``out``; returns a summary.
    ``progress`` draws the extraction's bar (on a terminal only); ``images_dir`` and
    ``test_list`` go to :func:`sasse.datasets.load_dataset`.  Parameters, the output
    path and the dataset-size constraints are all checked before extraction.  ``landmarks``:
    'auto' (the default: :func:`sasse.landmarks.build.choose_source` takes depth, a
    COLMAP model's points or triangulation, whichever the data allow, or no map, and says
    which and why), a named source, or 'none' for no landmark map; ``map_budget`` (bytes or ``"128KB"``) chooses its landmark
    count and PQ layout on a validation split of the training sequences
    (:func:`sasse.landmarks.budget.select_map`).  The configuration follows :func:`train_plan`: by default
    it is selected (:func:`sasse.selection.select_images`) under ``budget`` with
    ``objective`` on a validation split of the training sequences (the test split is
    never read); ``report``: a CSV file for every candidate of the selection (an existing
    one is replaced only with ``force``); ``vlad_sizes``: the VLAD codebook sizes it tries
    (default :data:`sasse.selection.VLAD_SIZES`; a fixed configuration uses K = 8);
    ``descriptor`` None: :func:`default_descriptor`."""
    from sasse import codec
    from sasse.estimator import SASSE
    from sasse.localizer import Localizer

    mode, plan = train_plan(paper=paper, budget=budget, objective=objective, r=r, clusters=clusters,
                            precision=precision, encoding=encoding, decoder=decoder, rotation=rotation)
    if mode == "fixed":
        if vlad_sizes is not None:
            raise ValueError("--vlad-sizes sets what the selection tries; a fixed configuration (--paper, or "
                             "explicit options without --budget) uses VLAD K = 8")
        est = SASSE(**plan, random_state=seed, dtype=dtype)
        est._check_params()
    else:                                  # the search space validated itself in train_plan
        SASSE._check_dtype(dtype)
        codec.check_decoder(plan[2])
    if map_budget is not None:
        from sasse.selection import parse_bytes

        if landmarks == "none":
            raise ValueError("--map-budget needs a landmark map: leave out --landmarks none")
        map_budget = parse_bytes(map_budget)
        if mode == "select" and map_budget >= plan[0]:
            raise ValueError(f"--map-budget ({map_budget:,} bytes) must leave room for the SASSE part within "
                             f"--budget ({plan[0]:,} bytes on disk in all)")
    model_io.check_target(out)
    if report is not None:
        from sasse.results import check_output

        check_output(report, force)
    default_desc = descriptor is None
    descriptor = default_descriptor(landmarks) if default_desc else descriptor
    desc = make_descriptor(descriptor, max_features, seed)
    ds = load_dataset(dataset_path, fmt, images_dir=images_dir, test_list=test_list, skip_missing=skip_missing,
                      dedupe=dedupe)
    tr = ds.split("train")
    from sasse.landmarks.build import resolve_source

    said = []                              # 'auto' resolved, with its reason, logged after the checks
    landmarks, source_meta = resolve_source(tr, landmarks, said.append, need_map=map_budget is not None)
    if landmarks == "none" and default_desc and descriptor != default_descriptor("none"):
        descriptor = default_descriptor("none")           # no map: the plain RootSIFT VLAD
        desc = make_descriptor(descriptor, max_features, seed)
    if mode == "fixed":
        check_train(len(tr), est, cache_dir, n_jobs)
    else:
        _check_jobs(n_jobs)
        from sasse.selection import N_BLOCKS, validation_split

        if len(np.unique(tr.sequences)) < 2 and len(tr) < 2 * N_BLOCKS:
            raise ValueError(f"the training split has {len(tr)} images in one sequence: selection needs at least "
                             f"{2 * N_BLOCKS} (or give the configuration: --paper, or --encoding/--r/--clusters)")
        validation_split(len(tr), tr.sequences)
    for line in said:                     # after every check: a refusal is the only line a user sees
        log(line)
    shared = landmarks != "none" and desc.local.kind == "rootsift-map"
    if not shared:                         # the shared extraction reads the sizes itself (below)
        check_same_size(tr.image_paths)
    log(f"{ds.name}: {len(tr)} training images ({ds.info.get('layout')})")
    t0 = time.perf_counter()
    stages = _Stages(log)
    selection = map_search = None
    locals_, map_kw = None, {}
    if shared:
        # one extraction for the descriptor and the map: keypoints with the descriptors
        locals_, map_kw = shared_extraction(tr.image_paths, desc.local, n_jobs=n_jobs, cache_dir=cache_dir,
                                            progress=progress)
        stages.done("features")
    if mode == "fixed":
        loc = Localizer.fit(tr.image_paths, tr.poses, desc, est, n_jobs=n_jobs, cache_dir=cache_dir,
                            progress=progress, local_descriptors=locals_)
    else:
        from sasse.selection import VLAD_SIZES, select_images

        budget_bytes, space, dec = plan
        # The budget bounds the whole file on disk: with a map, select_map splits it (or
        # --map-budget fixes the map's share).
        sel_kw = dict(vlad_sizes=VLAD_SIZES if vlad_sizes is None else vlad_sizes, space=space,
                      objective=objective, dtype=dtype, decoder=dec)
        file_meta = {"descriptor_name": descriptor, **source_meta}
        if landmarks != "none" and map_budget is None:
            from sasse.landmarks.budget import select_map

            _, map_search = select_map(tr, budget_bytes, source=landmarks, descriptor=desc, seed=seed, log=log,
                                       metadata=file_meta, dataset=ds.name, select_kw=sel_kw, n_jobs=n_jobs,
                                       cache_dir=cache_dir, **map_kw)
            loc, selection = map_search["localizer"], map_search["selection"]
        else:
            loc, selection = select_images(tr.image_paths, tr.poses, desc,
                                           budget_bytes - (0 if map_budget is None else map_budget),
                                           groups=tr.sequences, n_jobs=n_jobs, cache_dir=cache_dir,
                                           progress=progress, seed=seed, log=log, metadata=file_meta,
                                           dataset=ds.name, local_descriptors=locals_, **sel_kw)
        if report is not None:
            _write_report(report, selection)
    search_meta = None if map_search is None else map_search["metadata"]
    if map_search is None and landmarks != "none":
        lm, search_meta = fixed_map(tr, landmarks, est if mode == "fixed" else None, desc, locals_, map_kw,
                                    map_budget=map_budget, seed=seed, n_jobs=n_jobs, log=log)
        loc.set_landmarks(lm)
    stages.done("selection and map" if landmarks != "none" else "selection")
    meta = {"descriptor_name": descriptor, **source_meta}
    if selection is not None:
        meta["selection"] = selection.metadata()
    if search_meta is not None:
        meta["map_search"] = search_meta
    path = loc.save(out, dataset=ds.name, metadata=meta)
    stages.done("save")
    st = model_io.storage(loc)
    return {"model": str(path), "train_images": len(tr), "train_s": time.perf_counter() - t0, "stages": stages.seconds,
            "storage_bytes": st["total"], "storage": st, "file_bytes": Path(path).stat().st_size,
            "selection": selection, "map_search": None if map_search is None else map_search["line"]}


def fixed_map(tr, source, est, desc, locals_, map_kw, *, map_budget=None, seed=0, n_jobs=1, log=print,
              pool_out=None) -> tuple:
    """``(LandmarkMapData, map_search metadata or None)``: the landmark map of a training
    split whose SASSE part is already chosen, on every training route.  ``map_budget``:
    the map's count and PQ layout chosen on validation by the one map search
    (:func:`sasse.landmarks.budget.select_map`, mode 'all'); otherwise the builder's
    default size (2,000 landmarks, PQ 16 x 6) with its candidate mode and acceptance
    chosen by the same search, from the priors of ``est`` (the fixed configuration)
    fitted on the fit frames of the one validation rule.  ``locals_``: the descriptor's
    local features of every training frame when they are the map's (``map_kw`` holds the
    map's features); without them, or with too few frames to validate, the builder's
    default map and the header's query options, said in one line.  ``pool_out``: a dict that
    receives the pool the map was selected from and its settings (for ``sasse update``)."""
    from sasse.landmarks.budget import select_map

    if map_budget is not None:
        lm, rep = select_map(tr, map_budget, source=source, seed=seed, n_jobs=n_jobs, pool_out=pool_out, **map_kw)
        c = rep["chosen"]
        log(f"landmarks ({rep['source']}): {c['n']} landmarks, PQ {c['m']} x {c['bits']} bits, {c['bytes']:,} "
            f"bytes (budget {rep['budget_bytes']:,}, chosen on {rep['validation_frames']} validation frames)")
        log(rep["line"])
        return lm, rep["metadata"]
    why = None
    if locals_ is None or est is None:
        why = f"the descriptor's {desc.local.kind} features are not the map's"
    else:
        try:
            lm, rep = _fixed_map_search(tr, est, desc, locals_, source, seed=seed,
                                        map_kw={**map_kw, "n_jobs": n_jobs, "pool_out": pool_out})
        except ValueError as e:          # too few frames or landmarks to carve validation
            why = str(e)
    if why is None:
        log(rep["line"])
        return lm, rep["metadata"]
    from sasse.landmarks.build import build_for_dataset

    log(f"{why}: the builder's default map; the query's candidate mode and acceptance stay the header's (not "
        f"chosen on validation)")
    return build_for_dataset(tr, source, log=log, seed=seed, pool_out=pool_out, **map_kw)[0], None


def _fixed_map_search(tr, est, desc, locals_, source, *, seed, map_kw):
    """The map of a fixed SASSE configuration: the builder's default size (2,000
    landmarks, PQ 16 x 6), its candidate mode and acceptance chosen on validation by the
    one map search (:func:`sasse.landmarks.budget.select_map`), with the priors of the
    same configuration fitted on the fit frames of the one validation rule."""
    import copy

    from sklearn.base import clone

    from sasse.landmarks.budget import map_bytes, select_map
    from sasse.landmarks.build import DEFAULT_LANDMARKS, DEFAULT_PQ_BITS, DEFAULT_PQ_M
    from sasse.localizer import Localizer
    from sasse.selection import validation_split

    fit, val, _ = validation_split(len(tr), tr.sequences)
    sub = Localizer.fit([tr.image_paths[i] for i in fit], tr.poses[fit], copy.deepcopy(desc),
                        clone(est), local_descriptors=[locals_[i] for i in fit])
    priors = np.asarray(tr.poses, float).copy()          # only the validation rows are read
    X = np.asarray(sub.descriptor.aggregator.transform([locals_[i] for i in val]), np.float32)
    priors[val] = sub.core.predict_batch(X)
    return select_map(tr, map_bytes(DEFAULT_LANDMARKS, DEFAULT_PQ_M, DEFAULT_PQ_BITS), source=source,
                      validation=(fit, val), priors=priors, pq_grid=((DEFAULT_PQ_M, DEFAULT_PQ_BITS),),
                      count_fractions=(1.0,), seed=seed, **map_kw)


def localize_images(loc, images, cameras, options, *, n_jobs=1, cache_dir=None, progress=False) -> list:
    """``loc.localize`` of each image with its camera (a list of cameras, one per image):
    the images that share a camera in one call (features in ``n_jobs`` processes,
    through the feature cache), results in input order."""
    _check_jobs(n_jobs)
    out = [None] * len(images)
    groups: dict = {}
    for i, c in enumerate(cameras):
        groups.setdefault(None if c is None else c.to_string(), []).append(i)
    for idx in groups.values():
        res = loc.localize([images[i] for i in idx], camera=cameras[idx[0]], options=options, n_jobs=n_jobs,
                           cache_dir=cache_dir, progress=progress)
        for i, r in zip(idx, res):
            out[i] = r
    return out


def query_cameras(image_paths, test_list=None, camera=None) -> list:
    """The camera of each query image: ``camera`` (a string is parsed: CameraError naming
    the field) for all, else its line's camera in an hloc query list (``name MODEL W H
    PARAMS...``, matched by the name's tail of the path), else None (the mapping camera)."""
    from sasse.localizer import _check_camera

    if camera is not None:
        return [_check_camera(camera)] * len(image_paths)
    if test_list is None:
        return [None] * len(image_paths)
    from sasse.datasets.splits import read_query_list

    listed = {name: cam for name, cam in read_query_list(test_list) if cam is not None}
    out = []
    for p in image_paths:
        posix = Path(p).as_posix()
        out.append(next((c for n, c in listed.items() if posix == n or posix.endswith("/" + n)), None))
    return out


#: The stages of a :class:`sasse.LocalizationResult`, in query order.
STAGES = ("features", "descriptor", "prior", "matching", "ransac", "total")


def stage_medians(results) -> dict:
    """``{"median_ms_<stage>": ...}`` over query results, for each of :data:`STAGES`."""
    out = {}
    for st in STAGES:
        v = [getattr(r, f"seconds_{st}") for r in results]
        out[f"median_ms_{st}"] = float(np.median(v)) * 1e3 if v else float("nan")
    return out


def _write_report(path, selection) -> None:
    """Every candidate of a selection as CSV, best first (written atomically)."""
    import csv
    import io

    rows = selection.rows()
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    model_io._atomic_write(Path(path), buf.getvalue().encode("utf-8"))


def metadata_mismatches(model, ds, test) -> list:
    """Why the model file may not belong to this dataset: another scene name in its
    metadata, a descriptor section that disagrees with the metadata, or test positions
    far outside the training range (by more than ``POSE_RANGE_SLACK`` of its extent)."""
    out = []
    meta = model.metadata if hasattr(model, "metadata") else {}
    name = meta.get("dataset")
    if name is not None and name != ds.name:
        out.append(f"the model was trained on {name!r}, evaluated on {ds.name!r}")
    kind = (meta.get("descriptor") or {}).get("kind")
    if kind is not None and kind != model.descriptor_kind:
        out.append(f"the model's metadata names descriptor {kind!r}, its file holds {model.descriptor_kind!r}")
    lo = np.min([p.lo[-3:] for p in model.parts], axis=0)
    hi = np.max([p.hi[-3:] for p in model.parts], axis=0)
    extent = max(float(np.linalg.norm(hi - lo)), 1e-9)
    t = test.poses[:, 4:]
    outside = np.maximum(np.maximum(lo - t, t - hi), 0.0)
    far = np.linalg.norm(outside, axis=1) > POSE_RANGE_SLACK * extent
    if far.mean() > 0.5:
        out.append(f"{far.mean():.0%} of the test positions lie more than {POSE_RANGE_SLACK:.0%} of the training "
                   f"extent ({extent:.3g} m) outside the model's training range")
    return out


def check_pgo_inputs(test, relative_poses) -> None:
    """Before extraction: the VO that ``--pgo`` needs exists (a relative-pose file that
    reads and covers every test sequence, or each sequence folder's vo.txt)."""
    from sasse.datasets import DatasetError
    from sasse.pgo import read_relative_poses

    fmt = "'sequence frame qw qx qy qz tx ty tz'"
    if relative_poses is not None:
        rel = read_relative_poses(relative_poses)
        missing = sorted(set(map(str, np.unique(test.sequences))) - set(rel))
        if missing:
            raise DatasetError(f"{relative_poses}: no relative poses for test sequence(s) {', '.join(missing)}")
        return
    for seq in map(str, np.unique(test.sequences)):
        first = test.image_paths[int(np.flatnonzero(test.sequences == seq)[0])]
        vo = Path(first).parent / "vo.txt"
        if not vo.is_file():
            raise DatasetError(f"{vo}: no visual-odometry file for --pgo (sequence {seq!r}); give the relative "
                               f"poses with --relative-poses FILE, one line per frame: {fmt} (the pose of the "
                               f"frame in the previous frame of its sequence), or put a vo.txt "
                               f"('frame qw qx qy qz tx ty tz') in each sequence folder")


def evaluate(model_path, dataset_path, *, fmt="auto", images_dir=None, test_list=None, pgo=False,
             relative_poses=None, n_jobs=2, baselines=False, plots=None, progress=False, cache_dir=None,
             skip_missing=False, warn=None, refine=True, dedupe=False, camera=None) -> list[dict]:
    """Rows of errors on the test split: sasse, and sasse + PGO with ``pgo``; when the
    model has a landmark map and ``refine``, also ``sasse + landmarks`` (each SASSE pose
    refined by :meth:`Localizer.localize`, one query each that gives both rows; storage
    counts the map too; its row has the per-stage medians of :func:`stage_medians`).

    baselines : also fit the peers of :mod:`sasse.baselines` (mean pose, random pose,
        top-1 retrieval, direct ridge) on the training split's descriptors, computed
        with the model's own descriptor, and add their rows (+ PGO with ``pgo`` for the
        retrieval and ridge peers).  Storage of retrieval and ridge includes the
        descriptor's parameters (codebook / GMM), as sasse's does.
    plots : a folder for the figures of :func:`sasse.plots.write_figures`.
    camera : the test images' camera (a COLMAP camera string or ``sasse._core.camera.Camera``;
        default: the mapping camera); the cameras of an hloc query list (``test_list``
        lines ``name MODEL W H PARAMS...``) are each image's own.
    cache_dir : the feature cache (as for ``train``).  warn : called with each message
        of :func:`metadata_mismatches` (default: ``warnings.warn(MetadataWarning)``).
    ``train_s`` is None for sasse (the model was trained elsewhere: not measured).
    Query times are per frame (means): sasse's includes the descriptor computation (the
    whole image-to-pose path, decoding excluded); the baselines' are the batch prediction over the test set per
    frame, descriptors excluded.
    """
    from sasse.features.extract import extract
    from sasse.localizer import Localizer
    from sasse.pgo import refine_dataset
    from sasse.plots import write_figures

    _check_jobs(n_jobs)
    loc = Localizer.load(model_path)
    loc._need_descriptor()                                # evaluation starts from images
    ds = load_dataset(dataset_path, fmt, images_dir=images_dir, test_list=test_list, skip_missing=skip_missing,
                      dedupe=dedupe)
    te = ds.split("test")
    if pgo:
        check_pgo_inputs(te, relative_poses)
    if warn is None:
        import warnings

        def warn(msg):
            warnings.warn(msg, MetadataWarning, stacklevel=3)
    for msg in metadata_mismatches(loc.core, ds, te):
        warn(msg)
    if baselines:
        ds.split("train")                                 # an empty train split fails now, not later
    check_same_size(te.image_paths)
    do_refine = bool(refine) and loc.landmarks is not None
    options = loc.default_options              # the candidate mode the file's map search chose
    options.refine = do_refine
    cameras = query_cameras(te.image_paths, test_list, camera)
    results = localize_images(loc, list(te.image_paths), cameras, options, n_jobs=n_jobs, cache_dir=cache_dir,
                              progress=progress)
    P = np.array([r.prior for r in results]).reshape(-1, 7)
    # SASSE's stages: its descriptor (with the extraction when it is shared) and the prior
    shared = loc.shared_extraction
    prior_s = [r.seconds_descriptor + r.seconds_prior + (r.seconds_features if shared else 0.0) for r in results]
    per_frame = float(np.mean(prior_s))
    st = model_io.storage(loc)["total"]
    preds = {"sasse": P}
    rows = [{"method": "sasse", "storage_bytes": st, "train_s": None, "query_us": per_frame * 1e6,
             "frames": len(te), **summarize(P, te.poses)}]

    def add_pgo(name, P, row):
        t0 = time.perf_counter()
        Pg = refine_dataset(te, P, relative_poses)
        pgo_us = (time.perf_counter() - t0) / len(te) * 1e6
        preds[f"{name} + PGO"] = Pg
        rows.append({**row, "method": f"{name} + PGO", "query_us": row["query_us"] + pgo_us,
                     **summarize(Pg, te.poses)})

    if pgo:
        add_pgo("sasse", P, rows[0])
    if do_refine:
        # the landmark map refines each SASSE pose (a frame with too few inliers keeps it)
        Pr = np.array([r.pose for r in results]).reshape(-1, 7)
        preds["sasse + landmarks"] = Pr
        rows.append({"method": "sasse + landmarks", "storage_bytes": model_io.storage(loc)["all"], "train_s": None,
                     "query_us": float(np.mean([r.seconds_total for r in results])) * 1e6, "frames": len(te),
                     "refined": float(np.mean([r.refined for r in results])), **summarize(Pr, te.poses),
                     **stage_medians(results)})
    if baselines:
        from sasse.baselines import DirectRidge, InterpolatedRetrieval, MeanPose, RandomPose, Retrieval

        tr = ds.split("train")
        check_same_size(tr.image_paths)
        Xte = np.ascontiguousarray(extract(te.image_paths, loc.descriptor, n_jobs=n_jobs, progress=progress,
                                           cache_dir=cache_dir, progress_desc="descriptors (test)").stacked(),
                                   np.float32)
        Xtr = np.ascontiguousarray(extract(tr.image_paths, loc.descriptor, n_jobs=n_jobs, progress=progress,
                                           cache_dir=cache_dir, progress_desc="descriptors (train)").stacked(),
                                   np.float32)
        desc_bytes = int(loc.descriptor.parameter_bytes(False))
        for peer, uses_desc in ((MeanPose(), False), (RandomPose(), False), (Retrieval(), True),
                                (InterpolatedRetrieval(), True), (DirectRidge(), True)):
            t0 = time.perf_counter()
            peer.fit(Xtr, tr.poses)
            fit_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            Pb = peer.predict(Xte)
            q_us = (time.perf_counter() - t0) / len(te) * 1e6
            preds[peer.name] = Pb
            row = {"method": peer.name, "storage_bytes": peer.storage_bytes() + (desc_bytes if uses_desc else 0),
                   "train_s": fit_s, "query_us": q_us, "frames": len(te), **summarize(Pb, te.poses)}
            rows.append(row)
            if pgo and uses_desc:
                add_pgo(peer.name, Pb, row)
    if plots is not None:
        focus = [n for n in ("sasse", "sasse + PGO") if n in preds]
        # with a map: its landmarks from above, the refined poses and where they fell back
        lm = {"landmarks": loc.landmarks.positions, "refined": np.array([r.refined for r in results])} \
            if do_refine else {}
        write_figures(plots, te.poses, preds, te.sequences, te.frames, focus=focus, trajectory_methods=focus,
                      along_methods=focus + [n for n in preds if n.startswith("top-1")][:1],
                      title=f"{ds.name}", **lm)
    return rows
