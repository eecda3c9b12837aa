// Heap allocations of a steady-state QP solve: after one warm-up setup() + solve() at a size
// and row-block shape, further setup() + solve(…, out) calls at that size reuse the solver's
// workspace and the result's storage; the exact phase allocates nothing, the box pass a fixed
// few (below). Counted at the C allocator (malloc and friends
// are interposed for this executable only), so that Eigen's allocations — which go to malloc,
// not to operator new — count as well as the standard library's.
#include <gtest/gtest.h>

#include <atomic>
#include <cstddef>
#include <limits>

#include "alloc_counter.hpp"
#include "hygipo/blas.hpp"
#include "hygipo/qp.hpp"
#include "hygipo/rng.hpp"

namespace {
using namespace hygipo;

using hygipo::test_support::allocations_in;

/// An update-shaped problem: low-rank curvature plus a small ridge, a box that binds on much
/// of z, two blocks of unrelated rows and one block of time-step rows (stride) some of which
/// become active.
struct Problem {
  Matrix H, C1, C2, C3;
  Vector g;
  std::vector<RowBlock> blocks;
};

Problem make_problem(std::uint64_t seed, int n, int rank) {
  Rng rng(seed, 0);
  Problem p;
  Matrix V(rank, n);
  for (Index i = 0; i < V.size(); ++i) V.data()[i] = rng.uniform(-1, 1);
  p.H = V.transpose() * V;
  p.H.diagonal().array() += 1e-2 * p.H.diagonal().mean();
  p.g.resize(n);
  for (int i = 0; i < n; ++i) p.g[i] = rng.uniform(-5, 5);
  const int rows = 300, stride = 20, steps = 10;
  p.C1.resize(rows, n);
  p.C2.resize(rows / 2, n);
  for (Index i = 0; i < p.C1.size(); ++i) p.C1.data()[i] = rng.uniform(-1, 1);
  for (Index i = 0; i < p.C2.size(); ++i) p.C2.data()[i] = rng.uniform(-1, 1);
  RowBlock b1{&p.C1, Vector(rows), Vector(rows)};
  for (int r = 0; r < rows; ++r) {
    b1.lo[r] = -rng.uniform(0.2, 1.0);
    b1.hi[r] = r % 5 == 0 ? std::numeric_limits<double>::infinity() : rng.uniform(0.2, 1.0);
  }
  RowBlock b2{&p.C2, Vector::Constant(rows / 2, -1.0), Vector::Constant(rows / 2, 1.0)};
  // Row r + stride is row r drifted a little: one quantity over consecutive time steps.
  p.C3.resize(stride * steps, n);
  for (int c = 0; c < stride; ++c) {
    Vector row(n);
    for (int i = 0; i < n; ++i) row[i] = rng.uniform(-1, 1);
    for (int k = 0; k < steps; ++k) {
      for (int i = 0; i < n; ++i) row[i] += 0.1 * rng.uniform(-1, 1);
      p.C3.row(c + k * stride) = row.transpose();
    }
  }
  RowBlock b3{&p.C3, Vector::Constant(stride * steps, -1.0), Vector::Constant(stride * steps, 1.0),
              stride};
  p.blocks = {b1, b2, b3};
  return p;
}

/// One learner-like update: setup, then solves at shrinking trust radii (the block phase with
/// its warm start), then the exact phase alone at the last radius.
void update(QpSolver& solver, const Problem& p, Vector& lb, Vector& ub, QpResult& out,
            QpResult& exact_out, QpSettings& exact) {
  solver.setup(p.H, p.g);
  for (double radius : {0.2, 0.1, 0.05}) {
    lb.setConstant(-radius);
    ub.setConstant(radius);
    solver.solve(lb, ub, p.blocks, QpSettings{}, out);
  }
  solver.solve(lb, ub, p.blocks, exact, exact_out);
}

TEST(QpAlloc, SteadyStateUpdateAllocatesNothing) {
  use_single_threaded_blas();  // as every hygipo program does once (threaded OpenBLAS allocates jobs)
  const int n = 300;
  const Problem p = make_problem(7, n, 25);
  QpSolver solver(n);
  Vector lb(n), ub(n);
  QpResult out, exact_out;
  QpSettings exact;
  exact.max_block_rounds = 0;
  update(solver, p, lb, ub, out, exact_out, exact);  // warm-up: workspace and result storage
  // The problem exercises both phases and has active bounds and rows.
  ASSERT_EQ(out.status, QpStatus::Solved);
  ASSERT_EQ(exact_out.status, QpStatus::Solved);
  ASSERT_TRUE(out.used_box_pass);
  ASSERT_FALSE(exact_out.used_box_pass);
  ASSERT_GT(out.active_bounds, 0);
  ASSERT_GT(out.active_rows, 0);
  ASSERT_GT(exact_out.active_rows, 0);
  const QpResult first = out;
  const QpResult first_exact = exact_out;
  const long counted =
      allocations_in([&] { update(solver, p, lb, ub, out, exact_out, exact); });
  // Nothing: the box pass and the block phase keep their variable-shape matrices (V, S, Z,
  // E_F, the working-set rows E, e, y) in buffers that only grow, and factor in place (H by
  // LAPACK's dpotrf into a preallocated matrix); Eigen's
  // product buffers stay on the stack (EIGEN_STACK_ALLOCATION_LIMIT, CMakeLists.txt).
  EXPECT_EQ(counted, 0);
  // Steady: another update allocates the same.
  EXPECT_EQ(allocations_in([&] { update(solver, p, lb, ub, out, exact_out, exact); }), counted);
  // The reused storage gives the same answer.
  EXPECT_EQ(out.iterations, first.iterations);
  EXPECT_TRUE(out.z == first.z);
  EXPECT_EQ(exact_out.iterations, first_exact.iterations);
  EXPECT_TRUE(exact_out.z == first_exact.z);
}

TEST(QpAlloc, ExactPhaseAllocatesNothing) {
  // The exact phase alone (no block phase), after one warm-up at the same size and shape.
  use_single_threaded_blas();
  const int n = 300;
  const Problem p = make_problem(7, n, 25);
  QpSolver solver(n);
  const Vector lb = Vector::Constant(n, -0.05), ub = Vector::Constant(n, 0.05);
  QpSettings exact;
  exact.max_block_rounds = 0;
  QpResult out;
  solver.setup(p.H, p.g);
  solver.solve(lb, ub, p.blocks, exact, out);
  ASSERT_EQ(out.status, QpStatus::Solved);
  ASSERT_GT(out.active_rows, 0);
  ASSERT_GT(out.active_bounds, 0);
  const long counted = allocations_in([&] {
    solver.setup(p.H, p.g);
    solver.solve(lb, ub, p.blocks, exact, out);
  });
  EXPECT_EQ(counted, 0);
}

TEST(QpAlloc, CounterSeesAllocations) {
  // The interposed allocator counts: a fresh Eigen vector and a std::vector allocate.
  const long counted = allocations_in([] {
    Vector v = Vector::Zero(1000);
    std::vector<int> w(1000);
    EXPECT_EQ(v.size() + static_cast<Index>(w.size()), 2000);
  });
  EXPECT_EQ(counted, 2);
}

}  // namespace
