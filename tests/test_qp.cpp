// The update QP solver: KKT conditions of its solutions on random problems shaped like the
// update (low-rank curvature, much of the box active, mostly inactive rows), through both of
// its phases, and agreement with ProxQP (an independent solver) run on the full problem.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include <Eigen/QR>
#include <proxsuite/proxqp/dense/dense.hpp>

#include "hygipo/qp.hpp"
#include "hygipo/qp_low_rank.hpp"
#include "hygipo/rng.hpp"
#include "qp/nonnegative_qp.hpp"
#include "qp/row_candidates.hpp"

namespace {
using namespace hygipo;

struct RandomQp {
  Matrix V;            ///< H = VᵀV + damping·I (the low-rank form's A and d)
  double damping = 0;
  Matrix H, C1, C2;
  Vector g, lb, ub;
  std::vector<RowBlock> blocks;
};

RandomQp make_problem(std::uint64_t seed, int n, int rank, int rows, double row_bound,
                      bool symmetric = false, double damping_factor = 1e-2) {
  Rng rng(seed, 0);
  RandomQp p;
  Matrix V(rank, n);
  for (Index i = 0; i < V.size(); ++i) V.data()[i] = rng.uniform(-1, 1);
  p.H = V.transpose() * V;
  p.damping = damping_factor * p.H.diagonal().mean();
  p.H.diagonal().array() += p.damping;
  p.V = V;
  p.g.resize(n);
  for (int i = 0; i < n; ++i) p.g[i] = rng.uniform(-5, 5);
  p.lb = Vector::Constant(n, -0.1);
  p.ub = Vector::Constant(n, 0.1);
  p.C1.resize(rows, n);
  p.C2.resize(rows / 2, n);
  for (Index i = 0; i < p.C1.size(); ++i) p.C1.data()[i] = rng.uniform(-1, 1);
  for (Index i = 0; i < p.C2.size(); ++i) p.C2.data()[i] = rng.uniform(-1, 1);
  // Bounds around 0 (z = 0 feasible), some one-sided, some tight.
  RowBlock b1{&p.C1, Vector(rows), Vector(rows)}, b2{&p.C2, Vector(rows / 2), Vector(rows / 2)};
  for (int r = 0; r < rows; ++r) {
    b1.lo[r] = symmetric ? -row_bound : -row_bound * rng.uniform(0.2, 1.0);
    b1.hi[r] = symmetric ? row_bound
               : r % 5 == 0 ? std::numeric_limits<double>::infinity()
                            : row_bound * rng.uniform(0.2, 1.0);
  }
  for (int r = 0; r < rows / 2; ++r) {
    b2.lo[r] = -row_bound;
    b2.hi[r] = row_bound;
  }
  p.blocks = {b1, b2};
  return p;
}

/// Checks stationarity, primal and dual feasibility and complementarity.
void expect_kkt(const RandomQp& p, const QpResult& r, double tol) {
  ASSERT_EQ(r.status, QpStatus::Solved);
  const Vector& z = r.z;
  Vector grad = p.H * z + p.g + r.box_duals;
  const double scale = 1 + p.g.lpNorm<Eigen::Infinity>();
  for (size_t b = 0; b < p.blocks.size(); ++b) {
    const auto& blk = p.blocks[b];
    const Vector cz = (*blk.rows) * z;
    grad += blk.rows->transpose() * r.row_duals[b];
    for (Index i = 0; i < cz.size(); ++i) {
      EXPECT_GE(cz[i], blk.lo[i] - tol);
      EXPECT_LE(cz[i], blk.hi[i] + tol);
      const double y = r.row_duals[b][i];
      if (y > tol * scale) EXPECT_NEAR(cz[i], blk.hi[i], 1e-6);
      if (y < -tol * scale) EXPECT_NEAR(cz[i], blk.lo[i], 1e-6);
    }
  }
  EXPECT_LT(grad.lpNorm<Eigen::Infinity>(), 1e-6 * scale);
  for (Index i = 0; i < z.size(); ++i) {
    EXPECT_GE(z[i], p.lb[i] - tol);
    EXPECT_LE(z[i], p.ub[i] + tol);
    const double y = r.box_duals[i];
    if (y > tol * scale) EXPECT_NEAR(z[i], p.ub[i], 1e-7);
    if (y < -tol * scale) EXPECT_NEAR(z[i], p.lb[i], 1e-7);
  }
}

double reference_objective(const RandomQp& p) {
  namespace pq = proxsuite::proxqp;
  const Index n = p.H.rows();
  Index m = 0;
  for (const auto& b : p.blocks) m += b.lo.size();
  Matrix C(m, n);
  Vector lo(m), hi(m);
  Index off = 0;
  for (const auto& b : p.blocks) {
    C.middleRows(off, b.lo.size()) = *b.rows;
    lo.segment(off, b.lo.size()) = b.lo.cwiseMax(-1e20);
    hi.segment(off, b.lo.size()) = b.hi.cwiseMin(1e20);
    off += b.lo.size();
  }
  pq::dense::QP<double> qp(n, 0, m, true);
  qp.settings.eps_abs = 1e-10;
  qp.settings.eps_rel = 0;
  qp.settings.max_iter = 100000;
  qp.init(p.H, p.g, proxsuite::nullopt, proxsuite::nullopt, C, lo, hi, p.lb, p.ub);
  qp.solve();
  EXPECT_EQ(qp.results.info.status, pq::QPSolverOutput::PROXQP_SOLVED);
  const Vector& z = qp.results.x;
  return 0.5 * z.dot(p.H * z) + p.g.dot(z);
}

/// Which phase finishes the solve: the default (block phase when much of the box is active),
/// or the exact dual active-set phase alone.
enum class Phase { Default, ExactOnly };

class QpKkt : public ::testing::TestWithParam<std::tuple<int, Phase>> {};

TEST_P(QpKkt, SolutionSatisfiesKktAndMatchesDirectProxQp) {
  const auto [seed, phase] = GetParam();
  // Loose rows (rarely active), moderately tight rows (some active) and very tight rows (more
  // active rows than free variables). Every solution must be exact.
  const double bounds[3] = {5.0, 1.0, 0.3};
  const RandomQp p = make_problem(static_cast<std::uint64_t>(seed), 80, 6, 60, bounds[seed % 3],
                                  seed % 3 == 1);
  QpSettings s;
  if (phase == Phase::ExactOnly) s.max_block_rounds = 0;
  const QpResult r = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, s);
  expect_kkt(p, r, 1e-7);
  EXPECT_NEAR(r.objective, reference_objective(p), 1e-6 * (1 + std::abs(r.objective)));
  if (seed % 3 != 0) EXPECT_GT(r.active_rows, 0);
  EXPECT_GT(r.active_bounds, 0);  // the trust region binds on these problems
  EXPECT_EQ(r.used_box_pass, phase == Phase::Default);
  EXPECT_EQ(r.failure, QpFailure::None);
}

