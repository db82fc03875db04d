"""Training statistics in the model file (``STAT`` section), incremental update, strip.

``STAT`` is an optional section (flags 0: a reader that does not know it skips it; the
deployable model is unchanged).  Body, little-endian::

    u32 version (1) | u32 zero | u64 J | J bytes of JSON | zero padding to 8 | arrays

The JSON holds the estimator's parameters, the part seeds, n, d, L, k and the list of
arrays ``[name, dtype, shape]``, each stored C-order after the previous one (padded to
8 bytes): ``centers (k, d)``, ``router (k-1, d+1)`` float64, ``labels (n,)`` u2/u4, and
per part j ``j.mean_x (d)``, ``j.mean_y (L)``, ``j.Sxx`` (upper triangle, d(d+1)/2),
``j.Sxy (d, L)``, ``j.Syy`` (upper triangle), ``j.lo``, ``j.hi`` (7), ``j.qq (4, 4)``,
``j.tsum (3)``, all float64; ``j.n`` is in the JSON.  Size: about ``k (4 d^2 + 8 d L)`` bytes.

Update (:func:`update`): the partition and the router stay **fixed**: new frames go to
the part of the nearest stored k-means centre (the rule that labelled the training
frames), the router is the stored one, the per-part seeds are the stored ones.  The
new frames' statistics are merged into the stored ones (exact: the Chan et al. merge)
and every part is solved again on the client (:meth:`SASSE.solve`).  The
result equals a fit on the union of old and new frames with the same partition and
router.  Label ranges: ieee and continuous labels do not depend on the part's range,
so ``lo, hi`` grow to the union's; gray and thermometer labels are levels *of* the
range, so it stays fixed and new poses outside it are clamped into it (counted in the
result: refit from scratch when the capture outgrows its parts).

``LMPL`` (flags 0, the same framing) keeps the landmark pool a model's map was selected
from (``sasse train --keep-stats`` with a map): positions ``(n, 3)`` float64,
descriptors ``(n, D)`` float16, ``counts (n,)`` u4 (observations merged into each),
``frame_offsets (n + 1,)`` and ``frames`` u4 (CSR: the training frames observing each,
numbered by the pool), and in the JSON what the selection needs again (``n_frames``,
``source``, ``n_landmarks``, ``pq_m``, ``pq_bits``, ``min_per_frame``, ``max_features``,
``seed``, ``voxel``, ``map_bytes``: the map's budget on disk, ``observations``, ``n``,
``dim``).  An update from a dataset folder builds the new frames' pool with the
dataset's own source, merges it into the stored one (:func:`sasse.landmarks.build.merge_pools`)
and selects the map again at the same count and PQ layout within ``map_bytes``.
Both sections are for updates only: ``sasse strip`` removes them.
"""
from __future__ import annotations

import errno
import json
import os
import struct
from pathlib import Path

import numpy as np

from sasse import _core, model_io
from sasse.scale.fit import TrainingStats, _assign, _Runner, _sample_rows
from sasse.scale.store import DescriptorStore
from sasse.stats import PartStats, PoseSummary

__all__ = ["STAT_TAG", "POOL_TAG", "UPDATE_TAGS", "StatsSectionError", "MapUpdateError", "stats_section",
           "stats_from_model", "pool_section", "pool_from_model", "update", "strip", "save_with_stats"]

STAT_TAG = b"STAT"
STAT_VERSION = 1
#: The landmark pool of a map, kept for updates beside STAT.
POOL_TAG = b"LMPL"
POOL_VERSION = 1
#: The sections a file carries for `sasse update` only, beyond its budget.
UPDATE_TAGS = tuple(t.encode() for t in model_io.UPDATE_SECTIONS)
#: The JSON members of LMPL that a selection from the pool reads again.
POOL_SETTINGS = ("n_frames", "source", "n_landmarks", "pq_m", "pq_bits", "min_per_frame", "max_features", "seed",
                 "voxel", "map_bytes")
