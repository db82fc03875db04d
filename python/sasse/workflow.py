"""``sasse train`` / ``sasse eval`` on a dataset folder: the logic behind the CLI."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sasse.datasets import Dataset, DatasetError, load_7scenes, load_cambridge, load_generic
from sasse.evaluation import summarize
from sasse.pose import quat_to_rotmat

__all__ = ["FORMATS", "DESCRIPTORS", "detect_format", "load_dataset", "make_descriptor", "train",
           "evaluate", "pgo_refine", "read_vo", "read_relative_poses"]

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
          precision=16, encoding="ieee", n_jobs=2, cache_dir=None, seed=0, dtype="float16",
          max_features=1000, log=print) -> dict:
    """Fit a Localizer on the train split and save it to ``out``; returns a summary."""
    from sasse.estimator import SASSE
    from sasse.localizer import Localizer

    ds = load_dataset(dataset_path, fmt)
    tr = ds.split("train")
    _check_same_size(tr.image_paths)
    log(f"{ds.name}: {len(tr)} training images ({ds.info.get('layout')})")
    t0 = time.perf_counter()
    est = SASSE(r=r, n_clusters=clusters, precision=precision, encoding=encoding, random_state=seed)
    loc = Localizer.fit(tr.image_paths, tr.poses, make_descriptor(descriptor, max_features, seed), est,
                        n_jobs=n_jobs, cache_dir=cache_dir)
    path = loc.save(out, dtype=dtype, dataset=ds.name, metadata={"descriptor_name": descriptor})
    return {"model": str(path), "train_images": len(tr), "train_s": time.perf_counter() - t0,
            "storage_bytes": loc.storage_bytes()["total"], "file_bytes": Path(path).stat().st_size}


def read_vo(seq_dir: Path, n_frames: int) -> np.ndarray:
    """``vo.txt`` of a sequence (lines ``frame qw qx qy qz tx ty tz``) as ``(n_frames, 7)``."""
    f = Path(seq_dir, "vo.txt")
    if not f.is_file():
        raise DatasetError(f"{f}: no visual-odometry file for --pgo")
    out = np.full((n_frames, 7), np.nan)
    for i, line in enumerate(f.read_text().splitlines(), 1):
        if line.startswith("#") or not line.strip():
            continue
        vals = line.split()
        if len(vals) != 8:
            raise DatasetError(f"{f}:{i}: expected 'frame qw qx qy qz tx ty tz', found {line!r}")
        j = int(vals[0])
        if 0 <= j < n_frames:
            out[j] = [float(v) for v in vals[1:]]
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
    for i, line in enumerate(f.read_text().splitlines(), 1):
        if line.startswith("#") or not line.strip():
            continue
        vals = line.split()
        if len(vals) != 9:
            raise DatasetError(f"{f}:{i}: expected 'sequence frame qw qx qy qz tx ty tz', found {line!r}")
        try:
            out.setdefault(vals[0], {})[int(vals[1])] = np.array([float(v) for v in vals[2:]])
        except ValueError:
            raise DatasetError(f"{f}:{i}: not a number in {line!r}") from None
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


def evaluate(model_path, dataset_path, *, fmt="auto", pgo=False, relative_poses=None,
             n_jobs=2) -> list[dict]:
    """Rows (sasse, and sasse + PGO with ``pgo``) of errors on the test split."""
    from sasse.localizer import Localizer

    loc = Localizer.load(model_path)
    ds = load_dataset(dataset_path, fmt)
    te = ds.split("test")
    _check_same_size(te.image_paths)
    t0 = time.perf_counter()
    P = loc.localize_batch(te.image_paths, n_jobs=n_jobs)
    per_frame = (time.perf_counter() - t0) / len(te)
    st = loc.storage_bytes()["total"]
    rows = [{"method": "sasse", "storage_bytes": st, "train_s": 0.0, "query_us": per_frame * 1e6,
             "frames": len(te), **summarize(P, te.poses)}]
    if pgo:
        rows.append({"method": "sasse + PGO", "storage_bytes": st, "train_s": 0.0,
                     "query_us": per_frame * 1e6, "frames": len(te), **summarize(pgo_refine(te, P, relative_poses), te.poses)})
    return rows