INSTANTIATE_TEST_SUITE_P(RandomProblems, QpKkt,
                         ::testing::Combine(::testing::Range(0, 12),
                                            ::testing::Values(Phase::Default, Phase::ExactOnly)),
                         [](const auto& info) {
                           return "seed" + std::to_string(std::get<0>(info.param)) +
                                  (std::get<1>(info.param) == Phase::Default ? "_default"
                                                                             : "_exact_only");
                         });

TEST(Qp, RangeSpaceStepsThroughTheInverseGiveTheSameSolution) {
  // Full-rank H and a box that cuts off the largest ~15 % of the unconstrained minimiser's
  // entries: few bounds active, so the box pass takes range-space steps, whose Gram matrix
  // N H⁻¹ Nᵀ comes either from products with L⁻¹ or gathered from H⁻¹ (formed at once with
  // inverse_after = 0). Both must give the exact solution. (Even seeds end with a few bounds
  // active, odd ones with ~20 rows.)
  for (int seed = 0; seed < 6; ++seed) {
    RandomQp p = make_problem(static_cast<std::uint64_t>(100 + seed), 120, 120, 60,
                              seed % 2 == 0 ? 50.0 : 5.0);
    const Vector z_u = -p.H.llt().solve(p.g);
    std::vector<double> magnitude(z_u.data(), z_u.data() + z_u.size());
    std::sort(magnitude.begin(), magnitude.end(), [](double a, double b) { return std::abs(a) < std::abs(b); });
    const double radius = std::abs(magnitude[static_cast<size_t>(0.85 * 120)]);
    p.lb.setConstant(-radius);
    p.ub.setConstant(radius);
    QpSettings with, without;
    with.inverse_after = 0;
    without.inverse_after = std::numeric_limits<double>::infinity();
    const QpResult a = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, with);
    const QpResult b = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, without);
    EXPECT_TRUE(a.used_box_pass);
    EXPECT_TRUE(a.used_inverse) << "seed " << seed;
    EXPECT_FALSE(b.used_inverse);
    expect_kkt(p, a, 1e-7);
    expect_kkt(p, b, 1e-7);
    EXPECT_NEAR(a.objective, reference_objective(p), 1e-6 * (1 + std::abs(a.objective)));
    EXPECT_NEAR(a.objective, b.objective, 1e-10 * (1 + std::abs(b.objective)));
    EXPECT_LT((a.z - b.z).lpNorm<Eigen::Infinity>(), 1e-8 * (1 + b.z.lpNorm<Eigen::Infinity>()));
    EXPECT_GT(a.active_bounds + a.active_rows, 0);
  }
}

TEST(Qp, AnInaccurateInverseIsNotUsed) {
  // H with condition ~1e11 (eigenvalues 1 … 1e-11 on a random orthogonal basis): its computed
  // inverse misses H·H⁻¹ = I by far more than kInverseResidualTol, so the range-space steps
  // keep the products with L⁻¹ even with inverse_after = 0.
  RandomQp p = make_problem(7, 120, 120, 60, 50.0);
  const Eigen::HouseholderQR<Matrix> qr(p.V);
  const Matrix Q = qr.householderQ();
  Vector eigenvalues(120);
  for (Index i = 0; i < 120; ++i) eigenvalues[i] = std::pow(10.0, -11.0 * static_cast<double>(i) / 119.0);
  p.H = Q * eigenvalues.asDiagonal() * Q.transpose();
  p.H = 0.5 * (p.H + p.H.transpose()).eval();
  const Vector z_u = -p.H.llt().solve(p.g);
  p.lb = -0.5 * z_u.cwiseAbs();  // every entry of z_u outside the box: the box pass runs
  p.ub = 0.5 * z_u.cwiseAbs();
  QpSettings s;
  s.inverse_after = 0;
  const QpResult r = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, s);
  EXPECT_TRUE(r.used_box_pass);
  EXPECT_FALSE(r.used_inverse);
  EXPECT_EQ(r.status, QpStatus::Solved);
}

