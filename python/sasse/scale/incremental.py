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
"""
from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np

from sasse import _core, model_io
from sasse.scale.fit import TrainingStats, _assign, _Runner, _sample_rows
from sasse.scale.store import DescriptorStore
from sasse.stats import PartStats, PoseSummary

__all__ = ["STAT_TAG", "StatsSectionError", "stats_section", "stats_from_model", "update", "strip",
           "save_with_stats"]

STAT_TAG = b"STAT"
STAT_VERSION = 1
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
    head = json.dumps({"params": _json_params(ts.params), "part_seeds": ts.part_seeds, "k": k, "d": d, "L": L,
                       "n": [int(s.n) for s in ts.stats],
                       "arrays": [[name, a.dtype.str, list(a.shape)] for name, a in arrays]},
                      sort_keys=True).encode()
    blob = [struct.pack("<IIQ", STAT_VERSION, 0, len(head)), head, b"\0" * (-len(head) % 8)]
    for _, a in arrays:
        b = a.tobytes()
        blob += [b, b"\0" * (-len(b) % 8)]
    return STAT_TAG, b"".join(blob), 0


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


def save_with_stats(localizer, path, dtype="float16", metadata=None, dataset=None) -> Path:
    """Save a :class:`sasse.Localizer` whose estimator has ``training_stats_`` with the
    ``STAT`` section; refused (ValueError, before writing) beyond the file size cap."""
    est = localizer.estimator
    sec = stats_section(est.training_stats_, est.n_features_in_, est.label_dim_)
    if len(sec[1]) > MAX_MODEL_BYTES - 2**20:
        raise ValueError(f"training statistics of {len(sec[1]) / 2**30:.2f} GiB exceed the model file's "
                         f"1 GiB cap; save without them (d = {est.n_features_in_}, k = {len(est.parts_)})")
    return localizer.save(path, dtype=dtype, metadata=metadata, dataset=dataset, extra_sections=[sec])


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
    if loc.landmarks is not None:
        raise ForeignFramesError(new, f"the model has a landmark map ({len(loc.landmarks):,} landmarks) that "
                                      f"`update` cannot extend (descriptor stores keep no local features), so the "
                                      f"map would not cover the new frames; with --force the pose model takes "
                                      f"them and the map is kept as it is")


def update(model_path, new, out=None, *, client=None, progress=False, log=None, force=False) -> dict:
    """Add frames to a model with training statistics; writes ``out`` (default: in place,
    atomically).  ``new``: a descriptor store with poses, or a dataset folder (its
    training split, described with the model's own descriptor).  Returns a summary.

    Refused (:class:`ForeignFramesError`, before any extraction) unless ``force``:
    frames of another scene (the model's META ``dataset`` against the store manifest's
    ``dataset`` or the dataset folder's name; unknown on either side: not checked); a
    store made with another descriptor or codebook (its manifest's ``params``, which
    hold ``fitted_sha256``, the SHA-256 of the descriptor section, against the model's
    own descriptor), or a store without ``params`` for a model that has a descriptor;
    a model with a landmark map, which update cannot extend.  With ``force`` the
    landmark map is kept as it was."""
    from sasse.estimator import SASSE, check_rows
    from sasse.localizer import Localizer
    from sasse.pose import as_poses
    from sasse.scale.store import StoreError

    model_path = Path(os.fspath(model_path))
    loc = Localizer.load(model_path)
    ts = stats_from_model(loc.core, model_path)
    try:
        st = DescriptorStore(new)
    except StoreError:
        if not Path(os.fspath(new)).is_dir() or (Path(os.fspath(new)) / "manifest.json").exists():
            raise
        from sasse.datasets import load_dataset
        from sasse.scale.extract import store_from_dataset

        if not force:
            _check_new_frames(loc, new, load_dataset(new).name, None, from_store=False)
        st = store_from_dataset(new, loc, store_dir=f"{model_path}.update.store", client=client,
                                progress=progress, log=log)
    else:
        if not force:
            _check_new_frames(loc, new, st.dataset, st.params, from_store=True)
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
    if loc.landmarks is not None:                   # only with force: the map as it was
        updated.set_landmarks(loc.landmarks)
    path = save_with_stats(updated, target, dtype=loc.core.storage, metadata=meta,
                           dataset=loc.core.metadata.get("dataset"))
    return {"model": str(path), "added": len(st), "total": int(ts.labels.size), "clamped": clamped,
            "per_part": [int(s.n) for s in ts.stats], "estimator": est}


def strip(model_path, out=None) -> dict:
    """Remove the ``STAT`` section (every other section kept byte for byte by the C++
    container, ``_core.without_sections``, which validates the file first); writes
    ``out`` (default: in place, atomically).  Returns the sizes."""
    model_path = Path(os.fspath(model_path))
    model_io.load(model_path)                      # path errors and the size cap, as every load names them
    data = model_path.read_bytes()
    stripped = _core.without_sections(data, [STAT_TAG.decode()], os.fspath(model_path))
    target = Path(os.fspath(out)) if out is not None else model_path
    model_io._atomic_write(target, stripped)
    model_io.load(target)
    return {"model": str(target), "before": len(data), "after": len(stripped), "removed": len(data) - len(stripped)}
