"""``sasse train`` / ``sasse eval`` on a dataset folder: the logic behind the CLI."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sasse.datasets import Dataset, DatasetError, load_7scenes, load_cambridge, load_generic
from sasse.evaluation import summarize
from sasse.pose import quat_to_rotmat

__all__ = ["FORMATS", "DESCRIPTORS", "detect_format", "load_dataset", "make_descriptor", "train",
           "evaluate", "pgo_refine", "read_vo", "read_relative_poses", "write_figures"]

FORMATS = ("auto", "7scenes", "cambridge", "generic")
#: Descriptor names of the CLI: aggregator-localfeatures.
DESCRIPTORS = ("vlad-sift", "vlad-rootsift", "vlad-orb", "fisher-sift", "fisher-rootsift")
#: Relative weight of a VO edge against an absolute prior in the PGO (VO noise of the
#: demo scene is 5 mm a frame against decimetres for one-image predictions).
PGO_EDGE_WEIGHT = 100.0
PGO_WINDOW = 10


def detect_format(path) -> str:
    """7scenes (TrainSplit.txt), cambridge (dataset_train.txt) or generic (.csv/.json)."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: no such dataset folder or file")
    if p.is_file():
        if p.suffix.lower() in (".csv", ".json"):
            return "generic"
        raise DatasetError(f"{p}: a dataset file must be a .csv or .json image list")
    if (p / "TrainSplit.txt").is_file():
        return "7scenes"
    if (p / "dataset_train.txt").is_file():
        return "cambridge"
    raise DatasetError(f"{p}: not a 7-Scenes scene (no TrainSplit.txt) nor a Cambridge scene "
                       "(no dataset_train.txt); pass --format or a .csv/.json list")


def load_dataset(path, fmt: str = "auto") -> Dataset:
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    fmt = detect_format(path) if fmt == "auto" else fmt
    return {"7scenes": load_7scenes, "cambridge": load_cambridge, "generic": load_generic}[fmt](path)


def make_descriptor(name: str, max_features: int = 1000, seed: int = 0):
    from sasse.features.descriptor import ImageDescriptor
    from sasse.features.fisher import FisherVector
    from sasse.features.local import LocalFeatures
    from sasse.features.vlad import VLAD

    if name not in DESCRIPTORS:
        raise ValueError(f"descriptor must be one of {DESCRIPTORS}, got {name!r}")
    agg, local = name.split("-")
    aggregator = VLAD(n_clusters=8, random_state=seed) if agg == "vlad" else FisherVector(random_state=seed)
    return ImageDescriptor(LocalFeatures(local, max_features), aggregator)


def _check_same_size(paths):
    """All images of a run must share one size (descriptors would not be comparable)."""
    import cv2

    sizes = {}
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DatasetError(f"{p}: unreadable or corrupt image")
        sizes.setdefault(img.shape[:2], p)
        if len(sizes) > 1:
            (s1, p1), (s2, p2) = list(sizes.items())[:2]
            raise DatasetError(f"mixed image sizes: {p1} is {s1[1]}x{s1[0]}, {p2} is {s2[1]}x{s2[0]}")


def train(dataset_path, out, *, fmt="auto", descriptor="vlad-rootsift", r=50, clusters=4,
          precision=16, encoding="ieee", decoder="sign", n_jobs=2, cache_dir=None, seed=0, dtype="float16",
          max_features=1000, progress=False, log=print) -> dict:
    """Fit a Localizer on the train split and save it to ``out``; returns a summary.
    ``progress`` draws the extraction's bar (on a terminal only)."""
    from sasse.estimator import SASSE
    from sasse.localizer import Localizer

    ds = load_dataset(dataset_path, fmt)
    tr = ds.split("train")
    _check_same_size(tr.image_paths)
    log(f"{ds.name}: {len(tr)} training images ({ds.info.get('layout')})")
    t0 = time.perf_counter()
    est = SASSE(r=r, n_clusters=clusters, precision=precision, encoding=encoding, decoder=decoder,
                random_state=seed)
    loc = Localizer.fit(tr.image_paths, tr.poses, make_descriptor(descriptor, max_features, seed), est,
                        n_jobs=n_jobs, cache_dir=cache_dir, progress=progress)
    path = loc.save(out, dtype=dtype, dataset=ds.name, metadata={"descriptor_name": descriptor})
    return {"model": str(path), "train_images": len(tr), "train_s": time.perf_counter() - t0,
            "storage_bytes": loc.storage_bytes()["total"], "file_bytes": Path(path).stat().st_size}