TEST(Qp, OneFactorServesSeveralRadii) {
  // The learner re-solves with a smaller box after a failed check; each solve must be exact.
  const RandomQp p = make_problem(5, 60, 5, 40, 1.0);
  QpSolver solver(p.H, p.g);
  for (double radius : {0.2, 0.1, 0.05, 0.0125}) {
    RandomQp q = p;
    q.lb.setConstant(-radius);
    q.ub.setConstant(radius);
    q.blocks = p.blocks;
    for (auto& b : q.blocks) b.rows = b.rows == &p.C1 ? &q.C1 : &q.C2;
    const QpResult r = solver.solve(q.lb, q.ub, q.blocks, QpSettings{});
    expect_kkt(q, r, 1e-7);
    EXPECT_NEAR(r.objective, reference_objective(q), 1e-6 * (1 + std::abs(r.objective)));
  }
}

TEST(Qp, IterationLimitIsReportedWithABoxFeasiblePoint) {
  const RandomQp p = make_problem(2, 80, 6, 60, 0.3);
  QpSettings s;
  s.max_block_rounds = 0;
  s.max_iterations = 3;
  const QpResult r = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, s);
  EXPECT_EQ(r.status, QpStatus::MaxIterations);
  EXPECT_EQ(r.failure, QpFailure::IterationLimit);
  EXPECT_TRUE(r.z.allFinite());
  EXPECT_LE(r.z.lpNorm<Eigen::Infinity>(), 0.1 + 1e-12);
}

TEST(Qp, NonFiniteInputIsReportedNotThrown) {
  RandomQp p = make_problem(1, 10, 3, 4, 1.0);
  p.g[3] = std::numeric_limits<double>::quiet_NaN();
  const QpResult r = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, QpSettings{});
  EXPECT_EQ(r.status, QpStatus::NotFinite);
  EXPECT_TRUE(r.z.allFinite());
}

TEST(Qp, FailuresReportTheirReason) {
  const RandomQp p = make_problem(2, 80, 6, 60, 0.3);
  QpSettings s;
  s.max_block_rounds = 0;
  s.max_iterations = 1;
  const QpResult limited = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, s);
  EXPECT_EQ(limited.status, QpStatus::MaxIterations);
  EXPECT_EQ(limited.failure, QpFailure::IterationLimit);

  RandomQp bad = p;
  bad.g[3] = std::numeric_limits<double>::infinity();
  const QpResult non_finite = solve_qp(bad.H, bad.g, bad.lb, bad.ub, bad.blocks, QpSettings{});
  EXPECT_EQ(non_finite.status, QpStatus::NotFinite);
  EXPECT_EQ(non_finite.failure, QpFailure::NonFiniteData);

  bad = p;
  bad.H(4, 4) = -1.0;
  const QpResult indefinite = solve_qp(bad.H, bad.g, bad.lb, bad.ub, bad.blocks, QpSettings{});
  EXPECT_EQ(indefinite.status, QpStatus::Failed);
  EXPECT_EQ(indefinite.failure, QpFailure::NotPositiveDefinite);

  // A box pass allowed one iteration cannot settle: the block phase hands over with that
  // reason and the exact phase still solves the problem.
  QpSettings one_pdas_iteration;
  one_pdas_iteration.pdas_max_iter = 1;
  const QpResult handed_over = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, one_pdas_iteration);
  EXPECT_TRUE(handed_over.used_box_pass);
  EXPECT_EQ(handed_over.block_phase_exit, QpFailure::BoxPassNoConvergence);
  expect_kkt(p, handed_over, 1e-7);
  EXPECT_EQ(handed_over.failure, QpFailure::None);

  EXPECT_EQ(to_string(QpFailure::IterationLimit), "iteration_limit");
  EXPECT_EQ(to_string(QpFailure::BoxPassCycle), "box_pass_cycle");
  EXPECT_EQ(status_of(QpFailure::InfeasibleConstraints), QpStatus::Infeasible);
  EXPECT_EQ(status_of(QpFailure::DependentConstraints), QpStatus::Failed);
}