#: The reader's cap on a model file (docs/model-format.md, kMaxModelBytes).
MAX_MODEL_BYTES = 1 << 30
_RANGE_ENCODINGS = ("gray", "thermometer")


class StatsSectionError(ValueError):
    """A ``STAT`` section that is missing or damaged: names the file and the byte offset."""

    def __init__(self, source, offset, what):
        self.source, self.offset, self.what = os.fspath(source), offset, what
        super().__init__(f"{self.source}: STAT byte {offset}: {what}")


def _upper(S):
    return np.concatenate([S[i, i:] for i in range(S.shape[0])]) if S.shape[0] else np.zeros(0)


def _from_upper(v, d):
    A = np.zeros((d, d))
    o = 0
    for i in range(d):
        A[i, i:] = v[o:o + d - i]
        o += d - i
    return A + np.triu(A, 1).T


def _json_params(params):
    return {k: v for k, v in params.items() if isinstance(v, (int, float, str, bool, type(None)))}


def _array_body(version: int, head: dict, arrays) -> bytes:
    """The framing of STAT and LMPL: ``u32 version | u32 zero | u64 J | J bytes of JSON
    (head and the list of arrays) | zero padding to 8 | each array C-order, padded to 8``."""
    j = json.dumps({**head, "arrays": [[name, a.dtype.str, list(a.shape)] for name, a in arrays]},
                   sort_keys=True).encode()
    blob = [struct.pack("<IIQ", version, 0, len(j)), j, b"\0" * (-len(j) % 8)]
    for _, a in arrays:
        b = a.tobytes()
        blob += [b, b"\0" * (-len(b) % 8)]
    return b"".join(blob)


