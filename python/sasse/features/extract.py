"""Batch extraction over many images: progress bar, processes, on-disk cache, errors.

``extract(images, fn)`` calls ``fn.compute(image)`` for every image, where ``fn`` is a
:class:`LocalFeatures` (per-image ``(n_i, D)`` arrays) or a fitted
:class:`ImageDescriptor` (one ``(d,)`` vector per image).

Cache: one ``.npz`` per image in ``cache_dir``, named by the SHA-256 of the key
``(absolute path, st_size, st_mtime_ns, st_ctime_ns, st_ino, st_dev, fn.params())``;
the key is stored in the file and checked on reading.  Workers return, and the cache
stores, ``fn.compute_compact`` output where ``fn`` has one (binary descriptors packed: 32
bytes an ORB keypoint, not 1 KB).  Touching or rewriting an image, or changing any descriptor
parameter (or the fitted codebook / GMM), changes the key: a miss.

Why the inode and ctime rather than a content hash: a rewrite that restores the mtime
(``cp -p``, ``rsync -t``, ``touch -r``) cannot restore the ctime, which the kernel sets
on every write, and a replaced file gets a new inode; so no rewrite through the file
system keeps the key, at the cost of one ``stat`` per image.  Hashing the content would
also catch a restored ctime (only possible by changing the clock, or a raw disk write)
but reads every image in full on every run, about as long as decoding it.  The
trade-off: ``chmod``, ``chown``, a hard link or a move within the file system also set
the ctime or change the path, and make a (harmless) miss; a copied dataset misses once.

A cache entry is a *miss*, logged at WARNING on the ``sasse.features`` logger and then
recomputed and rewritten, when it cannot be read (truncated, not a zip, a bad member),
holds another key, or holds an array of the wrong dtype, shape or with non-finite
values.  Entries are written to a temp file and renamed (atomic); a temp file is
removed on any exception, Ctrl-C included, and those left by a killed process are
removed by the next extraction into the folder.  Array images are not cached (they
have no path).  Results of the process pool are identical to the serial ones (the
same code on the same bytes, in input order).

Errors: an unreadable or corrupt image raises :class:`ImageReadError` naming the file
(``on_error="raise"``); with ``on_error="skip"`` it is left out and listed in
``Extraction.skipped`` (and logged at WARNING on the ``sasse.features`` logger).
"""
from __future__ import annotations

import contextlib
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
    """Key of a path image (None for arrays): path, size, mtime, ctime, inode, device,
    descriptor params (module docstring)."""
    if not _is_path(image):
        return None
    p = os.path.abspath(os.fsdecode(os.fspath(image)))
    try:
        st = os.stat(p)
    except OSError:
        return None                                  # unreadable: computed (and fails) below
    return json.dumps({"path": p, "size": st.st_size, "mtime_ns": st.st_mtime_ns, "ctime_ns": st.st_ctime_ns,
                       "inode": st.st_ino, "device": st.st_dev, "params": params}, sort_keys=True)


def _cache_file(cache_dir: Path, key: str) -> Path:
    return cache_dir / (hashlib.sha256(key.encode()).hexdigest() + ".npz")


def _layout(fn):
    """``(dtype, trailing shape)`` of what ``fn`` computes for one image and the cache
    stores: local features ``(n, D)`` (ORB packed ``(n, 32)`` uint8), a global
    descriptor ``(d,)`` float32."""
    from sasse.features.local import LocalFeatures

    if getattr(fn, "layout", None) is not None:          # an extractor that declares its own
        return fn.layout
    if isinstance(fn, LocalFeatures):
        from sasse.features.local import PACKED_BYTES

        return (np.dtype(np.uint8), (PACKED_BYTES[fn.kind],)) if fn.binary else (np.dtype(np.float32), (fn.dim,))
    return np.dtype(np.float32), ()


def _entry_problem(a, layout, dim_of_1d=None) -> str | None:
    dtype, tail = layout
    if a.dtype != dtype:
        return f"dtype {a.dtype}, expected {dtype}"
    if tail:
        if a.ndim != 2 or a.shape[1:] != tail:
            return f"shape {a.shape}, expected (n, {tail[0]})"
    elif a.ndim != 1 or (dim_of_1d is not None and a.shape[0] != dim_of_1d):
        return f"shape {a.shape}, expected ({dim_of_1d if dim_of_1d is not None else 'd'},)"
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        return "non-finite values"
    return None


def _cache_read(cache_dir, key, layout=None, dim=None):
    """The cached array, or None (absent, or a damaged / foreign entry: logged miss)."""
    f = _cache_file(cache_dir, key)
    try:
        with open(f, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            if set(z.files) != {"desc", "key"}:
                raise ValueError(f"members {sorted(z.files)}, expected ['desc', 'key']")
            stored = z["key"]
            if stored.dtype.kind != "U" or stored.ndim != 0:
                raise ValueError(f"key of dtype {stored.dtype}")
            if str(stored) != key:
                raise ValueError("the stored key differs (hash collision or a copied entry)")
            a = z["desc"]
    except FileNotFoundError:
        return None
    except Exception as e:                 # zipfile.BadZipFile, EOFError, zlib.error, OSError, ...
        log.warning("feature cache: miss on damaged entry %s (%s: %s); recomputing", f, type(e).__name__, e)
        return None
    problem = None if layout is None else _entry_problem(a, layout, dim)
    if problem is not None:
        log.warning("feature cache: miss on entry %s with %s; recomputing", f, problem)
        return None
    return a


def _cache_write(cache_dir, key, desc):
    from sasse.model_io import TEMP_SUFFIX, removed_on_failure

    f = _cache_file(cache_dir, key)
    tmp = f.with_name(f".{f.stem}.{os.getpid()}-{os.urandom(4).hex()}{TEMP_SUFFIX}")
    with removed_on_failure(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, desc=desc, key=np.array(key))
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


@contextlib.contextmanager
def _workers_ignore_sigint():
    """SIGINT ignored while the pool starts its processes (the disposition is inherited
    across spawn's exec, so a Ctrl-C while a worker still imports prints no traceback);
    the parent's own handler is back as soon as the work is submitted."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _worker_init():
    import signal

    import cv2

    cv2.setNumThreads(1)        # processes are the parallelism; no oversubscription
    # Ctrl-C reaches the whole process group: the parent handles it (one "interrupted",
    # futures cancelled); workers finishing their chunk must not print tracebacks.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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
        from sasse.model_io import clean_stale_temps

        cdir = Path(cache_dir)
        cdir.mkdir(parents=True, exist_ok=True)
        clean_stale_temps(cdir)                      # temp files of killed extractions
    results = [None] * len(images)
    keys = [cache_key(im, params) if cdir is not None else None for im in images]
    bar = ProgressBar(len(images), desc=progress_desc, enabled=progress)
    hits = 0
    todo = []
    layout = _layout(fn)
    dim = None if layout[1] else getattr(fn, "dim", None)
    for i, k in enumerate(keys):
        d = _cache_read(cdir, k, layout, dim) if k is not None else None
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
                with _workers_ignore_sigint():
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
        results[i] = None                  # the compact entry goes as its expansion comes: one copy held
        if r[0]:
            descs.append(expand(r[1]))
            idx.append(i)
        else:
            name = os.fspath(images[i]) if _is_path(images[i]) else f"<image {i}>"
            skipped.append((i, name, r[1]))
            log.warning("skipped %s: %s", name, r[1])
    return Extraction(descs, np.asarray(idx, dtype=np.intp), skipped, hits, len(todo))
