// Threads for the native kernels: torch's own pool (at::parallel_for) is OpenMP, which an extension
// built without -fopenmp does not reach, so the kernels start their own.
#pragma once

#include <algorithm>
#include <cstdint>
#include <thread>
#include <vector>

namespace torchbr {

// Runs `worker` on min(threads, tasks) threads, the calling one among them, and waits for all; the
// workers share the tasks through a counter of their own (each takes the next with next++).
template <typename Worker>
void run_workers(std::int64_t tasks, std::int64_t threads, const Worker& worker) {
  const std::int64_t count = std::max<std::int64_t>(1, std::min<std::int64_t>(threads, tasks));
  std::vector<std::thread> pool;
  for (std::int64_t i = 1; i < count; ++i) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
}

}  // namespace torchbr
