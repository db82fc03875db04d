"""Feature extraction into a descriptor store, as a Dask map over image shards; resumable.

Images are cut into shards of ``shard_size`` in input order.  A shard is named by the
SHA-256 of its images' cache keys (:func:`sasse.features.extract.cache_key`: absolute
path, mtime, size and the descriptor's parameters, fitted codebook included), and is
done when its ``.keys.json`` exists and holds those keys: it is written last, after the
descriptor and pose arrays, each by an atomic rename.  A run that crashed or was
interrupted (Ctrl-C) is resumed by calling it again: finished shards are not recomputed;
the manifest lists the shards in image order once all are done.  Progress: the terminal
bar of :mod:`sasse.progress` (one tick per image) and, with a client, the Dask
dashboard (``client.dashboard_link``).
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from sasse.features.extract import cache_key
from sasse.features.local import ImageReadError
from sasse.progress import ProgressBar
from sasse.scale.store import DescriptorStore, save_json, write_shard

__all__ = ["extract_to_store", "store_from_dataset"]


def _shard_name(keys):
    return "img-" + hashlib.sha256(json.dumps(keys).encode()).hexdigest()[:24]


def _done(root: Path, name, keys):
    try:
        return json.loads((root / f"{name}.keys.json").read_text()) == keys
    except (OSError, ValueError):
        return False


def _extract_shard(fn, images, poses, root, name, keys):
    """Worker task: describe the images, write the shard, its keys last; returns rows."""
    import cv2

    cv2.setNumThreads(1)
    X = np.stack([np.asarray(fn.compute(im), dtype=np.float32) for im in images])
    write_shard(root, name, X, poses)
    save_json(Path(root) / f"{name}.keys.json", keys)
    return len(images)


def extract_to_store(images, poses, fn, root, *, client=None, shard_size=32, progress=True,
                     log=None, dataset=None) -> DescriptorStore:
    """Describe image files with a fitted ``fn`` (``.compute(path) -> (d,)``, ``.params()``,
    ``.dim``) into the store at ``root``, resuming a previous run; returns the store.
    ``dataset``: the scene's name, recorded in the manifest (``sasse update`` checks it).

    An unreadable image raises :class:`sasse.features.ImageReadError` naming it (the
    finished shards stay)."""
    images = [os.fspath(im) for im in images]
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(images), 7):
        raise ValueError(f"poses must have shape ({len(images)}, 7), got {poses.shape}")
    if isinstance(shard_size, bool) or not isinstance(shard_size, (int, np.integer)) or shard_size < 1:
        raise ValueError(f"shard_size must be an integer >= 1, got {shard_size!r}")
    params = fn.params()
    st = DescriptorStore.create(root, int(fn.dim), params=params, exist_ok=True, dataset=dataset)
    if st.params != json.loads(json.dumps(params)):
        from sasse.scale.store import StoreError

        raise StoreError(st.root / "manifest.json", "the store was made with other descriptor parameters")
    shards = []
    for s in range(0, len(images), shard_size):
        ims = images[s:s + shard_size]
        keys = [cache_key(im, params) for im in ims]
        missing = [im for im, key in zip(ims, keys) if key is None]
        if missing:
            raise ImageReadError(missing[0], "cannot stat the file")
        shards.append((_shard_name(keys), ims, poses[s:s + shard_size], keys))
    todo = [sh for sh in shards if not _done(st.root, sh[0], sh[3])]
    if log is not None:
        log(f"extraction: {len(shards) - len(todo)} of {len(shards)} shards done, {len(todo)} to compute"
            + (f"; dashboard {client.dashboard_link}" if client is not None else ""))
    bar = ProgressBar(len(images), desc="descriptors", enabled=progress)
    bar.update(sum(len(sh[1]) for sh in shards) - sum(len(sh[1]) for sh in todo))
    root = os.fspath(st.root)
    try:
        if client is None:
            for name, ims, P, keys in todo:
                bar.update(_extract_shard(fn, ims, P, root, name, keys))
        else:
            from sasse.scale import require_dask
            from sasse.scale.workflow import completed, result, scatter

            require_dask()
            fut_fn = scatter(client, fn)
            futs = [client.submit(_extract_shard, fut_fn, ims, P, root, name, keys, pure=False)
                    for name, ims, P, keys in todo]
            try:
                for f in completed(client, futs):
                    bar.update(result(client, f))
            except BaseException:
                client.cancel(futs)
                raise
    finally:
        bar.close()
    st.set_shards([(name, len(ims)) for name, ims, _, _ in shards])
    return st


def store_from_dataset(path, localizer, *, store_dir, client=None, split="train",
                       progress=False, log=None) -> DescriptorStore:
    """The ``split`` frames of a dataset folder, described with a loaded localizer's own
    descriptor, in the store at ``store_dir`` (resumed if it exists)."""
    from sasse.datasets import load_dataset

    localizer._need_descriptor()
    ds = load_dataset(path).split(split)
    return extract_to_store(ds.image_paths, ds.poses, localizer.descriptor, store_dir, client=client,
                            progress=progress, log=log, dataset=ds.name)
