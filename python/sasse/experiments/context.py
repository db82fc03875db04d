"""What every experiment shares: the dataset, cached descriptors, the split, seeds, and
the evaluation of SASSE and of its peers on exactly the same descriptors.

Conventions (stated once, used by every table and figure):

- **Split.** The dataset's own train/test split.  A training size ``n_train`` below the
  full split keeps ``n_train`` frames evenly spaced over the training frames (in
  dataset order), so a smaller database covers the same ground more sparsely; the test
  frames never change.
- **Seeds.** SASSE is fitted once per seed (``random_state`` 0 .. S-1: k-means, router,
  leverage sampler).  A row reports the median over seeds of the per-seed median
  errors, with the min and max over seeds as the spread.  Error curves (CDFs) pool the
  per-frame errors of all seeds.  Peers are deterministic given their seed 0 (PQ
  k-means) and fitted once.
- **Storage.** Bytes of what the pose model stores: SASSE's float16 weights, router,
  biases and bounds (``SASSE.storage_bytes("float16")``); the peers as documented in
  :mod:`sasse.baselines`.  The descriptor's own parameters (VLAD codebook, GMM), which
  every method needs alike, are reported separately (``Descriptors.param_bytes``).
- **Predictions** of SASSE come from the C++ core with float16 weights, as deployed.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sasse import model_io
from sasse.estimator import PAPER, PartTooSmallError, preset_label
from sasse.evaluation import pose_errors, summarize

__all__ = ["Context", "Descriptors", "ExperimentError", "DEFAULT_SASSE", "EXTERNAL", "TINY_IMAGE_SIZE",
           "tiny_image_descriptor", "summary_columns"]

#: The default SASSE configuration of the descriptor comparison and the peers' tables:
#: the paper's encoding, r = 50, k = 4 (lowered when a part would be too small).
DEFAULT_SASSE = {k: v for k, v in PAPER.items() if k != "decoder"}     # the paper's configuration
#: Name of the external-descriptor slot (``--external FILE.npy`` or the tiny image).
EXTERNAL = "external"
#: The tiny-image descriptor used when no ``--external`` file is given: grey image
#: resized (area averaging) to 24 x 18, minus its mean, L2-normalized; d = 432.
TINY_IMAGE_SIZE = (24, 18)


class ExperimentError(ValueError):
    """Bad experiment input (unknown name, descriptor, unreadable external file ...)."""


def summary_columns():
    """CSV columns of a result row, in order."""
    return ["experiment", "method", "family", "descriptor", "n_train", "n_test", "r", "k", "b", "encoding",
            "cluster_on", "seeds", "median_t_m", "median_r_deg", "median_t_min", "median_t_max",
            "median_r_min", "median_r_max", "mean_t_m", "mean_r_deg", "within_0.05m_5deg",
            "within_0.25m_2deg", "within_0.5m_5deg", "within_5m_10deg", "storage_bytes", "train_s",
            "query_us", "status"]


@dataclass
class Descriptors:
    name: str
    X: np.ndarray            # (n_frames, d) float32, row i = frame i of the dataset
    param_bytes: int         # stored parameters of the descriptor (codebook, GMM), float32
    seconds: float           # time to compute (0 when read from the cache)
    source: str              # "computed" | "cache" | a .npy path

    @property
    def dim(self) -> int:
        return int(self.X.shape[1])


def tiny_image_descriptor(path, size=TINY_IMAGE_SIZE) -> np.ndarray:
    """The tiny-image global descriptor of one image (see :data:`TINY_IMAGE_SIZE`)."""
    import cv2

    from sasse.features.local import read_image

    g = read_image(path).astype(np.float32)
    v = cv2.resize(g, size, interpolation=cv2.INTER_AREA).ravel()
    v -= v.mean()
    n = np.linalg.norm(v)
    return (v / n if n > 0 else v).astype(np.float32)


def _files_digest(paths) -> str:
    h = hashlib.sha256()
    for p in paths:
        st = os.stat(p)
        h.update(f"{os.path.abspath(p)}|{st.st_mtime_ns}|{st.st_size}\n".encode())
    return h.hexdigest()


class Context:
    """Dataset, descriptors (computed once, cached on disk), split, seeds, evaluation.

    Parameters
    ----------
    dataset : sasse.datasets.Dataset
    descriptor : default descriptor name (``features.DESCRIPTORS`` or ``"external"``)
    seeds : number of SASSE seeds per configuration
    quick : smaller grids (tests, a first look)
    cache_dir : folder of the local-feature and descriptor caches (None: no cache)
    external : a ``.npy`` of shape (len(dataset), d), row i = frame i; None: tiny image
    target : (metres, degrees) accuracy target of the scaling study
    sizes : training sizes of the scaling study (None: 5 sizes from min(300, N/2.5) to N)
    """

    def __init__(self, dataset, *, descriptor: str = "vlad-rootsift", seeds: int = 3, quick: bool = False,
                 cache_dir=None, n_jobs: int = 2, external=None, target=(0.2, 5.0), sizes=None,
                 max_features: int = 1000, log=print):
        from sasse.features.descriptor import DESCRIPTORS

        if descriptor not in DESCRIPTORS + (EXTERNAL,):
            raise ExperimentError(f"descriptor must be one of {DESCRIPTORS + (EXTERNAL,)}, got {descriptor!r}")
        if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
            raise ExperimentError(f"seeds must be an integer >= 1, got {seeds!r}")
        if len(target) != 2 or not all(np.isfinite(v) and v > 0 for v in target):
            raise ExperimentError(f"target must be (metres > 0, degrees > 0), got {target!r}")
        self.dataset = dataset
        self.descriptor = descriptor
        self.seeds = tuple(range(int(seeds)))
        self.quick = bool(quick)
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.n_jobs = int(n_jobs)
        self.external = None if external is None else Path(external)
        self.target = (float(target[0]), float(target[1]))
        self.max_features = int(max_features)
        self.log = log
        self.train_idx = np.flatnonzero(dataset.splits == "train")
        self.test_idx = np.flatnonzero(dataset.splits == "test")
        if self.train_idx.size == 0 or self.test_idx.size == 0:
            raise ExperimentError(f"{dataset.root}: the dataset needs both train and test frames, has "
                                  f"{self.train_idx.size} train and {self.test_idx.size} test")
        N = self.train_idx.size
        if sizes is None:
            lo = min(300, max(N * 2 // 5, 1))
            sizes = np.unique(np.round(np.linspace(lo, N, 5)).astype(int))
        sizes = np.asarray(sorted(set(int(s) for s in sizes)))
        if sizes.size == 0 or sizes.min() < 1 or sizes.max() > N:
            raise ExperimentError(f"scaling sizes must be in [1, {N}] (the training frames), got {list(sizes)}")
        self.sizes = sizes
        self._desc: dict = {}
        self._peers: dict = {}
        self.timings: dict = {}

    @classmethod
    def from_descriptors(cls, X_train, poses_train, X_test, poses_test, *, name: str = "synthetic",
                         descriptor: str = "vlad-rootsift", **kwargs) -> "Context":
        """A context on descriptors computed elsewhere (no images): ``X (n, d)`` and poses
        ``(n, 7)`` per split, stored as the descriptor ``descriptor``; the descriptor
        comparison then compares only the descriptors given (``descriptors=`` dict of
        ``name -> (X_train, X_test)`` adds more).  For tests and for callers with their
        own features."""
        from sasse.datasets import Dataset
        from sasse.pose import as_poses

        extra = kwargs.pop("descriptors", {})
        P = np.concatenate([as_poses(poses_train), as_poses(poses_test)])
        n_tr, n = len(X_train), len(P)
        ds = Dataset(name=name, root=Path(f"<{name}>"), image_paths=[f"<{name} frame {i}>" for i in range(n)],
                     poses=P, sequences=np.array(["train"] * n_tr + ["test"] * (n - n_tr)),
                     frames=np.r_[np.arange(n_tr), np.arange(n - n_tr)],
                     splits=np.array(["train"] * n_tr + ["test"] * (n - n_tr)))
        ctx = cls(ds, descriptor=descriptor, **kwargs)
        for nm, (a, b) in {descriptor: (X_train, X_test), **extra}.items():
            X = np.ascontiguousarray(np.concatenate([a, b]), np.float32)
            if X.ndim != 2 or len(X) != n:
                raise ExperimentError(f"descriptors {nm!r} must have shape ({n_tr} + {n - n_tr}, d), got {X.shape}")
            ctx._desc[nm] = Descriptors(nm, X, 0, 0.0, "given")
        ctx._fixed = list(ctx._desc)
        return ctx

    # ------------------------------------------------------------ descriptors
    def descriptor_names(self):
        """The descriptor comparison's list: the four image descriptors and the external
        one (a context built from descriptors: the ones it was given)."""
        if getattr(self, "_fixed", None):
            return list(self._fixed)
        return ["vlad-sift", "vlad-rootsift", "vlad-orb", "fisher-rootsift", EXTERNAL]

    def external_label(self) -> str:
        return f"external ({self.external.name})" if self.external is not None else \
            f"external (tiny image {TINY_IMAGE_SIZE[0]}x{TINY_IMAGE_SIZE[1]}, .npy)"

    def descriptors(self, name: str | None = None) -> Descriptors:
        """Descriptors of every frame for ``name`` (default: the context's), computed once."""
        name = name or self.descriptor
        if name not in self._desc and getattr(self, "_fixed", None):
            raise ExperimentError(f"descriptor {name!r} was not given to this context; it has {self._fixed}")
        if name not in self._desc:
            t0 = time.perf_counter()
            d = self._external() if name == EXTERNAL else self._image_descriptors(name)
            self._desc[name] = d
            self.timings[f"descriptors {name}"] = time.perf_counter() - t0
            self.log(f"descriptors {name}: d = {d.dim}, {d.source}, {time.perf_counter() - t0:.1f} s")
        return self._desc[name]

    def _cache_file(self, kind, payload) -> Path | None:
        if self.cache_dir is None:
            return None
        key = hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:24]
        return self.cache_dir / "descriptors" / f"{kind}-{key}.npz"

    def _image_descriptors(self, name) -> Descriptors:
        from sasse.features.extract import extract
        from sasse.features.descriptor import make_descriptor

        paths = [str(p) for p in self.dataset.image_paths]
        f = self._cache_file(name, {"descriptor": name, "max_features": self.max_features, "seed": 0,
                                    "frames": _files_digest(paths), "train": self.train_idx.tolist()})
        if f is not None and f.is_file():
            with np.load(f, allow_pickle=False) as z:
                return Descriptors(name, z["X"], int(z["param_bytes"]), 0.0, "cache")
        desc = make_descriptor(name, self.max_features, seed=0)
        local_cache = None if self.cache_dir is None else self.cache_dir / "local"
        t0 = time.perf_counter()
        chunk = 128
        # Pass 1: local features of the training images (cached per image), a bounded
        # sample of each image's rows kept to fit the aggregator.
        cap = max(1, -(-2 * desc.aggregator.max_samples // self.train_idx.size))
        rng = np.random.default_rng(0)
        sample = []
        for s in range(0, self.train_idx.size, chunk):
            ex = extract([paths[i] for i in self.train_idx[s:s + chunk]], desc.local, n_jobs=self.n_jobs,
                         cache_dir=local_cache, progress=False)
            for a in ex.descriptors:
                sample.append(a if len(a) <= cap else a[rng.choice(len(a), cap, replace=False)])
        desc.fit(sample)
        del sample
        # Pass 2: every frame's global descriptor (local features read back from the cache).
        X = np.zeros((len(paths), desc.dim), np.float32)
        for s in range(0, len(paths), chunk):
            ex = extract(paths[s:s + chunk], desc.local, n_jobs=self.n_jobs, cache_dir=local_cache,
                         progress=False)
            X[s:s + chunk] = desc.aggregator.transform(ex.descriptors)
        pb = int(desc.parameter_bytes(False))
        if f is not None:
            f.parent.mkdir(parents=True, exist_ok=True)
            tmp = f.with_name(f".{f.stem}.{os.getpid()}.tmp.npz")
            np.savez(tmp, X=X, param_bytes=np.int64(pb))
            os.replace(tmp, f)
        return Descriptors(name, X, pb, time.perf_counter() - t0, "computed")

    def _external(self) -> Descriptors:
        """``--external FILE.npy`` (validated by ``features.load_descriptors``), or the
        tiny image written to the cache as a ``.npy`` and read back the same way."""
        from sasse.features.external import load_descriptors

        n = len(self.dataset)
        if self.external is not None:
            try:
                X = load_descriptors(self.external)
            except ValueError as e:
                raise ExperimentError(str(e)) from None
            if X.shape[0] != n:
                raise ExperimentError(f"{self.external}: must have one row per frame of the dataset, "
                                      f"shape ({n}, d); got {X.shape}")
            return Descriptors(EXTERNAL, X, 0, 0.0, str(self.external))
        paths = [str(p) for p in self.dataset.image_paths]
        t0 = time.perf_counter()
        if self.cache_dir is not None:
            f = self.cache_dir / "descriptors" / (
                f"tinyimage-{TINY_IMAGE_SIZE[0]}x{TINY_IMAGE_SIZE[1]}-{_files_digest(paths)[:24]}.npy")
        else:
            import tempfile

            f = Path(tempfile.mkdtemp(prefix="sasse-exp-")) / "tinyimage.npy"
        if not f.is_file():
            f.parent.mkdir(parents=True, exist_ok=True)
            X = np.stack([tiny_image_descriptor(p) for p in paths])
            tmp = f.with_name(f".{f.stem}.{os.getpid()}.tmp.npy")
            np.save(tmp, X)
            os.replace(tmp, f)
        return Descriptors(EXTERNAL, load_descriptors(f), 0, time.perf_counter() - t0, str(f))

    # ----------------------------------------------------------------- split
    def train_subset(self, n_train: int | None = None) -> np.ndarray:
        """Dataset indices of ``n_train`` training frames evenly spaced (all by default)."""
        N = self.train_idx.size
        if n_train is None or n_train >= N:
            return self.train_idx
        if n_train < 1:
            raise ExperimentError(f"n_train must be >= 1, got {n_train}")
        return self.train_idx[np.unique(np.round(np.linspace(0, N - 1, int(n_train))).astype(int))]

    def data(self, descriptor: str | None = None, n_train: int | None = None):
        """``(Xtr, Ptr, Xte, Pte)`` for a descriptor and training size."""
        X = self.descriptors(descriptor).X
        tr = self.train_subset(n_train)
        P = self.dataset.poses
        return X[tr], P[tr], X[self.test_idx], P[self.test_idx]

    # ------------------------------------------------------------ evaluation
    def _row(self, method, family, descriptor, n_train, **extra):
        return {"method": method, "family": family, "descriptor": descriptor or self.descriptor,
                "n_train": int(n_train), "n_test": int(self.test_idx.size), **extra}

    def evaluate_sasse(self, label: str | None = None, *, descriptor: str | None = None,
                       n_train: int | None = None, seeds=None, stop_above=None, **params) -> dict:
        """Fit ``SASSE(**params, random_state=s)`` for every seed on the same descriptors;
        one row: median over seeds of per-seed medians, min/max spread, storage (float16),
        and the pooled per-frame errors under the private keys ``_t`` / ``_r``.

        A configuration the estimator refuses (e.g. a k-means part below the minimum
        size) gives a row with NaN errors, the reason in ``status`` and the exception
        under the private key ``_error`` (callers branch on its type).  With
        ``stop_above = (metres, degrees)`` the seeds stop as soon as more than half of
        them exceed either bound (the median over seeds then must too): status
        ``"stopped: ..."``, the medians of the seeds run so far.
        """
        from sasse.estimator import SASSE

        Xtr, Ptr, Xte, Pte = self.data(descriptor, n_train)
        seeds = self.seeds if seeds is None else tuple(seeds)
        p = {"r": 50, "n_clusters": 1, "precision": 16, "encoding": "ieee", "cluster_on": "descriptors", **params}
        if label is None:
            label = sasse_label(p)
        row = self._row(label, "sasse", descriptor, len(Xtr), r=p["r"], k=p["n_clusters"],
                        b=p["precision"] if p["encoding"] != "continuous" else None,
                        encoding=p["encoding"], cluster_on=p["cluster_on"], seeds=len(seeds), params=p)
        per, ts, rs, storage, train_s, query = [], [], [], [], [], []
        for s in seeds:
            t0 = time.perf_counter()
            try:
                est = SASSE(random_state=s, **p).fit(Xtr, Ptr)
            except ValueError as e:
                return {**row, **_nan_summary(), "storage_bytes": np.nan, "status": f"refused: {e}",
                        "_t": np.zeros(0), "_r": np.zeros(0), "_error": e}
            train_s.append(time.perf_counter() - t0)
            core = est.core_model("float16")
            t0 = time.perf_counter()
            P = core.predict_batch(np.ascontiguousarray(Xte, np.float32))
            query.append((time.perf_counter() - t0) / len(Xte) * 1e6)
            t, r = pose_errors(P, Pte)
            ts.append(t)
            rs.append(r)
            per.append(summarize(P, Pte))
            storage.append(model_io.storage(core)["model"])
            if stop_above is not None:
                need = len(seeds) // 2 + 1
                bad_t = sum(d["median_t_m"] > stop_above[0] for d in per)
                bad_r = sum(d["median_r_deg"] > stop_above[1] for d in per)
                if (bad_t >= need or bad_r >= need) and len(per) < len(seeds):
                    status = f"stopped: {max(bad_t, bad_r)} of {len(seeds)} seeds above the target"
                    break
        else:
            status = "ok"
        out = {k: float(np.median([d[k] for d in per])) for k in per[0]}
        mt = [d["median_t_m"] for d in per]
        mr = [d["median_r_deg"] for d in per]
        return {**row, **out, "median_t_min": min(mt), "median_t_max": max(mt), "median_r_min": min(mr),
                "median_r_max": max(mr), "storage_bytes": int(np.median(storage)),
                "train_s": float(np.median(train_s)), "query_us": float(np.median(query)), "status": status,
                "_t": np.concatenate(ts), "_r": np.concatenate(rs)}

    def evaluate_peer(self, peer, *, family: str, descriptor: str | None = None,
                      n_train: int | None = None) -> dict:
        """Fit one peer of :mod:`sasse.baselines` and evaluate it like SASSE."""
        Xtr, Ptr, Xte, Pte = self.data(descriptor, n_train)
        t0 = time.perf_counter()
        try:
            peer.fit(Xtr, Ptr)
        except ValueError as e:
            return {**self._row(peer.name, family, descriptor, len(Xtr)), **_nan_summary(),
                    "storage_bytes": np.nan, "status": f"refused: {e}", "_t": np.zeros(0), "_r": np.zeros(0)}
        train_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        P = peer.predict(Xte)
        q = (time.perf_counter() - t0) / len(Xte) * 1e6
        s = summarize(P, Pte)
        t, r = pose_errors(P, Pte)
        return {**self._row(peer.name, family, descriptor, len(Xtr), seeds=1), **s,
                "median_t_min": s["median_t_m"], "median_t_max": s["median_t_m"],
                "median_r_min": s["median_r_deg"], "median_r_max": s["median_r_deg"],
                "storage_bytes": int(peer.storage_bytes()), "train_s": train_s, "query_us": q, "status": "ok",
                "_t": t, "_r": r}

    def peer_specs(self, n_train: int | None = None, descriptor: str | None = None):
        """``(family, peer)`` of every peer at a training size: mean pose (the floor),
        top-1 retrieval fp16, top-3 interpolated retrieval, subsampled retrieval, PCA+PQ compressed retrieval at a few
        code sizes, direct ridge.  PQ sizes shrink to fit tiny scenes (fewer than 256
        frames: fewer centroids; fewer frames or dimensions than the PCA: fewer
        components); the peer's name states what was fitted."""
        from sasse.baselines import CompressedRetrieval, DirectRidge, InterpolatedRetrieval, MeanPose, Retrieval

        n = self.train_subset(n_train).size
        d = self.descriptors(descriptor).dim
        specs = [("floor", MeanPose()), ("retrieval", Retrieval()), ("interpolated retrieval", InterpolatedRetrieval())]
        for m in ((4,) if self.quick else (2, 4, 8)):
            if n // m >= 1:
                specs.append(("subsampled retrieval", Retrieval(subsample=m)))
        for dp, m in (((16, 4),) if self.quick else ((16, 4), (32, 8), (64, 16))):
            pq = _pq_config(n, d, dp, m)
            if pq is not None:
                specs.append(("compressed retrieval", CompressedRetrieval(*pq)))
        specs.append(("direct ridge", DirectRidge()))
        return specs

    def peer_rows(self, descriptor: str | None = None, n_train: int | None = None) -> list:
        """Rows of every peer (:meth:`peer_specs`), computed once per (descriptor, n_train)."""
        key = (descriptor or self.descriptor, self.train_subset(n_train).size)
        if key not in self._peers:
            self._peers[key] = [self.evaluate_peer(p, family=f, descriptor=descriptor, n_train=n_train)
                                for f, p in self.peer_specs(n_train, descriptor)]
        return [dict(r) for r in self._peers[key]]

    def default_sasse(self, descriptor: str | None = None, n_train: int | None = None, **override) -> dict:
        """:data:`DEFAULT_SASSE` (k lowered until every part is large enough)."""
        p = {**DEFAULT_SASSE, **override}
        while True:
            row = self.evaluate_sasse(descriptor=descriptor, n_train=n_train, **p)
            if p["n_clusters"] == 1 or not isinstance(row.get("_error"), PartTooSmallError):
                return row
            p["n_clusters"] = max(1, p["n_clusters"] // 2)


def sasse_label(p: dict) -> str:
    s = preset_label(p)
    if p.get("cluster_on", "descriptors") != "descriptors":
        s += f" ({p['cluster_on']})"
    return s


def _pq_config(n, d, dp, m):
    """(n_components, n_subquantizers, nbits) for a PCA+PQ peer on n frames of dim d."""
    nbits = min(8, int(np.floor(np.log2(max(n, 2)))))
    dp = min(dp, n, d)
    m = min(m, dp)
    dp -= dp % m
    if dp < 1 or nbits < 1:
        return None
    return dp, m, nbits


def _nan_summary():
    keys = ["median_t_m", "median_r_deg", "mean_t_m", "mean_r_deg", "within_0.05m_5deg", "within_0.25m_2deg",
            "within_0.5m_5deg", "within_5m_10deg", "median_t_min", "median_t_max", "median_r_min",
            "median_r_max", "train_s", "query_us"]
    return {k: float("nan") for k in keys}