// With fewer cost rows than variables (H of low rank) and most of the box active, plain PDAS
// wanders or cycles and the exact phase then adds the bounds one at a time (2112 iterations on
// a 1859-variable update QP with horizon 100). The box pass's projected Newton search must
// settle these problems itself, at a fraction of the iterations.
TEST(Qp, BoxPassSettlesLowRankProblemsWithMostBoundsActive) {
  QpSettings without_newton;
  without_newton.box_newton_after = without_newton.pdas_max_iter;
  int iterations = 0, iterations_without = 0, handed_over_without = 0;
  for (std::uint64_t seed = 0; seed < 20; ++seed) {
    // H = VᵀV + 10⁻³·mean(diag)·I with V 8 × 80 and a gradient mostly in V's row space (as
    // the update's g = Jᵀr): the step pushes nearly every variable to its bound.
    Rng rng(seed, 7);
    const int n = 80, rank = 8;
    Matrix V(rank, n);
    for (Index i = 0; i < V.size(); ++i) V.data()[i] = rng.uniform(-1.7, 1.7);
    Vector w(rank), noise(n);
    for (Index i = 0; i < rank; ++i) w[i] = 5 * rng.uniform(-1.7, 1.7);
    for (Index i = 0; i < n; ++i) noise[i] = 0.5 * rng.uniform(-1.7, 1.7);
    RandomQp p;
    p.H = V.transpose() * V;
    p.H.diagonal().array() += 1e-3 * p.H.diagonal().mean();
    p.g = V.transpose() * w + noise;
    p.lb = Vector::Constant(n, -0.1);
    p.ub = Vector::Constant(n, 0.1);
    const QpResult r = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, QpSettings{});
    expect_kkt(p, r, 1e-9);
    EXPECT_TRUE(r.used_box_pass);
    EXPECT_EQ(r.block_phase_exit, QpFailure::None) << "seed " << seed;
    const double reference = reference_objective(p);
    EXPECT_NEAR(r.objective, reference, 1e-8 * std::abs(reference)) << "seed " << seed;
    iterations += r.iterations;
    const QpResult plain = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, without_newton);
    expect_kkt(p, plain, 1e-9);
    iterations_without += plain.iterations;
    handed_over_without += plain.block_phase_exit != QpFailure::None;
  }
  EXPECT_GT(handed_over_without, 0) << "the problems no longer exercise the globalization";
  EXPECT_LT(3 * iterations, iterations_without);
}

// A 5-variable box QP on which PDAS returns to an active set it has tried (found by a random
// search over SPD matrices): the repeat is detected at once, not after pdas_max_iter.
TEST(Qp, BoxPassCycleIsCutShortAndSolvedByProjectedNewton) {
  RandomQp p;
  p.H.resize(5, 5);
  p.H << 2.191609523879194, 1.1753922487075947, 2.4285426328799673, -0.7098097487896824,
      -0.6899427326060474, 1.1753922487075947, 5.8076337487342915, 7.132179315530981,
      -2.251148600078299, 4.763668149561329, 2.4285426328799673, 7.132179315530981,
      11.079206442116282, -2.105369207647225, 5.047748534827374, -0.7098097487896824,
      -2.251148600078299, -2.105369207647225, 11.045690678952685, -2.4287789320618685,
      -0.6899427326060474, 4.763668149561329, 5.047748534827374, -2.4287789320618685,
      5.521415884303895;
  p.g.resize(5);
  p.g << 2.332481979208243, -5.678971413422077, -0.15545767168867747, 0.8770670566302632,
      3.7479626649157667;
  p.lb = Vector::Constant(5, -1.0);
  p.ub = Vector::Constant(5, 1.0);
  const QpResult r = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, QpSettings{});
  expect_kkt(p, r, 1e-12);
  EXPECT_TRUE(r.used_box_pass);
  EXPECT_EQ(r.block_phase_exit, QpFailure::None);
  EXPECT_LT(r.iterations, 20);
  EXPECT_NEAR(r.objective, reference_objective(p), 1e-9);
}

TEST(Qp, SetupAndSolveIntoAResultMatchTheOneShotSolve) {
  const RandomQp p = make_problem(4, 80, 6, 60, 1.0);
  const QpResult expected = solve_qp(p.H, p.g, p.lb, p.ub, p.blocks, QpSettings{});
  QpSolver solver(p.H.rows());
  QpResult out;
  const RandomQp other = make_problem(9, 80, 6, 60, 1.0);
  solver.setup(other.H, other.g);  // a previous problem and its warm start are forgotten
  solver.solve(other.lb, other.ub, other.blocks, QpSettings{}, out);
  solver.setup(p.H, p.g);
  solver.solve(p.lb, p.ub, p.blocks, QpSettings{}, out);
  EXPECT_EQ(out.status, expected.status);
  EXPECT_EQ(out.iterations, expected.iterations);
  EXPECT_TRUE(out.z == expected.z);
  EXPECT_EQ(out.objective, expected.objective);
  EXPECT_THROW(QpSolver().solve(p.lb, p.ub, p.blocks, QpSettings{}), std::logic_error);
}

TEST(Qp, SettingsValidationNamesTheRule) {
  QpSettings s;
  s.dependence_tol = 0;
  try {
    s.validate();
    FAIL();
  } catch (const SettingError& e) {
    // The key is relative to QpSettings; a config reader prefixes its section ("qp.").
    EXPECT_EQ(e.key(), "dependence_tol");
    EXPECT_NE(e.rule().find("(0, 1)"), std::string::npos) << e.rule();
  }
}

}  // namespace

// The low-rank form (hygipo/qp_low_rank.hpp) solves the same problems from A = V and d without
// ever forming H: its solutions must be KKT points of the full problem and agree with ProxQP
// and with the dense solver, for cold solves and for solves warm-started across radii.
class QpLowRank : public ::testing::TestWithParam<std::tuple<int, double>> {};

