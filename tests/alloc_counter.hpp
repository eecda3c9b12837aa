// Heap-allocation counting for tests (Drake's LimitMalloc idea). Linking tests/alloc_counter.cpp
// into an executable interposes malloc, calloc, realloc and the aligned allocators (Eigen
// allocates through malloc; libstdc++'s operator new does too), so every heap allocation of the
// process is seen. Only for executables of their own: the sanitizers own the allocator.
#pragma once

namespace hygipo::test_support {

void arm_allocation_counter();
/// Stops counting and returns the allocations since arm_allocation_counter().
long disarm_allocation_counter();

/// Heap allocations made while f runs.
template <class F>
long allocations_in(F&& f) {
  arm_allocation_counter();
  f();
  return disarm_allocation_counter();
}

}  // namespace hygipo::test_support
