#include "thread_pool.hpp"

#include "sasse/model.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <cstdint>
#include <cstdlib>
#include <exception>
#include <fstream>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#if defined(__linux__)
#include <sched.h>
#endif
#if defined(_WIN32)
#include <process.h>
#define SASSE_GETPID _getpid
#else
#include <unistd.h>
#define SASSE_GETPID getpid
#endif

namespace sasse::detail {
namespace {

#if defined(__linux__)
int affinity_cpus() {
  for (int ncpu = 1024; ncpu <= (1 << 16); ncpu *= 4) {
    cpu_set_t* set = CPU_ALLOC(ncpu);
    if (!set) return 0;
    const std::size_t size = CPU_ALLOC_SIZE(ncpu);
    CPU_ZERO_S(size, set);
    const int rc = sched_getaffinity(0, size, set);
    const int n = rc == 0 ? CPU_COUNT_S(size, set) : 0;
    CPU_FREE(set);
    if (rc == 0) return n;
  }
  return 0;
}

// ceil(quota / period) of a cgroup v2 "cpu.max" ("max 100000" or "200000 100000"), 0
// when unlimited or unreadable.
int cpu_max_limit(const std::string& file) {
  std::ifstream f(file);
  std::string quota;
  double period = 0;
  if (!(f >> quota >> period) || quota == "max" || !(period > 0)) return 0;
  const double q = std::atof(quota.c_str());
  return q > 0 ? static_cast<int>(std::ceil(q / period)) : 0;
}

int cfs_limit(const std::string& dir) {
  std::ifstream fq(dir + "/cpu.cfs_quota_us"), fp(dir + "/cpu.cfs_period_us");
  double q = 0, p = 0;
  if (!(fq >> q) || !(fp >> p) || q <= 0 || p <= 0) return 0;
  return static_cast<int>(std::ceil(q / p));
}

// The smallest CPU quota over the process's cgroup and its ancestors, 0 for none.
int cgroup_cpus() {
  int best = 0;
  auto take = [&best](int v) {
    if (v > 0 && (best == 0 || v < best)) best = v;
  };
  std::ifstream f("/proc/self/cgroup");
  std::string line;
  while (std::getline(f, line)) {
    // "hierarchy-id:controllers:path"; v2 is "0::/path".
    const auto a = line.find(':'), b = line.find(':', a + 1);
    if (a == std::string::npos || b == std::string::npos) continue;
    const std::string controllers = line.substr(a + 1, b - a - 1);
    std::string path = line.substr(b + 1);
    const bool v2 = controllers.empty();
    std::stringstream cs(controllers);
    std::string c;
    bool has_cpu = false;
    while (std::getline(cs, c, ','))
      if (c == "cpu") has_cpu = true;
    if (!v2 && !has_cpu) continue;
    for (;;) {
      if (v2) {
        take(cpu_max_limit("/sys/fs/cgroup" + path + "/cpu.max"));
      } else {
        take(cfs_limit("/sys/fs/cgroup/cpu" + path));
        take(cfs_limit("/sys/fs/cgroup/cpu,cpuacct" + path));
      }
      if (path.empty() || path == "/") break;
      const auto slash = path.find_last_of('/');
      path = slash == 0 || slash == std::string::npos ? "/" : path.substr(0, slash);
    }
  }
  return best;
}
#endif

int count_usable_cpus() {
  int n = 0;
#if defined(__linux__)
  n = affinity_cpus();
  const int quota = cgroup_cpus();
  if (quota > 0 && (n == 0 || quota < n)) n = quota;
#endif
  if (n <= 0) n = static_cast<int>(std::thread::hardware_concurrency());
  return std::max(n, 1);
}

class Pool {
 public:
  explicit Pool(int workers) {
    try {
      for (int i = 0; i < workers; ++i) threads_.emplace_back([this, i] { loop(i); });
    } catch (...) {
      // Fewer workers than asked for (a thread could not start): run with those.
    }
  }
  int workers() const { return static_cast<int>(threads_.size()); }

  // false (nothing run) if another caller's job is in progress.
  bool try_run(int tasks, int threads, const std::function<void(int)>& fn) {
    std::unique_lock<std::mutex> busy(run_, std::try_to_lock);
    if (!busy.owns_lock()) return false;
    const int helpers = std::min(threads - 1, workers());
    {
      std::lock_guard<std::mutex> g(mu_);
      job_ = &fn;
      tasks_ = tasks;
      next_.store(0);
      error_ = nullptr;
      helpers_ = helpers;
      pending_ = helpers;
      ++generation_;
    }
    wake_.notify_all();
    work();
    std::unique_lock<std::mutex> g(mu_);
    done_.wait(g, [this] { return pending_ == 0; });
    job_ = nullptr;
    if (error_) std::rethrow_exception(error_);
    return true;
  }

 private:
  void work() {
    for (int t; (t = next_.fetch_add(1)) < tasks_;) {
      try {
        (*job_)(t);
      } catch (...) {
        std::lock_guard<std::mutex> g(mu_);
        if (!error_) error_ = std::current_exception();
        next_.store(tasks_);  // hand out no more tasks
      }
    }
  }
  void loop(int index) {
    std::uint64_t seen = 0;
    for (;;) {
      {
        std::unique_lock<std::mutex> g(mu_);
        wake_.wait(g, [&] { return generation_ != seen; });
        seen = generation_;
        if (index >= helpers_) continue;
      }
      work();
      std::lock_guard<std::mutex> g(mu_);
      if (--pending_ == 0) done_.notify_one();
    }
  }

  std::vector<std::thread> threads_;
  std::mutex run_;  // one job at a time
  std::mutex mu_;
  std::condition_variable wake_, done_;
  const std::function<void(int)>* job_ = nullptr;
  int tasks_ = 0, helpers_ = 0, pending_ = 0;
  std::uint64_t generation_ = 0;
  std::atomic<int> next_{0};
  std::exception_ptr error_;
};

// The pool is never destroyed (its threads block on a condition variable until the
// process exits: joining them from a static destructor could deadlock at exit).  A
// forked child has none of the parent's threads, so it gets a pool of its own.
Pool* the_pool() {
  static std::mutex m;
  static Pool* pool = nullptr;
  static long pid = 0;
  std::lock_guard<std::mutex> g(m);
  const long now = static_cast<long>(SASSE_GETPID());
  if (!pool || pid != now) {
    pool = new Pool(usable_cpus() - 1);
    pid = now;
  }
  return pool;
}

}  // namespace

int usable_cpus() noexcept {
  static const int n = [] {
    try {
      return count_usable_cpus();
    } catch (...) {
      return 1;
    }
  }();
  return n;
}

namespace {
std::atomic<int> g_min_rows{-1};
}  // namespace

int min_rows_per_thread() noexcept {
  const int v = g_min_rows.load(std::memory_order_relaxed);
  return v > 0 ? v : Model::kMinRowsPerThread;
}

int set_min_rows_per_thread(int rows) noexcept {
  const int old = min_rows_per_thread();
  g_min_rows.store(rows > 0 ? rows : 1, std::memory_order_relaxed);
  return old;
}

int pool_workers() { return the_pool()->workers(); }

void parallel_for(int tasks, int threads, const std::function<void(int)>& fn) {
  if (tasks <= 0) return;
  if (threads > 1 && tasks > 1 && the_pool()->try_run(tasks, threads, fn)) return;
  for (int t = 0; t < tasks; ++t) fn(t);
}

}  // namespace sasse::detail