TEST_P(QpLowRank, SolutionSatisfiesKktAndMatchesDenseAndProxQp) {
  const auto [seed, damping] = GetParam();
  const double bounds[3] = {5.0, 1.0, 0.3};
  // Damping as a fraction of mean(diag VᵀV): the learner's default ε = 1 and two smaller ones.
  // The seeds with very tight rows (seed % 3 == 2) have more active rows than free variables.
  const RandomQp p = make_problem(static_cast<std::uint64_t>(100 + seed), 80, 6, 60,
                                  bounds[seed % 3], seed % 3 == 1, damping);
  const Vector d = Vector::Constant(p.H.rows(), p.damping);
  LowRankQpSolver solver;
  solver.setup(p.V, d, p.g);
  for (double radius : {0.1, 0.03, 0.01}) {
    RandomQp q = p;
    q.lb.setConstant(-radius);
    q.ub.setConstant(radius);
    for (auto& b : q.blocks) b.rows = b.rows == &p.C1 ? &q.C1 : &q.C2;
    const QpResult r = solver.solve(q.lb, q.ub, q.blocks, QpSettings{});
    SCOPED_TRACE("radius " + std::to_string(radius));
    expect_kkt(q, r, 1e-7);
    const QpResult dense = solve_qp(q.H, q.g, q.lb, q.ub, q.blocks, QpSettings{});
    EXPECT_NEAR(r.objective, dense.objective, 1e-9 * (1 + std::abs(dense.objective)));
    EXPECT_LT((r.z - dense.z).lpNorm<Eigen::Infinity>(), 1e-6 * radius);
    EXPECT_NEAR(r.objective, reference_objective(q), 1e-6 * (1 + std::abs(r.objective)));
    EXPECT_EQ(r.active_bounds, dense.active_bounds);
  }
}

INSTANTIATE_TEST_SUITE_P(RandomProblems, QpLowRank,
                         ::testing::Combine(::testing::Range(0, 12), ::testing::Values(1.0, 0.1, 0.01)),
                         [](const auto& info) {
                           const double dmp = std::get<1>(info.param);
                           return "seed" + std::to_string(std::get<0>(info.param)) + "_damping" +
                                  (dmp == 1.0 ? "1" : dmp == 0.1 ? "0_1" : "0_01");
                         });

TEST(Qp, LowRankFormReportsBadDataAndIterationLimits) {
  const RandomQp p = make_problem(7, 40, 4, 20, 1.0);
  const Vector d = Vector::Constant(p.H.rows(), p.damping);
  LowRankQpSolver solver;
  Vector bad_g = p.g;
  bad_g[3] = std::numeric_limits<double>::quiet_NaN();
  solver.setup(p.V, d, bad_g);
  EXPECT_EQ(solver.solve(p.lb, p.ub, p.blocks, QpSettings{}).failure, QpFailure::NonFiniteData);
  const Vector zero_d = Vector::Zero(p.H.rows());
  solver.setup(p.V, zero_d, p.g);
  EXPECT_EQ(solver.solve(p.lb, p.ub, p.blocks, QpSettings{}).failure,
            QpFailure::NotPositiveDefinite);
  solver.setup(p.V, d, p.g);
  QpSettings one_newton;
  one_newton.low_rank_max_newton = 1;
  const QpResult r = solver.solve(p.lb, p.ub, p.blocks, one_newton);
  EXPECT_EQ(r.failure, QpFailure::IterationLimit);
  EXPECT_EQ(r.status, QpStatus::MaxIterations);
  EXPECT_EQ(to_string(QpFailure::DualLineSearch), "dual_line_search");
}

// The block phase holds each working row on the side it was violated on, as an inequality:
// with its multiplier at 0 the box pass may carry z through the row's interval and past its
// other bound. On this problem (found by the test below) the block phase once reported such a
// point as solved, 0.058 beyond a row's lower bound; the row must hold its other side (here
// the block phase then meets dependent rows and the exact phase finishes).
// On the second problem (one of 12 in 600 random ones where a row flips) the block phase
// finishes the solve itself, which needs the box pass's cached columns L⁻¹Eᵀ of that row
// negated with it (stale ones made it stop at dependent rows).
TEST(Qp, BlockPhaseHoldsTheOtherSideOfAWorkingRow) {
  for (const std::uint64_t seed : {201, 1061}) {
    SCOPED_TRACE("seed " + std::to_string(seed));
    const RandomQp p = make_problem(seed, 120, 30, 60, 0.3, false, 1.0);
    RandomQp q = p;
    q.lb.setConstant(-0.1);
    q.ub.setConstant(0.1);
    for (auto& b : q.blocks) b.rows = b.rows == &p.C1 ? &q.C1 : &q.C2;
    const QpResult r = solve_qp(q.H, q.g, q.lb, q.ub, q.blocks, QpSettings{});
    EXPECT_TRUE(r.used_box_pass);
    if (seed == 1061) EXPECT_EQ(r.block_phase_exit, QpFailure::None);
    expect_kkt(q, r, 1e-7);
    EXPECT_LE(r.max_row_violation, QpSettings{}.row_violation_tol);
    EXPECT_NEAR(r.objective, reference_objective(q), 1e-7 * (1 + std::abs(r.objective)));
  }
}

