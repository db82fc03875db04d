"""Training at scale: out-of-core descriptor stores, Dask, incremental updates.

- :mod:`sasse.scale.store`: the chunked on-disk descriptor store (npy shards + manifest);
- :mod:`sasse.scale.extract`: feature extraction as a Dask map over image shards,
  resumable;
- :mod:`sasse.scale.fit`: :func:`fit_store`, the fit from a store by the estimator's
  own stages (the in-memory partition rule and router), statistics as a Dask tree
  reduction;
- :mod:`sasse.scale.memory`: the memory a fit needs, checked before it runs;
- :mod:`sasse.scale.incremental`: training statistics in the model file, ``update``,
  ``strip``.

Dask is an optional dependency (``pip install 'sasse[dask]'``); only the paths given a
scheduler need it.  Everything else runs in-process without it.
"""
from __future__ import annotations

__all__ = ["require_dask", "MissingExtraError"]


class MissingExtraError(ImportError):
    """An optional dependency of sasse is not installed; the message names the extra."""


def require_dask():
    """``(dask, distributed)``, or :class:`MissingExtraError` naming the ``sasse[dask]`` extra."""
    try:
        import dask
        import dask.bag  # noqa: F401
        import distributed
    except ImportError as e:
        raise MissingExtraError(
            f"this needs Dask ({e.name or e} is not installed): pip install 'sasse[dask]' "
            f"(dask[distributed]), or run in-process (--scheduler none / client=None)") from e
    return dask, distributed