def _pose_lines(f: Path, layout: str):
    """``(sequence or None, frame, 7-vector)`` of each line ``[sequence] frame qw qx qy qz
    tx ty tz`` of ``f`` (``#`` comments and blank lines skipped); ``layout`` is the
    expected line, named in the errors."""
    n_fields = len(layout.split())
    for i, line in enumerate(f.read_text().splitlines(), 1):
        if line.startswith("#") or not line.strip():
            continue
        vals = line.split()
        if len(vals) != n_fields:
            raise DatasetError(f"{f}:{i}: expected '{layout}', found {line!r}")
        try:
            yield (vals[0] if n_fields == 9 else None), int(vals[-8]), np.array([float(v) for v in vals[-7:]])
        except ValueError:
            raise DatasetError(f"{f}:{i}: not a number in {line!r}") from None


def read_vo(seq_dir: Path, n_frames: int) -> np.ndarray:
    """``vo.txt`` of a sequence (lines ``frame qw qx qy qz tx ty tz``) as ``(n_frames, 7)``."""
    f = Path(seq_dir, "vo.txt")
    if not f.is_file():
        raise DatasetError(f"{f}: no visual-odometry file for --pgo")
    out = np.full((n_frames, 7), np.nan)
    for _, j, pose in _pose_lines(f, "frame qw qx qy qz tx ty tz"):
        if 0 <= j < n_frames:
            out[j] = pose
    return out


def read_relative_poses(path) -> dict:
    """A relative-pose file for ``sasse eval --pgo --relative-poses FILE``: lines
    ``sequence frame qw qx qy qz tx ty tz`` (``#`` comments), the pose of ``frame`` in
    the previous frame of its sequence, as ``vo.txt`` but with the sequence name first.
    Returns ``{sequence: {frame: 7-vector}}``."""
    f = Path(path)
    if not f.is_file():
        raise DatasetError(f"{f}: no such relative-pose file")
    out: dict = {}
    for seq, j, pose in _pose_lines(f, "sequence frame qw qx qy qz tx ty tz"):
        out.setdefault(seq, {})[j] = pose
    return out


def pgo_refine(ds: Dataset, P: np.ndarray, relative_poses=None) -> np.ndarray:
    """Causal sliding-window PGO (window 10) of predictions ``P`` per sequence of ``ds``,
    with the VO of ``relative_poses`` (a file, see :func:`read_relative_poses`) or else
    of each sequence folder's ``vo.txt``."""
    from sasse.pgo import refine_online

    rel = read_relative_poses(relative_poses) if relative_poses is not None else None
    out = P.copy()
    for seq in map(str, np.unique(ds.sequences)):
        idx = np.flatnonzero(ds.sequences == seq)
        idx = idx[np.argsort(ds.frames[idx])]
        if rel is None:
            vo = read_vo(Path(ds.image_paths[idx[0]]).parent, int(ds.frames[idx].max()) + 1)[ds.frames[idx]]
        else:
            if seq not in rel:
                raise DatasetError(f"{relative_poses}: no relative poses for sequence {seq!r}")
            vo = np.array([rel[seq].get(int(f), np.full(7, np.nan)) for f in ds.frames[idx]])
        if np.isnan(vo[1:, 4:]).any():
            missing = int(ds.frames[idx][1:][np.isnan(vo[1:, 4]).argmax()])
            raise DatasetError(f"{relative_poses or Path(ds.image_paths[idx[0]]).parent / 'vo.txt'}: "
                               f"no relative pose for frame {missing} of sequence {seq!r}")
        R = quat_to_rotmat(P[idx, :4])
        w = np.full(len(idx) - 1, PGO_EDGE_WEIGHT)
        out[idx, 4:] = refine_online(R, P[idx, 4:], vo[1:, 4:], window=PGO_WINDOW, edge_weights=w)
    return out