// The low-rank form's Newton matrix in float32 (the default) or double: only the path differs.
// Both solve the QP to the same KKT accuracy and objective (the dense solver's), and the result
// says which precision ran.
TEST(Qp, LowRankNewtonMatrixPrecisionsSolveTheSameQp) {
  for (int seed = 0; seed < 6; ++seed)
    for (const double damping : {1.0, 0.01}) {
      SCOPED_TRACE("seed " + std::to_string(seed) + ", damping " + std::to_string(damping));
      const RandomQp p = make_problem(static_cast<std::uint64_t>(200 + seed), 120, 30, 60,
                                      seed % 2 == 0 ? 1.0 : 0.3, false, damping);
      const Vector d = Vector::Constant(p.H.rows(), p.damping);
      for (const char* precision : {"single", "double"}) {
        SCOPED_TRACE(precision);
        QpSettings settings;
        settings.low_rank_newton_precision = precision;
        LowRankQpSolver solver;
        solver.setup(p.V, d, p.g);
        for (const double radius : {0.1, 0.01}) {
          RandomQp q = p;
          q.lb.setConstant(-radius);
          q.ub.setConstant(radius);
          for (auto& b : q.blocks) b.rows = b.rows == &p.C1 ? &q.C1 : &q.C2;
          const QpResult r = solver.solve(q.lb, q.ub, q.blocks, settings);
          EXPECT_EQ(r.used_double_newton, std::string(precision) == "double");
          expect_kkt(q, r, 1e-7);
          const QpResult dense = solve_qp(q.H, q.g, q.lb, q.ub, q.blocks, QpSettings{});
          expect_kkt(q, dense, 1e-7);
          EXPECT_NEAR(r.objective, reference_objective(q), 1e-7 * (1 + std::abs(dense.objective)));
          EXPECT_NEAR(r.objective, dense.objective, 1e-9 * (1 + std::abs(dense.objective)));
        }
      }
    }
  QpSettings bad;
  bad.low_rank_newton_precision = "half";
  EXPECT_THROW(bad.validate(), SettingError);
}

// The low-rank form's parallel products and Gram updates use fixed chunks: the same solution,
// bit for bit, for 1 and 2 threads (A of 3000 columns spans two chunks).
TEST(Qp, LowRankFormIsTheSameForEveryThreadCount) {
  const RandomQp p = make_problem(11, 3000, 40, 30, 1.0, false, 0.1);
  const Vector d = Vector::Constant(p.H.rows(), p.damping);
  QpResult r[2];
  for (int t = 0; t < 2; ++t) {
    LowRankQpSolver solver;
    solver.setup(p.V, d, p.g, t + 1);
    r[t] = solver.solve(p.lb, p.ub, p.blocks, QpSettings{});
    ASSERT_EQ(r[t].status, QpStatus::Solved);
  }
  EXPECT_EQ(r[0].iterations, r[1].iterations);
  EXPECT_EQ(0, std::memcmp(r[0].z.data(), r[1].z.data(), sizeof(double) * r[0].z.size()));
}

// A RowNormCache per block (what the learner passes) keeps the row norms from one solve to the
// next: every solve is bitwise the one without it, the cache holds the true norms after the
// first solve, and a cache marked invalid is filled again.
TEST(Qp, RowNormCachesChangeNoSolutionAndHoldTheNorms) {
  const RandomQp p = make_problem(21, 80, 6, 60, 0.3);
  const Vector d = Vector::Constant(p.H.rows(), p.damping);
  for (const bool low_rank : {false, true}) {
    SCOPED_TRACE(low_rank ? "low-rank form" : "dense form");
    std::vector<RowNormCache> caches(p.blocks.size());
    std::vector<RowBlock> cached = p.blocks;
    for (size_t b = 0; b < cached.size(); ++b) cached[b].norm_cache = &caches[b];
    QpSolver dense_plain(p.H, p.g), dense_cached(p.H, p.g);
    LowRankQpSolver low_rank_plain, low_rank_cached;
    low_rank_plain.setup(p.V, d, p.g);
    low_rank_cached.setup(p.V, d, p.g);
    const auto solve = [&](bool with_cache, const Vector& lb, const Vector& ub) {
      const std::vector<RowBlock>& blocks = with_cache ? cached : p.blocks;
      if (low_rank)
        return (with_cache ? low_rank_cached : low_rank_plain).solve(lb, ub, blocks, QpSettings{});
      return (with_cache ? dense_cached : dense_plain).solve(lb, ub, blocks, QpSettings{});
    };
    int active_rows = 0;
    for (const double radius : {0.2, 0.05, 0.0125}) {
      SCOPED_TRACE("radius " + std::to_string(radius));
      const Vector lb = Vector::Constant(p.H.rows(), -radius), ub = -lb;
      const QpResult plain = solve(false, lb, ub), with_cache = solve(true, lb, ub);
      ASSERT_EQ(plain.status, QpStatus::Solved);
      ASSERT_EQ(with_cache.status, QpStatus::Solved);
      EXPECT_EQ(plain.iterations, with_cache.iterations);
      EXPECT_EQ(plain.row_checks, with_cache.row_checks);
      EXPECT_EQ(0, std::memcmp(plain.z.data(), with_cache.z.data(),
                               sizeof(double) * plain.z.size()));
      active_rows += plain.active_rows;
      for (size_t b = 0; b < caches.size(); ++b) {
        ASSERT_TRUE(caches[b].valid);
        const Vector truth = p.blocks[b].rows->rowwise().norm();
        EXPECT_LT((caches[b].norms - truth).lpNorm<Eigen::Infinity>(), 1e-14 * truth.maxCoeff());
      }
      if (radius == 0.05) {
        // As if the rows had changed: the next solve must fill the caches again.
        for (RowNormCache& c : caches) c.norms.setConstant(-1.0), c.valid = false;
      }
    }
    EXPECT_GT(active_rows, 0);  // the row checks mattered
  }
}

