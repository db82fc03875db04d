"""Memory of a fit, predicted before anything is allocated, and checked against the machine.

The fit's memory is dominated by the per-part statistics (:class:`sasse.stats.PartStats`):
``S = 8 (d^2 + d L + L^2 + d + L)`` bytes a part, float64.  With chunks of ``c`` rows
(float32 read, float64 copy, centred copy; labels int8 / float64 / centred):

- a chunk task holds its k parts' statistics, one more being merged and the chunk:
  ``(k + 1) S + c (20 d + 24 L)``;
- a merge task of the tree reduction holds ``split_every`` inputs and the output:
  ``(split_every + 1) k S``;
- a worker runs ``nthreads`` tasks at once, plus its own baseline (:data:`WORKER_BASELINE`);
- the client gathers the k parts' statistics and solves each: ``k S + 2 d^2 8``
  (``Sxx + alpha I`` and its Cholesky factor), plus labels and poses, 64 bytes a row,
  plus the partition's rows it holds itself (k-means and the LinearSVC router: 28 bytes
  a value).

The in-memory :meth:`sasse.SASSE.fit` holds one part's statistics at a time (the
descriptors are already resident): ``2 S + c (20 d + 24 L) + 2 d^2 8``.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["InsufficientMemoryError", "MemoryPlan", "predict_memory", "available_memory",
           "check_fit_memory", "WORKER_BASELINE"]

#: Bytes of a worker process before any task: Python, numpy, scikit-learn, Dask (measured
#: about 180 MB resident for a LocalCluster worker here; rounded up).
WORKER_BASELINE = 256 * 2**20


def _gib(b) -> str:
    return f"{b / 2**30:,.2f} GiB"


class InsufficientMemoryError(MemoryError):
    """A fit that cannot fit in memory, raised before allocating.

    Fields: ``where`` ("client", "worker tcp://..." or "this process"), ``needed`` and
    ``available`` bytes, ``d``, ``k``, ``L`` and ``d_max`` (the largest descriptor
    length that would fit, 0 if none).
    """

    def __init__(self, where, needed, available, d, k, L, d_max):
        self.where, self.needed, self.available = where, int(needed), int(available)
        self.d, self.k, self.L, self.d_max = d, k, L, d_max
        per_part = 8 * d * d
        hint = (f"reduce d to at most {d_max:,} (e.g. PCA: sklearn.decomposition.IncrementalPCA on a sample)"
                if d_max > 0 else "reduce d (PCA)")
        super().__init__(
            f"the fit needs {_gib(needed)} on {where} but {_gib(available)} is available: "
            f"k = {k} parts of d = {d:,} descriptors (X^T X alone is {_gib(per_part)} a part, float64), "
            f"L = {L} labels; {hint}, fewer parts, a smaller chunk size, or more memory")


@dataclass(frozen=True)
class MemoryPlan:
    """Predicted peak bytes: of one task, of one worker (``nthreads`` tasks), of the client."""

    stats_bytes: int
    task_bytes: int
    worker_bytes: int
    client_bytes: int


def stats_bytes(d: int, L: int) -> int:
    return 8 * (d * d + d * L + L * L + d + L)


def predict_memory(d: int, k: int, L: int, chunk_rows: int, *, n: int = 0, split_every: int = 4,
                   nthreads: int = 1, client_rows: int = 0) -> MemoryPlan:
    """Peak bytes of the out-of-core fit (see the module docstring for the terms);
    ``client_rows`` descriptors held by the client (the partition's rows, which k-means
    and the LinearSVC router train on), counted at 28 bytes a value (float32, the
    router's float64 copy and liblinear's 16-byte feature nodes)."""
    S = stats_bytes(d, L)
    chunk = chunk_rows * (20 * d + 24 * L)
    task = max((k + 1) * S + chunk, (split_every + 1) * k * S)
    return MemoryPlan(S, task, WORKER_BASELINE + nthreads * task,
                      k * S + 16 * d * d + 64 * n + 28 * d * client_rows)


def _in_memory_bytes(d, k, L, chunk_rows):
    return 2 * stats_bytes(d, L) + chunk_rows * (20 * d + 24 * L) + 16 * d * d


def available_memory() -> int | None:
    """Bytes this process may still allocate: MemAvailable, capped by a cgroup limit;
    None when neither can be read (then nothing is refused)."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        try:
            import psutil

            avail = int(psutil.virtual_memory().available)
        except ImportError:
            return None
    try:
        with open("/sys/fs/cgroup/memory.max") as f:
            lim = f.read().strip()
        with open("/sys/fs/cgroup/memory.current") as f:
            cur = int(f.read().strip())
        if lim != "max":
            avail = min(avail, int(lim) - cur) if avail is not None else int(lim) - cur
    except (OSError, ValueError):
        pass
    return avail


