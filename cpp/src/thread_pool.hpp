#pragma once
// Private: the persistent worker pool of Model::predict_batch and the CPU count it is
// sized by.
#include <functional>

namespace sasse::detail {

/// CPUs this process may run on: the scheduler affinity mask (sched_getaffinity on
/// Linux), capped by a cgroup CPU quota where one is readable (cgroup v2 cpu.max of the
/// process's cgroup and its ancestors, v1 cpu.cfs_quota_us / cpu.cfs_period_us;
/// ceil(quota / period)); std::thread::hardware_concurrency() elsewhere.  At least 1.
/// Read once per process.
int usable_cpus() noexcept;

/// Runs fn(t) for every t in [0, tasks) on at most `threads` threads: the caller and
/// up to threads - 1 workers of one process-wide pool of usable_cpus() - 1 threads,
/// started at the first call that needs them and kept (no thread start per call).
/// Tasks are handed out in order from a shared counter.  If the pool is busy with
/// another caller's job (concurrent predict_batch calls) or the process was forked
/// after it started, the caller runs every task itself.  The first exception thrown by
/// fn is rethrown here after all tasks have stopped.
void parallel_for(int tasks, int threads, const std::function<void(int)>& fn);

/// Rows per thread below which Model::predict_batch adds no thread; starts at
/// Model::kMinRowsPerThread.  Changed only by benchmarks (_core._set_min_rows_per_thread)
/// that measure the threshold.
int min_rows_per_thread() noexcept;
/// Sets it (>= 1); returns the previous value.
int set_min_rows_per_thread(int rows) noexcept;

/// Worker threads of the pool (usable_cpus() - 1, fewer if a thread could not start).
int pool_workers();

}  // namespace sasse::detail