// A full row check that skips rows by its Cauchy–Schwarz bound (row_candidates.hpp) must find
// every violated peak that a complete evaluation finds, and the same largest violation, along a
// path of small and large steps (skipped rows, re-evaluated segments and whole-block refreshes
// all occur).
// The low-rank form's κ step (qp_detail::NonnegativeQp): min ½yᵀQy − cᵀy over y ≥ 0 on small
// problems, against the KKT conditions and the best of all 2^p sets of free variables.
TEST(NonnegativeQp, ReturnsTheKktPointThatEnumeratingEveryFreeSetFinds) {
  qp_detail::NonnegativeQp solver;
  int cases = 0, with_zeros = 0;
  for (std::uint64_t seed = 0; seed < 40; ++seed) {
    Rng rng(seed, 11);
    const Index p = 1 + static_cast<Index>(seed % 8);
    // Half the cases have nearly parallel rows (the neighbouring constraint rows of the update).
    Matrix B(p, p);
    for (Index i = 0; i < B.size(); ++i) B.data()[i] = rng.uniform(-1, 1);
    if (seed % 2 == 1 && p > 1)
      for (Index i = 1; i < p; ++i) B.col(i) = B.col(0) + 1e-3 * B.col(i);
    Matrix Q = B.transpose() * B;
    Q.diagonal().array() += 1e-8 * (1 + Q.diagonal().maxCoeff());
    Vector c(p), y(p);
    for (Index i = 0; i < p; ++i) c[i] = rng.uniform(-1, 1), y[i] = std::max(0.0, rng.uniform(-1, 1));
    const auto objective = [&](const Vector& v) { return 0.5 * v.dot(Q * v) - c.dot(v); };
    const double start = objective(y);
    const Matrix Q_lower = Q.triangularView<Eigen::Lower>();  // solve() reads the lower triangle
    ASSERT_TRUE(solver.solve(Q_lower, c, y)) << "seed " << seed;
    ++cases;
    EXPECT_LE(objective(y), start + 1e-14);
    const Vector gradient = Q * y - c;
    const double tol = 1e-9 * (1 + c.lpNorm<Eigen::Infinity>()) * (1 + Q.norm());
    for (Index r = 0; r < p; ++r) {
      EXPECT_GE(y[r], 0.0);
      if (y[r] > 0) EXPECT_NEAR(gradient[r], 0.0, tol) << "seed " << seed << " r " << r;
      else EXPECT_GE(gradient[r], -tol) << "seed " << seed << " r " << r;
      with_zeros += y[r] == 0;
    }
    // Brute force: the minimiser over each free set, kept when feasible.
    double best = 0;  // y = 0
    for (unsigned mask = 1; mask < (1u << p); ++mask) {
      std::vector<Index> free;
      for (Index r = 0; r < p; ++r)
        if (mask & (1u << r)) free.push_back(r);
      const auto f = static_cast<Index>(free.size());
      Matrix Qf(f, f);
      Vector cf(f);
      for (Index i = 0; i < f; ++i) {
        cf[i] = c[free[i]];
        for (Index j = 0; j < f; ++j) Qf(i, j) = Q(free[i], free[j]);
      }
      const Vector yf = Qf.ldlt().solve(cf);
      if ((yf.array() < 0).any()) continue;
      Vector v = Vector::Zero(p);
      for (Index i = 0; i < f; ++i) v[free[i]] = yf[i];
      best = std::min(best, objective(v));
    }
    EXPECT_NEAR(objective(y), best, 1e-9 * (1 + std::abs(best))) << "seed " << seed;
    EXPECT_LE(solver.steps(), 3 * p + 10);
  }
  EXPECT_EQ(cases, 40);
  EXPECT_GT(with_zeros, 10);  // the bounds matter in many of the cases
}

