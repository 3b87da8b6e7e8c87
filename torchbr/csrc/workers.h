// Threads for the native kernels: torch's own pool (at::parallel_for) is OpenMP, which an extension
// built without -fopenmp does not reach, so the kernels start their own.
#pragma once

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <thread>
#include <vector>

namespace torchbr {

// Calls body(state, begin, end) for the pieces [0, piece), [piece, 2 piece), ... of [0, count) on
// min(threads, pieces) threads, the calling one among them, each taking the next piece from a
// shared counter, and waits for all; each thread first makes its own state (scratch) with
// make_state().
template <typename MakeState, typename Body>
void parallel_pieces(std::int64_t count, std::int64_t piece, std::int64_t threads, const MakeState& make_state,
                     const Body& body) {
  const std::int64_t pieces = (count + piece - 1) / piece;
  std::atomic<std::int64_t> next{0};
  auto worker = [&]() {
    auto state = make_state();
    for (std::int64_t j = next++; j < pieces; j = next++) body(state, j * piece, std::min(count, (j + 1) * piece));
  };
  const std::int64_t used = std::max<std::int64_t>(1, std::min<std::int64_t>(threads, pieces));
  std::vector<std::thread> pool;
  for (std::int64_t i = 1; i < used; ++i) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
}

}  // namespace torchbr