def stats_section(ts: TrainingStats, d: int, L: int) -> tuple:
    """``(tag, body, flags)`` of the ``STAT`` section for ``model_io.save(extra_sections=)``."""
    k = len(ts.stats)
    arrays = [("centers", ts.centers.astype("<f8")), ("router", ts.router.astype("<f8")),
              ("labels", ts.labels.astype("<u2" if k <= 65535 else "<u4"))]
    for j, (s, p) in enumerate(zip(ts.stats, ts.poses)):
        arrays += [(f"{j}.mean_x", s.mean_x), (f"{j}.mean_y", s.mean_y), (f"{j}.Sxx", _upper(s.Sxx)),
                   (f"{j}.Sxy", s.Sxy), (f"{j}.Syy", _upper(s.Syy)), (f"{j}.lo", p.lo), (f"{j}.hi", p.hi),
                   (f"{j}.qq", p.qq), (f"{j}.tsum", p.tsum)]
    arrays = [(name, np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<") if a.dtype.kind == "u" else "<f8"))
              for name, a in arrays]
    head = {"params": _json_params(ts.params), "part_seeds": ts.part_seeds, "k": k, "d": d, "L": L,
            "n": [int(s.n) for s in ts.stats]}
    return STAT_TAG, _array_body(STAT_VERSION, head, arrays), 0


def pool_section(pool, settings: dict) -> tuple:
    """``(tag, body, flags)`` of the ``LMPL`` section: a landmark pool with its counts
    (:func:`sasse.landmarks.build.landmark_pool` with ``counts=True``) and the settings
    of its selection (:func:`sasse.landmarks.build.keep_pool`)."""
    P, D, F, raw, C = pool
    D = np.asarray(D)
    offsets = np.concatenate([[0], np.cumsum([len(f) for f in F], dtype=np.int64)])
    frames = np.concatenate([np.asarray(f, np.int64) for f in F]) if len(F) else np.zeros(0, np.int64)
    if offsets[-1] >= 2**32 or len(P) >= 2**32:
        raise ValueError(f"a landmark pool of {len(P):,} landmarks and {offsets[-1]:,} observing frames exceeds "
                         f"the LMPL section's u32 indices")
    arrays = [("positions", np.ascontiguousarray(P, "<f8").reshape(-1, 3)),
              ("descriptors", np.ascontiguousarray(D, "<f2").reshape(len(P), -1)),
              ("counts", np.ascontiguousarray(C, "<u4")), ("frame_offsets", offsets.astype("<u4")),
              ("frames", frames.astype("<u4"))]
    head = {**{k: settings[k] for k in POOL_SETTINGS}, "n": len(P), "dim": int(arrays[1][1].shape[1]),
            "observations": int(raw)}
    return POOL_TAG, _array_body(POOL_VERSION, head, arrays), 0


def pool_from_model(model):
    """``(pool, settings)`` of a loaded model's ``LMPL`` section, None without one: the pool
    as :func:`sasse.landmarks.build.landmark_pool` gives it with counts (positions,
    float32 descriptors, frames, observations, counts), the settings of its selection.
    Parsed and validated by the C++ reader (``_core.landmark_pool_section``)."""
    sec = _core.landmark_pool_section(model) if isinstance(model, _core.Model) else None
    if sec is None:
        return None
    head, a = sec["header"], sec["arrays"]
    off = a["frame_offsets"].astype(np.int64)
    frames = a["frames"].astype(np.int64)
    F = [frames[off[i]:off[i + 1]] for i in range(len(off) - 1)]
    pool = (a["positions"].astype(np.float64), a["descriptors"].astype(np.float32), F, int(head["observations"]),
            a["counts"].astype(np.int64))
    return pool, {k: head[k] for k in POOL_SETTINGS}


def stats_from_model(model, source="<model>") -> TrainingStats:
    """The :class:`TrainingStats` of a loaded model's ``STAT`` section.  The section is
    parsed and validated by the C++ reader (at load, and ``_core.stat_section``); this
    only assembles the Python objects.  Raises :class:`StatsSectionError` when the
    model has none."""
    st = _core.stat_section(model) if isinstance(model, _core.Model) else None
    if st is None:
        raise StatsSectionError(source, 0, "the model has no training statistics (train with --keep-stats "
                                           "or fit_store(keep_stats=True)); `sasse update` needs them")
    head, arrays = st["header"], st["arrays"]
    k, d, L, ns = head["k"], head["d"], head["L"], head["n"]
    stats, poses = [], []
    for j in range(k):
        s = PartStats(d, L)
        s.n = ns[j]
        s.mean_x, s.mean_y = arrays[f"{j}.mean_x"].astype(np.float64), arrays[f"{j}.mean_y"].astype(np.float64)
        s.Sxx, s.Sxy = _from_upper(arrays[f"{j}.Sxx"], d), arrays[f"{j}.Sxy"].reshape(d, L).astype(np.float64)
        s.Syy = _from_upper(arrays[f"{j}.Syy"], L)
        p = PoseSummary()
        p.n, p.lo, p.hi = ns[j], arrays[f"{j}.lo"].astype(np.float64), arrays[f"{j}.hi"].astype(np.float64)
        p.qq, p.tsum = arrays[f"{j}.qq"].reshape(4, 4).astype(np.float64), arrays[f"{j}.tsum"].astype(np.float64)
        stats.append(s)
        poses.append(p)
    return TrainingStats(stats, poses, arrays["centers"].astype(np.float64).reshape(k, -1),
                         arrays["router"].astype(np.float64), arrays["labels"].astype(np.intp),
                         head["part_seeds"], head["params"])


def save_with_stats(localizer, path, dtype="float16", metadata=None, dataset=None, pool=None) -> Path:
    """Save a :class:`sasse.Localizer` whose estimator has ``training_stats_`` with the
    ``STAT`` section, and with ``pool`` (``{"pool", "settings"}`` of
    :func:`sasse.landmarks.build.keep_pool`; or an ``LMPL`` section's ``(tag, body, flags)``
    as it is) its map's ``LMPL``; refused (ValueError, before writing) beyond the file
    size cap."""
    est = localizer.estimator
    secs = [stats_section(est.training_stats_, est.n_features_in_, est.label_dim_)]
    if isinstance(pool, dict):
        secs.append(pool_section(pool["pool"], pool["settings"]))
    elif pool is not None:
        secs.append(pool)
    size = sum(len(sec[1]) for sec in secs)
    if size > MAX_MODEL_BYTES - 2**20:
        raise ValueError(f"training statistics and landmark pool of {size / 2**30:.2f} GiB exceed the model file's "
                         f"1 GiB cap; save without them (d = {est.n_features_in_}, k = {len(est.parts_)})")
    return localizer.save(path, dtype=dtype, metadata=metadata, dataset=dataset, extra_sections=secs)


class ForeignFramesError(ValueError):
    """New frames that :func:`update` refuses to merge (``force=True`` merges them):
    ``.path`` (the store or dataset), ``.what``."""

    def __init__(self, path, what):
        self.path, self.what = os.fspath(path), what
        super().__init__(f"{self.path}: {what}; `sasse update` replaces the model, so it refuses them "
                         f"(pass --force to merge anyway)")


def _check_new_frames(loc, new, scene, params, from_store):
    """The checks of :func:`update` (its docstring): the same scene, the same descriptor
    and codebook, no landmark map left behind.  ``scene``: the new frames' scene name
    or None; ``params``: the store's descriptor parameters or None; ``from_store``:
    whether the frames come from a store (a dataset folder is described with the
    model's own descriptor)."""
    old = loc.core.metadata.get("dataset") if isinstance(loc.core.metadata, dict) else None
    if isinstance(old, str) and isinstance(scene, str) and old != scene:
        raise ForeignFramesError(new, f"frames of the scene {scene!r}, the model was trained on {old!r}")
    if from_store and loc.descriptor is not None:
        mine = json.loads(json.dumps(loc.descriptor.params()))
        if params is None:
            raise ForeignFramesError(new, "the store records no descriptor parameters, so its descriptors cannot "
                                          "be checked against the model's own descriptor")
        theirs = params if isinstance(params, dict) else {"params": params}
        differ = [k for k in sorted(set(theirs) | set(mine)) if k != "fitted_sha256" and theirs.get(k) != mine.get(k)]
        if differ:
            what = "descriptor: " + "; ".join(f"{k} {json.dumps(theirs.get(k), sort_keys=True)}, the model's "
                                              f"{json.dumps(mine.get(k), sort_keys=True)}" for k in differ)
            raise ForeignFramesError(new, f"descriptors made with another {what}")
        if theirs.get("fitted_sha256") != mine["fitted_sha256"]:
            raise ForeignFramesError(new, f"descriptors made with another codebook {str(theirs.get('fitted_sha256'))[:12]}"
                                          f", the model's is {mine['fitted_sha256'][:12]} (SHA-256 of its "
                                          f"descriptor section)")


class MapUpdateError(ValueError):
    """New frames that :func:`update` cannot add to a model's landmark map (``force=True``
    adds them to the pose model and keeps the map as it is): ``.path`` (the model, store
    or dataset), ``.what`` (why, and what to do)."""

    def __init__(self, path, what):
        self.path, self.what = os.fspath(path), what
        super().__init__(f"{self.path}: {what}")


_KEEP_MAP = "or pass --force to add the frames to the pose model and keep the map as it is"


def _same_camera(a: dict, b: dict) -> bool:
    return (a["model"], int(a["width"]), int(a["height"])) == (b["model"], int(b["width"]), int(b["height"])) \
        and np.allclose(np.asarray(a["params"], float), np.asarray(b["params"], float), rtol=1e-9, atol=0)


def _map_plan(model_path, loc, kept, new, train, stat_frames):
    """How :func:`update` extends the model's map with the training frames ``train`` of
    the dataset folder ``new`` (None: a store): ``(source, pool kwargs)`` of
    :func:`sasse.landmarks.build.dataset_sources`.  Raises :class:`MapUpdateError`
    before any extraction: a store (global descriptors only), a model without its pool
    (``LMPL``), a pool numbering more frames than ``stat_frames`` (the ``STAT`` section's:
    the pool's frames are training frames), a map of a user's feature kind, a dataset
    without a camera or of another camera than the map's, a dataset without any landmark
    source."""
    from sasse.landmarks.build import choose_source, dataset_sources, landmark_camera
    from sasse.landmarks.mapfile import MAP_FEATURES, camera_dict

    lm = loc.landmarks
    what = f"the model's landmark map ({len(lm):,} landmarks)"
    if train is None:
        raise MapUpdateError(new, f"a descriptor store holds global descriptors only, no local features, so "
                                  f"{what} cannot take its frames; update from the dataset folder, {_KEEP_MAP}")
    if kept is None:
        raise MapUpdateError(model_path, f"{what} has no landmark pool (LMPL section) to extend: the model was "
                                         f"written before `sasse train --keep-stats` kept it; train it again with "
                                         f"--keep-stats, {_KEEP_MAP}")
    if int(kept[1]["n_frames"]) > stat_frames:
        # The reader bounds n_frames by u32 only; an update allocates per-frame arrays.
        at = next((e[2] for e in _core.list_sections(model_path.read_bytes()) if e[0] == POOL_TAG.decode()), 0)
        raise MapUpdateError(model_path, f"byte {at}: 'LMPL' section: n_frames: expected at most the "
                                         f"{stat_frames:,} training frames of the STAT section, found "
                                         f"{int(kept[1]['n_frames']):,}; the landmark pool is damaged: train it "
                                         f"again with --keep-stats, {_KEEP_MAP}")
    if lm.feature not in MAP_FEATURES:
        raise MapUpdateError(model_path, f"{what} is of the user's feature kind {lm.feature!r}, which sasse cannot "
                                         f"extract from the new images; {_KEEP_MAP}")
    source, reason = choose_source(train, "auto")
    if source is None:
        raise MapUpdateError(new, f"no landmark source for the new frames ({reason}), so {what} cannot take them; "
                                  f"add depth images or a camera, {_KEEP_MAP}")
    try:
        cam = camera_dict(landmark_camera(train))
    except ValueError as e:
        raise MapUpdateError(new, f"{' '.join(str(e).split())}; {_KEEP_MAP}") from None
    if not _same_camera(cam, lm.intrinsics):
        raise MapUpdateError(new, f"frames of the camera '{landmark_camera(train).to_string()}', {what} has the "
                                  f"camera '{lm.camera.to_string()}' and a map has one camera; {_KEEP_MAP}")
    return dataset_sources(train, source)


def _extend_map(loc, kept, train, source, inputs, *, n_jobs=1, progress=False, log=None):
    """``(map, {"pool", "settings"}, summary)``: the new frames' pool (their map features
    extracted once, the dataset's ``source``), merged into the kept one and selected
    again at the kept count and PQ layout within the kept ``map_bytes``."""
    from dataclasses import replace

    from sasse.features.extract import extract
    from sasse.features.local import LocalFeatures
    from sasse.features.query import QueryFeatureExtractor
    from sasse.landmarks.budget import map_within
    from sasse.landmarks.build import landmark_pool, merge_pools, select_landmarks

    lm = loc.landmarks
    old, s = kept
    ex = extract(train.image_paths, QueryFeatureExtractor(LocalFeatures(lm.feature, int(s["max_features"]))),
                 n_jobs=n_jobs, progress=progress, progress_desc="map features")
    # The keypoints are back-projected through the map's camera: an image of another size
    # than the camera the dataset declares would put its landmarks anywhere.
    size = (int(lm.intrinsics["width"]), int(lm.intrinsics["height"]))
    bad = [(p, f.image_size) for p, (f, _) in zip(train.image_paths, ex.descriptors) if tuple(f.image_size) != size]
    if bad:
        (path, (w, h)) = bad[0]
        raise MapUpdateError(path, f"the image is {w} x {h} pixels ({len(bad)} of the {len(train)} new images), the "
                                   f"dataset's camera, the map's '{lm.camera.to_string()}', is {size[0]} x {size[1]}; "
                                   f"give the dataset the camera of its images, {_KEEP_MAP}")
    feats = [(f.keypoints, f.descriptors) for f, _ in ex.descriptors]
    add = landmark_pool(feats, train.poses, train.sequences, lm.intrinsics, source=source, voxel=s["voxel"],
                        counts=True, **inputs)
    pool = merge_pools(old, add, s["n_frames"], s["voxel"])
    T = int(s["n_frames"]) + len(train)
    n = min(int(s["n_landmarks"]), len(pool[0]))
    data, _, nbytes = map_within(pool, T, lm.intrinsics, n, int(s["pq_m"]), int(s["pq_bits"]), int(s["map_bytes"]),
                                 min_per_frame=int(s["min_per_frame"]), max_features=int(s["max_features"]),
                                 seed=int(s["seed"]))
    if nbytes > s["map_bytes"]:
        raise ValueError(f"the updated landmark map takes {nbytes:,} bytes, over its budget of {s['map_bytes']:,}")
    data = replace(data, feature=lm.feature)
    seen = np.zeros(T, int)                          # landmarks of the map each frame observes
    for i in select_landmarks(pool[2], T, len(data), int(s["min_per_frame"])):
        seen[pool[2][i]] += 1
    new_frames = seen[int(s["n_frames"]):]
    summary = {"source": source, "pool": len(pool[0]), "pool_before": len(old[0]), "pool_new": len(add[0]),
               "landmarks": len(data), "map_bytes": nbytes, "map_budget": int(s["map_bytes"]),
               "new_frames_covered": int((new_frames >= int(s["min_per_frame"])).sum()),
               "new_frames": len(train), "min_per_frame": int(s["min_per_frame"])}
    if log is not None:
        log(f"map: {len(add[0]):,} landmarks from the {len(train)} new frames ({source}), {len(pool[0]):,} in the "
            f"merged pool (was {len(old[0]):,}); {len(data):,} selected, {nbytes:,} bytes of {s['map_bytes']:,}")
    return data, {"pool": pool, "settings": {**s, "n_frames": T}}, summary


def update(model_path, new, out=None, *, client=None, progress=False, log=None, force=False, n_jobs=1) -> dict:
    """Add frames to a model with training statistics; writes ``out`` (default: in place,
    atomically).  ``new``: a descriptor store with poses, or a dataset folder (its
    training split, described with the model's own descriptor).  Returns a summary.

    A model with a landmark map and its pool (``LMPL``, written by ``sasse train
    --keep-stats``) takes a dataset folder's frames into the map too: their map features
    are extracted once (``n_jobs`` processes), their pool built with the dataset's own
    source (depth, a COLMAP model's points, triangulation among the new frames), merged
    into the kept pool and the map selected again at its count and PQ layout within its
    bytes (:func:`_extend_map`); the merged pool is stored again.

    Refused before any extraction unless ``force`` (:class:`ForeignFramesError`):
    frames of another scene (the model's META ``dataset`` against the store manifest's
    ``dataset`` or the dataset folder's name; unknown on either side: not checked); a
    store made with another descriptor or codebook (its manifest's ``params``, which
    hold ``fitted_sha256``, the SHA-256 of the descriptor section, against the model's
    own descriptor), or a store without ``params`` for a model that has a descriptor.
    For a model with a map (:class:`MapUpdateError`; with ``force`` the map is kept as
    it is): a store (no local features), a model without its pool or with a pool of more
    frames than its statistics, a map of a user's feature kind, a dataset of another
    camera, or without a camera or landmark source; after the extraction, images of
    another size than the dataset's camera."""
    from sasse.datasets import load_dataset
    from sasse.estimator import SASSE, check_rows
    from sasse.localizer import Localizer
    from sasse.pose import as_poses
    from sasse.scale.store import StoreError

    say = log or (lambda *_: None)
    model_path = Path(os.fspath(model_path))
    loc = Localizer.load(model_path)
    ts = stats_from_model(loc.core, model_path)
    kept = pool_from_model(loc.core)
    plan = train = None
    try:
        st = DescriptorStore(new)
    except StoreError:
        where = Path(os.fspath(new))
        if not where.exists():          # neither a store nor a folder: say so, not "manifest.json missing"
            raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), os.fspath(new)) from None
        if not where.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR) + ": expected a dataset folder or a "
                                     "descriptor store", os.fspath(new)) from None
        if (where / "manifest.json").exists():
            raise
        ds = load_dataset(new)
        train = ds.split("train")
        if not force:
            _check_new_frames(loc, new, ds.name, None, from_store=False)
        st = None
    else:
        if not force:
            _check_new_frames(loc, new, st.dataset, st.params, from_store=True)
    if loc.landmarks is not None:
        try:
            plan = _map_plan(model_path, loc, kept, new, train, int(ts.labels.size))
        except MapUpdateError as e:
            if not force:
                raise
            say(f"--force: {e.what.split('; ')[0]}; the map is kept as it is")
    if st is None:
        from sasse.scale.extract import store_from_dataset

        st = store_from_dataset(new, loc, store_dir=f"{model_path}.update.store", client=client,
                                progress=progress, log=log)
    d = loc.core.dim
    if st.dim != d:
        raise ValueError(f"{st.root}: descriptors of d = {st.dim}, the model's d = {d}")
    est = SASSE(**{k: v for k, v in ts.params.items() if k in SASSE().get_params()})
    est.set_params(decoder=loc.core.decoder)
    bits, _, k = est.check_params()
    if est.rotation != "quaternion":
        # The hemisphere's alignment follows each part's mean rotation, which new frames
        # move; the update keeps the quaternion range arithmetic of format 1.1.
        raise ValueError(f"{model_path}: incremental update supports rotation='quaternion' only, the model "
                         f"has rotation={est.rotation!r}; refit on all frames (sasse train)")
    run = _Runner(client)
    P = as_poses(st.poses())
    specs = [(os.fspath(st.root), name, rows, d, None) for name, rows in st.shards]
    if k == 1:
        labels = np.zeros(len(st), dtype=np.intp)
    else:
        if est.cluster_on == "positions":
            labels = est.assign(None, P, ts.centers)
        else:
            labels = np.concatenate(run.map(_assign, specs, centers=ts.centers)) if specs else \
                np.zeros(0, np.intp)
    offsets = np.cumsum([0] + [rows for _, rows in st.shards])
    specs = [s[:4] + (labels[a:b],) for s, a, b in zip(specs, offsets[:-1], offsets[1:])]
    clamped = 0
    new_poses = [PoseSummary.from_poses(P[labels == j]) for j in range(k)]
    if est.encoding in _RANGE_ENCODINGS:
        for j, p in enumerate(new_poses):
            m = labels == j
            clamped += int(((P[m] < ts.poses[j].lo) | (P[m] > ts.poses[j].hi)).any(axis=1).sum())
    L = ts.stats[0].mean_y.size
    add = run.reduce_stats(specs, 4, k=k, d=d, L=L, encoding=est.encoding, bits=bits,
                           lo=[p.lo for p in ts.poses], hi=[p.hi for p in ts.poses]) if specs else \
        [PartStats(d, L) for _ in range(k)]
    for j in range(k):
        lo, hi = ts.poses[j].lo.copy(), ts.poses[j].hi.copy()
        ts.stats[j].merge(add[j])
        ts.poses[j].merge(new_poses[j])
        if est.encoding in _RANGE_ENCODINGS:
            ts.poses[j].lo, ts.poses[j].hi = lo, hi
    ts.labels = np.concatenate([ts.labels, labels])
    # The save check's sample: evenly spaced new frames (the old ones are not re-read).
    rows = check_rows(len(st))
    check_X = _sample_rows(specs, [rows[(rows >= a) & (rows < b)] - a for a, b in zip(offsets[:-1], offsets[1:])]) \
        if len(st) else np.zeros((0, d), np.float32)
    est.solve(ts.stats, ts.poses, labels=ts.labels, cluster_centers=ts.centers, router=ts.router,
              n_features=d, part_seeds=ts.part_seeds, check_X=check_X)
    est.training_stats_ = ts
    meta = dict(loc.core.metadata)
    meta["updates"] = int(meta.get("updates", 0)) + 1
    for key in ("library", "library_version", "created_unix", "training_params", "parts", "descriptor"):
        meta.pop(key, None)
    target = Path(os.fspath(out)) if out is not None else model_path
    updated = Localizer(est, loc.descriptor)
    pool_out, mapped = None, None
    if plan is not None:
        try:
            lm, pool_out, mapped = _extend_map(loc, kept, train, *plan, n_jobs=n_jobs, progress=progress, log=log)
        except MapUpdateError as e:                 # the new images' sizes
            if not force:
                raise
            say(f"--force: {e.what.split('; ')[0]}; the map is kept as it is")
            plan = None
        else:
            updated.set_landmarks(lm)
            if isinstance(meta.get("map_search"), dict):
                meta["map_search"] = {**meta["map_search"], "landmarks": len(lm), "map_bytes": mapped["map_bytes"]}
    if plan is None and loc.landmarks is not None:  # only with force: the map (and its pool) as they were
        updated.set_landmarks(loc.landmarks)
        if kept is not None:
            body = next(b for t, b in loc.core.extra_sections.items()
                        if (t.encode() if isinstance(t, str) else t) == POOL_TAG)
            pool_out = (POOL_TAG, bytes(body), 0)
    path = save_with_stats(updated, target, dtype=loc.core.storage, metadata=meta,
                           dataset=loc.core.metadata.get("dataset"), pool=pool_out)
    return {"model": str(path), "added": len(st), "total": int(ts.labels.size), "clamped": clamped,
            "per_part": [int(s.n) for s in ts.stats], "estimator": est, "map": mapped}