// The box pass's row multipliers when its working rows are dependent on the free variables
// (more rows than free variables): Q = BᵀB of rank r < p. With a pivot tolerance, a solve that
// returns true has a KKT point with independent free rows; one that returns false (a
// dependent row had to join) leaves y feasible with no larger objective.
TEST(NonnegativeQp, SingularQWithAPivotToleranceGivesAKktPointOrSaysSo) {
  qp_detail::NonnegativeQp solver;
  int solved = 0, refused = 0, dependent_rows_at_zero = 0;
  for (std::uint64_t seed = 0; seed < 60; ++seed) {
    Rng rng(seed, 12);
    const Index p = 3 + static_cast<Index>(seed % 6), rank = 1 + static_cast<Index>(seed % (p - 1));
    Matrix B(rank, p);
    for (Index i = 0; i < B.size(); ++i) B.data()[i] = rng.uniform(-1, 1);
    const Matrix Q = B.transpose() * B;
    // c in the range of Q half the time (the rows consistent), else a general c.
    Vector c(p), y = Vector::Zero(p);
    if (seed % 2 == 0) {
      Vector v(rank);
      for (Index i = 0; i < rank; ++i) v[i] = rng.uniform(-1, 1);
      c = B.transpose() * v;
    } else {
      for (Index i = 0; i < p; ++i) c[i] = rng.uniform(-1, 1);
    }
    const auto objective = [&](const Vector& w) { return 0.5 * w.dot(Q * w) - c.dot(w); };
    const Matrix Q_lower = Q.triangularView<Eigen::Lower>();
    if (!solver.solve(Q_lower, c, y, 1e-7)) {
      ++refused;
      EXPECT_GE(y.minCoeff(), 0.0);
      EXPECT_LE(objective(y), 1e-14) << "seed " << seed;  // the start y = 0 has objective 0
      continue;
    }
    ++solved;
    const Vector gradient = Q * y - c;
    const double tol = 1e-8 * (1 + c.lpNorm<Eigen::Infinity>()) * (1 + Q.norm());
    Index free_rows = 0;
    for (Index r = 0; r < p; ++r) {
      EXPECT_GE(y[r], 0.0);
      if (y[r] > 0) EXPECT_NEAR(gradient[r], 0.0, tol) << "seed " << seed << " r " << r;
      else EXPECT_GE(gradient[r], -tol) << "seed " << seed << " r " << r;
      free_rows += y[r] > 0;
    }
    EXPECT_LE(free_rows, rank) << "seed " << seed;  // the rows with y > 0 are independent
    dependent_rows_at_zero += free_rows < p;
  }
  EXPECT_EQ(solved + refused, 60);
  EXPECT_GT(solved, 30);
  EXPECT_GT(dependent_rows_at_zero, 20);
}

TEST(QpRows, FullChecksThatSkipRowsFindEveryPeakACompleteEvaluationFinds) {
  using qp_detail::Constraint;
  using qp_detail::RowCandidates;
  const Index n = 60, quantities = 3, steps = 200, m = quantities * steps;
  Rng rng(21, 0);
  std::vector<Matrix> rows(2, Matrix(m, n));
  std::vector<RowBlock> blocks;
  Vector z = Vector::Zero(n);
  for (auto& C : rows) {
    // Smooth in time (neighbouring steps nearly parallel, as lifted sensitivities are).
    for (Index q = 0; q < quantities; ++q)
      for (Index j = 0; j < n; ++j) {
        const double a = rng.uniform(-1, 1), w = rng.uniform(0.01, 0.1);
        for (Index t = 0; t < steps; ++t) C(t * quantities + q, j) = a * std::sin(w * t + j);
      }
    Vector hi = Vector::Constant(m, 1.0), lo = Vector::Constant(m, -1.0);
    blocks.push_back(RowBlock{&C, lo, hi, quantities});
  }
  const double tol = 1e-9;
  const auto none = [](int, Index) { return false; };
  RowCandidates skipping, complete;
  skipping.begin(blocks, n);
  int checks = 0, violated_checks = 0;
  for (int k = 0; k < 60; ++k) {
    const double size = k % 10 == 9 ? 0.3 : k % 3 == 0 ? 0.02 : 0.002;
    for (Index j = 0; j < n; ++j) z[j] += size * rng.uniform(-1, 1);
    const bool clean = skipping.full_check(z, tol, none);
    complete.begin(blocks, n);  // no reference point: every row is evaluated
    ASSERT_EQ(clean, complete.full_check(z, tol, none)) << "check " << k;
    ++checks;
    violated_checks += !clean;
    double largest = 0;  // max(0, largest violation), every row evaluated
    for (const RowBlock& blk : blocks) {
      const Vector cz = *blk.rows * z;
      largest = std::max({largest, (cz - blk.hi).maxCoeff(), (blk.lo - cz).maxCoeff()});
    }
    EXPECT_NEAR(skipping.max_violation(z), largest, 1e-12) << "check " << k;
    for (int b = 0; b < 2; ++b)
      for (Index r = 0; r < m; ++r) {
        const auto only_r = [b, r](int bb, Index rr) { return bb != b || rr != r; };
        double best_complete = 0, best_skipping = 0;
        Constraint c{};
        const bool peak = complete.most_violated(z, tol, only_r, best_complete, c);
        // A peak found by the complete evaluation is a candidate of the skipping one too (which
        // may also keep violated candidates of earlier checks).
        if (peak) {
          ASSERT_TRUE(skipping.most_violated(z, tol, only_r, best_skipping, c))
              << "check " << k << ", block " << b << ", row " << r;
        }
      }
  }
  EXPECT_EQ(checks, 60);
  EXPECT_GT(violated_checks, 10);  // the path crosses the bounds
}
