// Internal: the core's one parallel loop.
#pragma once

#include <exception>
#include <mutex>

namespace hygipo::detail {

/// f(0 … n−1) on `threads` OpenMP threads (static or dynamic schedule). With one thread no
/// parallel region is opened (libgomp allocates a team for every region). An exception thrown
/// by f (a user's model or real system) must not leave an OpenMP region, where it would
/// terminate the program: the first one is kept and rethrown after the loop.
template <class F>
void parallel_for(int threads, int n, F&& f, bool dynamic_schedule = false) {
  if (threads <= 1) {
    for (int i = 0; i < n; ++i) f(i);
    return;
  }
  std::exception_ptr error;
  std::mutex error_mutex;
  auto guarded = [&](int i) {
    try {
      f(i);
    } catch (...) {
      std::lock_guard<std::mutex> lock(error_mutex);
      if (!error) error = std::current_exception();
    }
  };
  if (dynamic_schedule) {
#pragma omp parallel for num_threads(threads) schedule(dynamic)
    for (int i = 0; i < n; ++i) guarded(i);
  } else {
#pragma omp parallel for num_threads(threads) schedule(static)
    for (int i = 0; i < n; ++i) guarded(i);
  }
  if (error) std::rethrow_exception(error);
}

}  // namespace hygipo::detail
