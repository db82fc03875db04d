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

Ctrl-C: a terminal sends SIGINT to the whole process group, and a worker that got it
would print its own traceback.  Every process is started with SIGINT *blocked*
(:func:`sigint_blocked` around each ``submit``, which is where the executor spawns): the
mask is inherited across ``spawn``'s exec, so a worker never receives it, while the
parent's SIGINT stays pending during the spawn and is delivered right after it (nothing
is lost, unlike ignoring it).  The parent then prints its one ``interrupted`` line and
ends the workers at once (:func:`_end_workers`) rather than after their current tasks.
The Dask ``LocalCluster`` of ``--scheduler local`` starts its worker processes the same
way (sasse.scale.workflow).
"""
from __future__ import annotations

import concurrent.futures
import multiprocessing as mp
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager

__all__ = ["ProcessPoolError", "process_pool", "sigint_blocked", "GUARD_ADVICE"]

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
def sigint_blocked():
    """SIGINT blocked in this thread for the block: processes and threads started inside
    inherit the mask (so never receive it); a SIGINT that arrives meanwhile is delivered
    when the block ends.  A no-op where ``pthread_sigmask`` does not exist (Windows)."""
    import signal

    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    from multiprocessing import resource_tracker

    # The resource tracker, started by the first spawn, unblocks SIGINT in the thread that
    # starts it (multiprocessing.resource_tracker.ensure_running): start it first.
    resource_tracker.ensure_running()
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class _Pool:
    """The executor, with every ``submit`` (where it spawns its processes) under
    :func:`sigint_blocked`; everything else is the executor's."""

    def __init__(self, executor):
        self._executor = executor

    def submit(self, fn, /, *args, **kwargs):
        with sigint_blocked():
            return self._executor.submit(fn, *args, **kwargs)

    def map(self, fn, *iterables, timeout=None, chunksize=1):
        return concurrent.futures.Executor.map(self, fn, *iterables, timeout=timeout, chunksize=chunksize)

    def __getattr__(self, name):
        return getattr(self._executor, name)


def _end_workers(pool) -> None:
    """On Ctrl-C: the workers never see it (SIGINT blocked), so instead of waiting for
    their current tasks (seconds: a chunk of frames) they are terminated (SIGTERM, which
    they do not catch: a silent end) and the queued tasks cancelled.  ``_processes`` is
    the executor's own table of its processes (CPython 3.8+)."""
    import threading

    # Python < 3.12: the executor's thread, seeing its workers gone, sets an exception on
    # futures the caller has cancelled, and dies of InvalidStateError with a traceback.
    hook = threading.excepthook

    def quiet(args):
        if not isinstance(args.exc_value, concurrent.futures.InvalidStateError):
            hook(args)

    threading.excepthook = quiet
    procs = list((getattr(pool, "_processes", None) or {}).values())    # shutdown forgets them
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        try:
            proc.terminate()
        except (OSError, ValueError, AttributeError):
            pass                         # already gone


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
            try:
                yield _Pool(pool)
            except KeyboardInterrupt:
                _end_workers(pool)
                raise
    except BrokenProcessPool:
        raise ProcessPoolError(
            f"a worker process died before returning its result. If this runs from a script, "
            f"the usual cause is a missing guard: {GUARD_ADVICE}. Otherwise the worker was "
            f"killed (out of memory?) or crashed.") from None
