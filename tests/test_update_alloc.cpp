// A steady-state HyGIPO update allocates no heap memory at all (Drake's LimitMalloc idea): after a warm-up update at the same batch shape, every further
// update runs with the allocation counter (tests/alloc_counter.cpp) armed.
#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "alloc_counter.hpp"
#include "double_integrator.hpp"
#include "hygipo/blas.hpp"
#include "hygipo/learner.hpp"
#include "hygipo/qp.hpp"
#include "hygipo/quadcopter/benchmark.hpp"

namespace {
using namespace hygipo;

using hygipo::test_support::allocations_in;

TEST(AllocationCounter, CountsEigenAndStdAllocations) {
  EXPECT_GE(allocations_in([] {
              Vector v(1000);
              v.setOnes();
              std::vector<int> w(10);
              EXPECT_EQ(v.sum(), 1000);
            }),
            2);
}

/// Steady-state updates on the quadcopter benchmark (short horizon, state constraints on,
/// function-space damping on so every stage runs), for `threads` OpenMP threads of the
/// learner's own loops. OpenBLAS runs single-threaded, as in the CLI (use_single_threaded_blas:
/// the learner parallelizes dsyrk over fixed panels itself, so results do not depend on the
/// thread count; OpenBLAS's threaded dsyrk also allocated a job table on every call).
void expect_allocation_free_updates(int threads, double output_regularization,
                                    const std::string& qp_form,
                                    const std::string& hessian_precision = "double",
                                    const std::string& residual_correction = "none",
                                    int command_substeps = 1) {
  use_single_threaded_blas();
  quad::BenchmarkConfig cfg;
  cfg.task.horizon = 60;
  cfg.command_substeps = command_substeps;  // > 1: f_A is a HeldInputModel
  cfg.learner.output_regularization = output_regularization;
  cfg.learner.threads = threads;
  // 840 rows on 1859 parameters: "auto" would take the low-rank form; both forms are tested.
  cfg.learner.qp_form = qp_form;
  cfg.learner.hessian_precision = hessian_precision;
  cfg.learner.residual_correction = residual_correction;
  const quad::Benchmark b = quad::make_benchmark(cfg);
  UpdateProblem problem{b.nominal, b.policy, b.task, cfg.learner, b.waypoints->spread()};
  Learner learner(problem, 4);
  Rng rng(7, 0), refs(7, 1);
  Vector theta = b.policy->initial_parameters(rng);
  std::vector<Trajectory> batch;
  for (int i = 0; i < 4; ++i)
    batch.push_back(b.real->rollout(*b.policy, theta, b.task.initial_state, b.waypoints->sample(refs),
                                    b.task.horizon));
  UpdateSummary summary;
  Vector th = theta;
  learner.update(batch, th, summary);  // warm-up: sizes every buffer
  for (int i = 0; i < 3; ++i) {
    th = theta;
    learner.trust_region().restore(cfg.learner.trust_region.initial_radius);
    const long n = allocations_in([&] { learner.update(batch, th, summary); });
    EXPECT_EQ(n, 0) << qp_form << ", residual correction " << residual_correction << ": update " << i << " with " << threads << " thread(s) allocated " << n
                    << " time(s); outcome " << to_string(summary.outcome);
    EXPECT_TRUE(summary.accepted());
  }
}

TEST(UpdateAllocations, SteadyStateUpdateDoesNotAllocateOneThread) {
  expect_allocation_free_updates(1, 1.0, "dense");
}
TEST(UpdateAllocations, SteadyStateUpdateDoesNotAllocateTwoThreads) {
  expect_allocation_free_updates(2, 1.0, "dense");
}
TEST(UpdateAllocations, SteadyStateSingleHessianUpdateDoesNotAllocateTwoThreads) {
  expect_allocation_free_updates(2, 1.0, "dense", "single");
}
TEST(UpdateAllocations, SteadyStateUpdateWithResidualCorrectionDoesNotAllocate) {
  expect_allocation_free_updates(2, 1.0, "dense", "double", "increment_scale");
  expect_allocation_free_updates(1, 1.0, "low_rank", "double", "affine");
}
// paper_hardware's f_A: four controller steps per command (HeldInputModel).
TEST(UpdateAllocations, SteadyStateUpdateWithHeldCommandsDoesNotAllocate) {
  expect_allocation_free_updates(2, 1.0, "dense", "single", "none", 4);
}
TEST(UpdateAllocations, SteadyStateLowRankUpdateDoesNotAllocateOneThread) {
  expect_allocation_free_updates(1, 1.0, "low_rank");
}
TEST(UpdateAllocations, SteadyStateLowRankUpdateDoesNotAllocateTwoThreads) {
  expect_allocation_free_updates(2, 1.0, "low_rank");
}

}  // namespace
