"""The chunked on-disk descriptor store: npy shards and a JSON manifest.

Layout of a store folder::

    manifest.json        {"format": "sasse-descriptor-store", "version": 1, "dim": d,
                          "params": descriptor parameters or null,
                          "dataset": the scene's name or null (absent in older stores),
                          "shards": [{"name": ..., "rows": n_i}, ...]}   (row order)
    <name>.x.npy         (n_i, d) float32 descriptors
    <name>.poses.npy     (n_i, 7) float64 poses [qw qx qy qz tx ty tz] (training stores)
    <name>.keys.json     the cache keys of the shard's images (extraction stores only)

Every file is written to a temporary name and renamed, the manifest last, so a crash
leaves either the old or the new store, never a torn one.  Shards are read by whoever
computes on them (a Dask worker on a shared filesystem, or this process): only their
paths travel.
"""
from __future__ import annotations

import json
import os
import uuid
from pathlib import Path

import numpy as np

__all__ = ["DescriptorStore", "StoreError", "FORMAT"]

FORMAT = "sasse-descriptor-store"
VERSION = 1


class StoreError(ValueError):
    """A descriptor store that is missing, damaged or inconsistent; names the file."""

    def __init__(self, path, what):
        self.path, self.what = os.fspath(path), what
        super().__init__(f"{self.path}: {what}")


