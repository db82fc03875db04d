"""Batch extraction over many images: progress bar, processes, on-disk cache, errors.

``extract(images, fn)`` calls ``fn.compute(image)`` for every image, where ``fn`` is a
:class:`LocalFeatures` (per-image ``(n_i, D)`` arrays) or a fitted
:class:`ImageDescriptor` (one ``(d,)`` vector per image).

Cache: one ``.npz`` per image in ``cache_dir``, named by the SHA-256 of the key
``(absolute path, st_mtime_ns, st_size, fn.params())``; the key is stored in the file
and checked on reading.  Workers return, and the cache stores, ``fn.compute_compact``
output where ``fn`` has one (ORB bits packed: 32 bytes a keypoint, not 1 KB).  Touching or rewriting an image, or changing any descriptor
parameter (or the fitted codebook / GMM), changes the key: a miss.  Array images are
not cached (they have no path).  Results of the process pool are identical to the
serial ones (the same code on the same bytes, in input order).

Errors: an unreadable or corrupt image raises :class:`ImageReadError` naming the file
(``on_error="raise"``); with ``on_error="skip"`` it is left out and listed in
``Extraction.skipped`` (and logged at WARNING on the ``sasse.features`` logger).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sasse._pool import process_pool
from sasse.features.local import ImageReadError
from sasse.progress import ProgressBar

__all__ = ["extract", "Extraction", "ProgressBar"]

log = logging.getLogger("sasse.features")
ON_ERROR = ("raise", "skip")


@dataclass
class Extraction:
    """``descriptors[j]`` belongs to ``images[indices[j]]``; skipped images are
    ``(index, path, reason)``."""

    descriptors: list
    indices: np.ndarray
    skipped: list = field(default_factory=list)
    cache_hits: int = 0
    cache_misses: int = 0

    def stacked(self) -> np.ndarray:
        """Descriptors as one ``(n, d)`` array (for global descriptors)."""
        return np.stack(self.descriptors) if self.descriptors else np.zeros((0, 0), np.float32)


def _is_path(x):
    return isinstance(x, (str, bytes, Path, os.PathLike))


def cache_key(image, params: dict) -> str | None:
    """Key of a path image (None for arrays): path, mtime_ns, size, descriptor params."""
    if not _is_path(image):
        return None
    p = os.path.abspath(os.fsdecode(os.fspath(image)))
    try:
        st = os.stat(p)
    except OSError:
        return None                                  # unreadable: computed (and fails) below
    return json.dumps({"path": p, "mtime_ns": st.st_mtime_ns, "size": st.st_size, "params": params},
                      sort_keys=True)


def _cache_file(cache_dir: Path, key: str) -> Path:
    return cache_dir / (hashlib.sha256(key.encode()).hexdigest() + ".npz")


def _cache_read(cache_dir, key):
    f = _cache_file(cache_dir, key)
    try:
        with np.load(f, allow_pickle=False) as z:
            if str(z["key"]) == key:
                return z["desc"]
    except (OSError, KeyError, ValueError):
        pass                                         # absent or damaged entry: a miss
    return None


def _cache_write(cache_dir, key, desc):
    f = _cache_file(cache_dir, key)
    tmp = f.with_name(f".{f.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, desc=desc, key=np.array(key))
    os.replace(tmp, f)


def _compute_chunk(fn, images):
    """Worker: [(True, compact desc) | (False, reason)] for a chunk of images."""
    compute = getattr(fn, "compute_compact", fn.compute)
    out = []
    for im in images:
        try:
            out.append((True, compute(im)))
        except ImageReadError as e:
            out.append((False, e.reason))
    return out


def _worker_init():
    import cv2

    cv2.setNumThreads(1)        # processes are the parallelism; no oversubscription


def extract(images, fn, *, n_jobs: int = 1, cache_dir=None, progress: bool = True,
            on_error: str = "raise", chunk_size: int = 16, mp_context: str = "spawn",
            progress_desc: str = "extract") -> Extraction:
    """``fn.compute`` over ``images`` (paths or arrays); see the module docstring.

    n_jobs : processes (1: in this process).  cache_dir : folder of the .npz cache, or
    None.  progress : draw a progress bar (:class:`sasse.progress.ProgressBar`: only
    when stderr is a terminal).  on_error : "raise" or "skip".
    """
    if on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, (int, np.integer)) or n_jobs < 1:
        raise ValueError(f"n_jobs must be an integer >= 1, got {n_jobs!r}")
    images = list(images)
    params = fn.params()
    cdir = None
    if cache_dir is not None:
        cdir = Path(cache_dir)
        cdir.mkdir(parents=True, exist_ok=True)
    results = [None] * len(images)
    keys = [cache_key(im, params) if cdir is not None else None for im in images]
    bar = ProgressBar(len(images), desc=progress_desc, enabled=progress)
    hits = 0
    todo = []
    for i, k in enumerate(keys):
        d = _cache_read(cdir, k) if k is not None else None
        if d is not None:
            results[i] = (True, d)
            hits += 1
            bar.update()
        else:
            todo.append(i)

    def handle(idx, res):
        for i, r in zip(idx, res):
            if not r[0] and on_error == "raise":
                raise ImageReadError(os.fspath(images[i]) if _is_path(images[i]) else f"<image {i}>", r[1])
            results[i] = r
            if r[0] and keys[i] is not None:
                _cache_write(cdir, keys[i], r[1])
        bar.update(len(idx))

    chunks = [todo[s:s + chunk_size] for s in range(0, len(todo), chunk_size)]
    try:
        if n_jobs == 1 or len(chunks) <= 1:
            for c in chunks:
                handle(c, _compute_chunk(fn, [images[i] for i in c]))
        else:
            with process_pool(min(n_jobs, len(chunks)), _worker_init, mp_context) as pool:
                futs = [pool.submit(_compute_chunk, fn, [images[i] for i in c]) for c in chunks]
                try:
                    for c, f in zip(chunks, futs):
                        handle(c, f.result())
                except BaseException:
                    for f in futs:
                        f.cancel()
                    raise
    finally:
        bar.close()
    expand = getattr(fn, "expand", lambda a: a)
    descs, idx, skipped = [], [], []
    for i, r in enumerate(results):
        if r[0]:
            descs.append(expand(r[1]))
            idx.append(i)
        else:
            name = os.fspath(images[i]) if _is_path(images[i]) else f"<image {i}>"
            skipped.append((i, name, r[1]))
            log.warning("skipped %s: %s", name, r[1])
    return Extraction(descs, np.asarray(idx, dtype=np.intp), skipped, hits, len(todo))