def strip(model_path, out=None) -> dict:
    """Remove the sections kept for updates (:data:`UPDATE_TAGS`: ``STAT``, ``LMPL``;
    every other section kept byte for byte by the C++ container,
    ``_core.without_sections``); writes ``out`` (default: in place, atomically).
    Returns the sizes, and in ``"damaged"`` the error of a file that did not load as it
    was (None if it did).

    ``without_sections`` checks every kept section as a load does but only frames the
    removed ones, so a model whose only damage is in its ``STAT`` or ``LMPL`` body (or in
    a rule between them and the map) is stripped back to a valid file; the result is
    loaded whole before anything is written.  A file damaged elsewhere (the header, a
    checksum, another section) is refused with the error its load gives (with damage in
    the removed sections too: the other damage's), and nothing is written."""
    model_path = Path(os.fspath(model_path))
    try:
        model_io.load(model_path)                  # path errors and the size cap, as every load names them
        damaged = None
    except _core.FormatError as e:
        if e.offset is None or e.offset < model_io.HEADER_BYTES:
            raise                                  # the path, the header or a checksum: nothing to strip around
        damaged = e
    data = model_path.read_bytes()
    # Raises the error of damage beyond the removed sections: for damage there alone,
    # the very error of the load above (the same parsers at the same offsets).
    stripped = _core.without_sections(data, [t.decode() for t in UPDATE_TAGS], os.fspath(model_path))
    target = Path(os.fspath(out)) if out is not None else model_path
    model_io._atomic_write(target, stripped)
    return {"model": str(target), "before": len(data), "after": len(stripped), "removed": len(data) - len(stripped),
            "damaged": None if damaged is None else str(damaged)}