def atomic_save(path: Path, write):
    """``write(tmp_path)`` then rename over ``path``; a failure leaves ``path`` untouched."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save_npy(path, a):
    def w(tmp):
        with open(tmp, "wb") as f:
            np.save(f, a, allow_pickle=False)
    atomic_save(path, w)


def save_json(path, obj):
    def w(tmp):
        Path(tmp).write_text(json.dumps(obj, sort_keys=True))
    atomic_save(path, w)


class DescriptorStore:
    """Read access to a store folder (``DescriptorStore(root)``) and appends to it.

    ``len(store)`` rows of ``store.dim`` descriptors in ``store.shards`` (name, rows).
    """

    def __init__(self, root):
        self.root = Path(os.fspath(root))
        mf = self.root / "manifest.json"
        try:
            m = json.loads(mf.read_text())
        except FileNotFoundError:
            raise StoreError(mf, "no descriptor store here (manifest.json missing)") from None
        except (OSError, ValueError) as e:
            raise StoreError(mf, f"unreadable manifest: {e}") from None
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            raise StoreError(mf, f"not a descriptor store manifest (format must be {FORMAT!r})")
        if m.get("version") != VERSION:
            raise StoreError(mf, f"store version must be {VERSION}, found {m.get('version')!r}")
        d = m.get("dim")
        if isinstance(d, bool) or not isinstance(d, int) or d < 1:
            raise StoreError(mf, f"dim must be a positive integer, found {d!r}")
        shards = m.get("shards")
        if not isinstance(shards, list) or not all(
                isinstance(s, dict) and isinstance(s.get("name"), str) and isinstance(s.get("rows"), int)
                and s["rows"] >= 0 and "/" not in s["name"] for s in shards):
            raise StoreError(mf, "shards must be a list of {name, rows}")
        self.dim = d
        self.params = m.get("params")
        #: Name of the scene the frames come from (``Dataset.name``), or None if unknown.
        self.dataset = m.get("dataset") if isinstance(m.get("dataset"), str) else None
        self.shards = [(s["name"], s["rows"]) for s in shards]
        self.has_poses = bool(m.get("poses", True))

    @classmethod
    def create(cls, root, dim: int, params=None, poses: bool = True, exist_ok: bool = False,
               dataset: str | None = None) -> "DescriptorStore":
        """A new, empty store (an existing store is refused unless ``exist_ok``, which
        opens it; its dim must match).  ``dataset``: the scene's name, kept in the
        manifest (an opened store takes the new name at its next manifest write)."""
        root = Path(os.fspath(root))
        if (root / "manifest.json").exists():
            if not exist_ok:
                raise StoreError(root, "a descriptor store exists here; open it or choose another folder")
            st = cls(root)
            if st.dim != dim:
                raise StoreError(root / "manifest.json", f"dim must be {dim}, found {st.dim}")
            st.dataset = dataset if dataset is not None else st.dataset
            return st
        root.mkdir(parents=True, exist_ok=True)
        save_json(root / "manifest.json", {"format": FORMAT, "version": VERSION, "dim": int(dim),
                                           "params": params, "poses": bool(poses), "dataset": dataset, "shards": []})
        return cls(root)

    def __len__(self):
        return sum(r for _, r in self.shards)

    def paths(self, name):
        return self.root / f"{name}.x.npy", self.root / f"{name}.poses.npy"

    def _write_manifest(self):
        save_json(self.root / "manifest.json", {
            "format": FORMAT, "version": VERSION, "dim": self.dim, "params": self.params,
            "poses": self.has_poses, "dataset": self.dataset,
            "shards": [{"name": n, "rows": r} for n, r in self.shards]})

    def append(self, X, poses=None, name: str | None = None) -> str:
        """Add one shard of rows ``X (n, d)`` (stored float32) and ``poses (n, 7)``."""
        X = np.asarray(X)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise ValueError(f"X must have shape (n, {self.dim}), got {X.shape}")
        if self.has_poses:
            if poses is None or np.shape(poses) != (X.shape[0], 7):
                raise ValueError(f"poses must have shape ({X.shape[0]}, 7), got {np.shape(poses)}")
        name = name or f"shard-{len(self.shards):06d}"
        if any(n == name for n, _ in self.shards):
            raise StoreError(self.root, f"shard {name!r} exists")
        write_shard(self.root, name, X, poses if self.has_poses else None)
        self.shards.append((name, int(X.shape[0])))
        self._write_manifest()
        return name

    def set_shards(self, shards):
        """Replace the shard list (name, rows) in the manifest (extraction's last step)."""
        self.shards = [(n, int(r)) for n, r in shards]
        self._write_manifest()

    def read(self, name):
        """``(X float32 (n, d), poses float64 (n, 7) or None)`` of one shard."""
        return read_shard(self.root, name, self.dim, dict(self.shards)[name], self.has_poses)

    def poses(self) -> np.ndarray:
        """All poses ``(n, 7)`` in row order (small: 56 bytes a row)."""
        if not self.has_poses:
            raise StoreError(self.root, "this store holds no poses (an extraction store without them)")
        out = [read_shard(self.root, n, self.dim, r, True, x=False)[1] for n, r in self.shards]
        return np.concatenate(out) if out else np.zeros((0, 7))

    def descriptors(self) -> np.ndarray:
        """All descriptors ``(n, d)`` float32, in memory (for data that fits)."""
        out = [self.read(n)[0] for n, _ in self.shards]
        return np.concatenate(out) if out else np.zeros((0, self.dim), np.float32)


def write_shard(root, name, X, poses=None):
    root = Path(root)
    save_npy(root / f"{name}.x.npy", np.ascontiguousarray(X, dtype=np.float32))
    if poses is not None:
        save_npy(root / f"{name}.poses.npy", np.ascontiguousarray(poses, dtype=np.float64))


def read_shard(root, name, dim, rows, with_poses, x=True, mmap=False):
    """Load and check one shard's arrays (a damaged or resized file is a StoreError);
    ``mmap``: the descriptors as a read-only memory map (only the rows used are read)."""
    root = Path(root)

    def load(path, shape, dtype):
        try:
            a = np.load(path, allow_pickle=False, mmap_mode="r" if mmap and dtype == np.float32 else None)
        except FileNotFoundError:
            raise StoreError(path, "shard file missing") from None
        except (OSError, ValueError, EOFError) as e:
            raise StoreError(path, f"unreadable shard: {e}") from None
        if a.shape != shape or a.dtype != dtype:
            raise StoreError(path, f"expected {dtype} {shape}, found {a.dtype} {a.shape}")
        return a

    X = load(root / f"{name}.x.npy", (rows, dim), np.float32) if x else None
    P = load(root / f"{name}.poses.npy", (rows, 7), np.float64) if with_poses else None
    return X, P