def evaluate(model_path, dataset_path, *, fmt="auto", pgo=False, relative_poses=None, n_jobs=2,
             baselines=False, plots=None, progress=False) -> list[dict]:
    """Rows of errors on the test split: sasse, and sasse + PGO with ``pgo``.

    baselines : also fit the peers of :mod:`sasse.baselines` (mean pose, random pose,
        top-1 retrieval, direct ridge) on the training split's descriptors, computed
        with the model's own descriptor, and add their rows (+ PGO with ``pgo`` for the
        retrieval and ridge peers).  Storage of retrieval and ridge includes the
        descriptor's parameters (codebook / GMM), as sasse's does.
    plots : a folder for the figures of :func:`write_figures`.
    Query times are per frame: sasse's includes the descriptor computation (the whole
    image-to-pose path); the baselines' are the batch prediction over the test set per
    frame, descriptors excluded.
    """
    from sasse.features.extract import extract
    from sasse.localizer import Localizer

    loc = Localizer.load(model_path)
    loc._need_descriptor()                                # evaluation starts from images
    ds = load_dataset(dataset_path, fmt)
    te = ds.split("test")
    _check_same_size(te.image_paths)
    t0 = time.perf_counter()
    Xte = extract(te.image_paths, loc.descriptor, n_jobs=n_jobs, progress=progress,
                  progress_desc="descriptors (test)").stacked()
    Xte = np.ascontiguousarray(Xte, np.float32)
    P = loc.core.predict_batch(Xte)
    per_frame = (time.perf_counter() - t0) / len(te)
    st = loc.storage_bytes()["total"]
    preds = {"sasse": P}
    rows = [{"method": "sasse", "storage_bytes": st, "train_s": 0.0, "query_us": per_frame * 1e6,
             "frames": len(te), **summarize(P, te.poses)}]

    def add_pgo(name, P, row):
        t0 = time.perf_counter()
        Pg = pgo_refine(te, P, relative_poses)
        pgo_us = (time.perf_counter() - t0) / len(te) * 1e6
        preds[f"{name} + PGO"] = Pg
        rows.append({**row, "method": f"{name} + PGO", "query_us": row["query_us"] + pgo_us,
                     **summarize(Pg, te.poses)})

    if pgo:
        add_pgo("sasse", P, rows[0])
    if baselines:
        from sasse.baselines import DirectRidge, MeanPose, RandomPose, Retrieval

        tr = ds.split("train")
        _check_same_size(tr.image_paths)
        Xtr = np.ascontiguousarray(extract(tr.image_paths, loc.descriptor, n_jobs=n_jobs, progress=progress,
                                           progress_desc="descriptors (train)").stacked(), np.float32)
        desc_bytes = int(loc.descriptor.parameter_bytes(False))
        for peer, uses_desc in ((MeanPose(), False), (RandomPose(), False), (Retrieval(), True),
                                (DirectRidge(), True)):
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
        write_figures(plots, te.poses, preds, te.sequences, te.frames, focus=focus, trajectory_methods=focus,
                      along_methods=focus + [n for n in preds if n.startswith("top-1")][:1],
                      title=f"{ds.name}")
    return rows


def write_figures(out_dir, truth, preds: dict, sequences, frames, *, focus=None, trajectory_methods=None,
                  along_methods=None, title: str = "") -> dict:
    """The comparison figures of ``sasse demo`` and ``sasse eval --plots`` as PNGs in
    ``out_dir``: translation- and rotation-error CDFs of every method in ``preds``
    (``{name: (n, 7)}``), a top-down trajectory (``trajectory_methods``, default the
    first) and the errors along the sequences (``along_methods``, default all).
    ``truth (n, 7)``, ``sequences`` and ``frames`` (n,) describe the test frames; the CDF
    axes end at the 95th percentile of the ``focus`` methods (default all).
    Returns ``{"cdf_translation", "cdf_rotation", "trajectory", "errors_along_sequence": path}``."""
    from sasse import plots
    from sasse.evaluation import pose_errors

    out_dir = Path(out_dir)
    names = list(preds)
    if not names:
        raise ValueError("write_figures: no predictions given")
    truth = np.asarray(truth, float)
    seqs, frs = np.asarray(sequences), np.asarray(frames)
    if len(seqs) != len(truth) or len(frs) != len(truth):
        raise ValueError(f"sequences and frames must have {len(truth)} entries, got {len(seqs)} and {len(frs)}")
    order = np.lexsort((frs, seqs))                    # sequence order, then frame order
    errs = {n: pose_errors(preds[n], truth) for n in names}
    focus = focus or names
    pfx = f"{title}: " if title else ""
    # (a floor keeps the axis valid when the focus methods are exact)
    tmax = max(max(np.percentile(errs[n][0], 95) for n in focus), 1e-3)
    rmax = max(max(np.percentile(errs[n][1], 95) for n in focus), 1e-2)
    out = {
        "cdf_translation": plots.error_cdf({n: e[0] for n, e in errs.items()}, out_dir / "cdf_translation.png",
                                           "translation error (m)", xmax=1.05 * tmax,
                                           title=f"{pfx}translation error"),
        "cdf_rotation": plots.error_cdf({n: e[1] for n, e in errs.items()}, out_dir / "cdf_rotation.png",
                                        "rotation error (°)", xmax=1.05 * rmax, title=f"{pfx}rotation error"),
        "trajectory": plots.trajectory_topdown(truth[order], {n: np.asarray(preds[n])[order]
                                                              for n in (trajectory_methods or names[:1])},
                                               out_dir / "trajectory.png", sequences=seqs[order],
                                               title=f"{pfx}test trajectory from above"),
    }
    along = along_methods or names
    _, starts = np.unique(seqs[order], return_index=True)
    # log axis: exact frames are drawn at 0.1 mm / 0.001 deg
    out["errors_along_sequence"] = plots.errors_along_sequence(
        {n: np.maximum(errs[n][0][order], 1e-4) for n in along},
        {n: np.maximum(errs[n][1][order], 1e-3) for n in along},
        out_dir / "errors_along_sequence.png", boundaries=sorted(starts[starts > 0]),
        title=f"{pfx}errors along the test sequences")
    return out
