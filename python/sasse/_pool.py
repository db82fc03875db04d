"""The process pool of ``n_jobs > 1`` (feature extraction, rendering), and its one pitfall.

Workers start with ``spawn`` on every platform: ``fork`` is unsafe once OpenCV,
OpenMP or BLAS threads run (and deprecated for multi-threaded processes in Python
3.12), and ``forkserver`` also re-imports the main script.  ``spawn`` imports the
main script again in each worker, so a script that calls ``Localizer.fit(...,
n_jobs=2)`` at module level without an ``if __name__ == "__main__":`` guard would
start pools inside the workers, and Python's own error is a ``BrokenProcessPool``
with a page of tracebacks.  Here a worker that reaches a pool while it is still
importing the main script exits with one line that names the fix, and the parent
raises :class:`ProcessPoolError` with the same advice (and the other causes of a
dead worker) instead of ``BrokenProcessPool``.
"""
from __future__ import annotations

import concurrent.futures
import multiprocessing as mp
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager

__all__ = ["ProcessPoolError", "process_pool", "GUARD_ADVICE"]

GUARD_ADVICE = ('with n_jobs > 1 the worker processes start with "spawn", which imports the main '
                'script again: put the script\'s code under `if __name__ == "__main__":`, '
                "or pass n_jobs=1")


class ProcessPoolError(RuntimeError):
    """A worker process of an ``n_jobs > 1`` pool died before returning its result."""


def _in_bootstrapping_worker() -> bool:
    # spawn sets this on the current process while it imports the parent's main module
    # (multiprocessing.spawn._main); the standard library tests the same flag.
    return bool(getattr(mp.current_process(), "_inheriting", False))


@contextmanager
def process_pool(max_workers: int, initializer=None, mp_context: str = "spawn"):
    """A ``ProcessPoolExecutor``; a dead worker raises :class:`ProcessPoolError`."""
    if _in_bootstrapping_worker():
        raise SystemExit(f"sasse: a worker process is importing the main script and reached "
                         f"code that starts another process pool; {GUARD_ADVICE}")
    try:
        # looked up at call time, so tests can observe the pool (tests/test_render.py)
        with concurrent.futures.ProcessPoolExecutor(max_workers=max_workers, mp_context=mp.get_context(mp_context),
                                                    initializer=initializer) as pool:
            yield pool
    except BrokenProcessPool:
        raise ProcessPoolError(
            f"a worker process died before returning its result. If this runs from a script, "
            f"the usual cause is a missing guard: {GUARD_ADVICE}. Otherwise the worker was "
            f"killed (out of memory?) or crashed.") from None