def _d_max(fits, d):
    """Largest d' <= d with fits(d') (monotone), 0 if none."""
    lo, hi = 0, d
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if fits(mid):
            lo = mid
        else:
            hi = mid - 1
    return lo


def _worker_budgets(client):
    """{address: (bytes free for tasks, nthreads)} of the client's workers: the
    memory limit minus what the worker holds now, capped by what its host has free."""
    info = client.scheduler_info(n_workers=-1)["workers"] if _takes_n_workers(client) else \
        client.scheduler_info()["workers"]
    host_free = client.run(available_memory)
    out = {}
    for addr, w in info.items():
        free = host_free.get(addr)
        limit = w.get("memory_limit") or 0
        if limit:
            used = int(w.get("metrics", {}).get("memory", 0))
            budget = limit - used + WORKER_BASELINE   # the baseline is already in `used`
            free = budget if free is None else min(free, budget)
        out[addr] = (free, int(w.get("nthreads", 1)))
    return out


def _takes_n_workers(client):
    import inspect

    return "n_workers" in inspect.signature(client.scheduler_info).parameters


def check_fit_memory(*, d: int, k: int, L: int, chunk_rows: int, client=None, n: int = 0,
                     split_every: int = 4, resident_bytes: int | None = None, client_rows: int = 0) -> MemoryPlan:
    """Raise :class:`InsufficientMemoryError` if the fit cannot fit; returns the plan.

    client None with ``resident_bytes`` given: the in-memory fit in this process
    (descriptors already resident).  client None without it: the out-of-core fit in
    this process (tasks and client in one).  A ``dask.distributed.Client``: every
    worker's free memory and this process's are checked.
    """
    plan = predict_memory(d, k, L, chunk_rows, n=n, split_every=split_every, client_rows=client_rows)
    here = available_memory()
    if client is None:
        if resident_bytes is not None:
            need = _in_memory_bytes(d, k, L, chunk_rows)

            def fits(dd):
                return _in_memory_bytes(dd, k, L, chunk_rows) <= here
        else:
            need = plan.task_bytes + plan.client_bytes

            def fits(dd):
                p = predict_memory(dd, k, L, chunk_rows, n=n, split_every=split_every, client_rows=client_rows)
                return p.task_bytes + p.client_bytes <= here
        if here is not None and need > here:
            raise InsufficientMemoryError("this process", need, here, d, k, L, _d_max(fits, d))
        return plan
    if here is not None and plan.client_bytes > here:
        raise InsufficientMemoryError(
            "the client", plan.client_bytes, here, d, k, L,
            _d_max(lambda dd: predict_memory(dd, k, L, chunk_rows, n=n,
                                             client_rows=client_rows).client_bytes <= here, d))
    for addr, (free, nthreads) in _worker_budgets(client).items():
        need = nthreads * plan.task_bytes
        if free is not None and need > free:
            raise InsufficientMemoryError(
                f"worker {addr} ({nthreads} threads)", need, free, d, k, L,
                _d_max(lambda dd: nthreads * predict_memory(dd, k, L, chunk_rows,
                                                            split_every=split_every).task_bytes <= free, d))
    return plan
