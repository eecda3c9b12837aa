// Lifted sensitivities (spec §5): the prediction X + M_θ θ̂ + M_x0 x̂0 against actual rollouts of
// the model itself; the error must be second order in the perturbation.
#include <gtest/gtest.h>

#include "finite_difference.hpp"

#include "double_integrator.hpp"
#include "hygipo/lifted.hpp"
#include "hygipo/quadcopter/benchmark.hpp"
#include "lifted_kernel.hpp"

namespace {
using namespace hygipo;

SensitivityRows all_rows(int n, int m) {
  SensitivityRows r;
  for (int i = 0; i < n; ++i) r.cost_states.push_back(i), r.constraint_states.push_back(i);
  for (int i = 0; i < m; ++i) r.constraint_inputs.push_back(i);
  return r;
}

/// Stacks x_1 … x_N (state rows) and u_0 … u_{N−1} of a trajectory, in the lifted row order.
Vector stacked_states(const Trajectory& t) {
  return Eigen::Map<const Vector>(t.states.data() + t.states.rows(), t.states.size() - t.states.rows());
}
Vector stacked_inputs(const Trajectory& t) {
  return Eigen::Map<const Vector>(t.inputs.data(), t.inputs.size());
}

struct PredictionErrors {
  double state, input;
};

/// |actual − (measured + first-order prediction)|∞ for a step h along (dθ, dx0).
PredictionErrors prediction_error(const NominalModel& model, const Policy& policy,
                                  const Vector& theta, const Vector& x0, const Vector& ref,
                                  int N, const Vector& dtheta, const Vector& dx0, double h,
                                  double* first_order_size = nullptr) {
  ModelRealSystem sys(std::shared_ptr<const NominalModel>(std::shared_ptr<const NominalModel>{}, &model));
  const Trajectory base = sys.rollout(policy, theta, x0, ref, N);
  Linearizer lin(model, policy, all_rows(model.state_dim(), model.input_dim()));
  LinearizationWorkspace ws(model, policy);
  LiftedSensitivities L;
  Matrix residuals;
  lin.compute(base, theta, ws, L, residuals);
  const Trajectory moved = sys.rollout(policy, theta + h * dtheta, x0 + h * dx0, ref, N);
  const Vector dX = L.cost_theta * (h * dtheta) + L.cost_x0 * (h * dx0);
  const Vector dU = L.input_theta * (h * dtheta) + L.input_x0 * (h * dx0);
  // The constraint rows were asked for the same components: they must equal the cost rows.
  EXPECT_EQ(L.cost_theta, L.constraint_theta);
  if (first_order_size) *first_order_size = dX.lpNorm<Eigen::Infinity>();
  return {(stacked_states(moved) - stacked_states(base) - dX).lpNorm<Eigen::Infinity>(),
          (stacked_inputs(moved) - stacked_inputs(base) - dU).lpNorm<Eigen::Infinity>()};
}

void expect_second_order(const NominalModel& model, const Policy& policy, const Vector& theta,
                         const Vector& x0, const Vector& ref, int N, const Vector& dtheta,
                         const Vector& dx0, double h) {
  double size = 0;
  const PredictionErrors e1 = prediction_error(model, policy, theta, x0, ref, N, dtheta, dx0, h, &size);
  const PredictionErrors e2 = prediction_error(model, policy, theta, x0, ref, N, dtheta, dx0, h / 2);
  EXPECT_GT(size, 1e-3);                // the perturbation really moves the trajectory
  EXPECT_LT(e1.state, 0.05 * size);     // and first order explains most of it
  // Halving the step quarters the error (ratio 4 for a second-order remainder).
  EXPECT_GT(e1.state / e2.state, 3.0);
  EXPECT_LT(e1.state / e2.state, 5.0);
  EXPECT_GT(e1.input / e2.input, 3.0);
  EXPECT_LT(e1.input / e2.input, 5.0);
}

TEST(LiftedSensitivities, QuadcopterPredictionIsSecondOrderAccurate) {
  const quad::Benchmark b = quad::make_benchmark(quad::BenchmarkConfig{});
  Rng rng(0, 0);
  const Vector theta = b.policy->initial_parameters(rng) * 2.0;
  Vector dtheta(b.policy->num_params());
  for (Index i = 0; i < dtheta.size(); ++i) dtheta[i] = rng.uniform(-1, 1);
  const Vector ref = quad::waypoint_reference({0.6, 0.4, 0.8});
  expect_second_order(*b.nominal, *b.policy, theta, b.task.initial_state, ref, 100, dtheta,
                      Vector::Zero(18), 4e-4);
}

TEST(LiftedSensitivities, QuadcopterStartStateTermPredicts) {
  const quad::Benchmark b = quad::make_benchmark(quad::BenchmarkConfig{});
  Rng rng(1, 0);
  const Vector theta = b.policy->initial_parameters(rng) * 2.0;
  Vector dx0 = Vector::Zero(18);
  dx0.head(3) << 1.0, -0.5, 0.8;   // start position offset
  dx0.segment(12, 3) << 0.5, 0.2, -0.3;  // start velocity offset
  const Vector ref = quad::waypoint_reference({0.3, 0.8, 0.6});
  expect_second_order(*b.nominal, *b.policy, theta, b.task.initial_state, ref, 100,
                      Vector::Zero(b.policy->num_params()), dx0, 1e-3);
}

// The hardware protocol: 50 Hz commands over the 200 Hz controller (4 substeps, command held),
// N = 100 command steps from a start hover at (0, 0, 0.5) that the real rollouts miss.
TEST(LiftedSensitivities, CommandRateModelPredictsThetaAndStartStateTerms) {
  quad::BenchmarkConfig cfg;
  cfg.command_substeps = 4;
  cfg.task.horizon = 100;
  cfg.task.start_position = {0.0, 0.0, 0.5};
  const quad::Benchmark b = quad::make_benchmark(cfg);
  EXPECT_DOUBLE_EQ(b.command_period, 0.02);
  Rng rng(3, 0);
  const Vector theta = b.policy->initial_parameters(rng) * 2.0;
  Vector dtheta(b.policy->num_params());
  for (Index i = 0; i < dtheta.size(); ++i) dtheta[i] = rng.uniform(-1, 1);
  Vector dx0 = Vector::Zero(18);
  dx0.head(3) << 0.05, -0.04, 0.03;     // mocap-sized start offsets
  dx0.segment(12, 3) << 0.1, 0.05, -0.08;
  const Vector ref = quad::waypoint_reference({0.5, 0.7, 0.8});
  expect_second_order(*b.nominal, *b.policy, theta, b.task.initial_state, ref, 100, dtheta,
                      Vector::Zero(18), 4e-4);
  expect_second_order(*b.nominal, *b.policy, theta, b.task.initial_state, ref, 100,
                      Vector::Zero(b.policy->num_params()), dx0, 1e-2);
}

// f_A with the one-period command delay (state augmented by the pending command).
TEST(LiftedSensitivities, GenericSystemPredictionIsSecondOrderAccurate) {
  const test_systems::DoubleIntegratorModel model(test_systems::DoubleIntegrator{});
  const auto policy = test_systems::double_integrator_policy();
  Rng rng(2, 0);
  const Vector theta = policy->initial_parameters(rng) * 3.0;
  Vector dtheta(policy->num_params()), dx0(4);
  for (Index i = 0; i < dtheta.size(); ++i) dtheta[i] = rng.uniform(-1, 1);
  dx0 << 0.3, -0.2, 0.1, 0.4;
  const Vector ref = (Vector(4) << 1.0, 0.5, 0, 0).finished();
  expect_second_order(model, *policy, theta, Vector::Zero(4), ref, 40, dtheta, dx0, 1e-2);
}

}  // namespace

namespace {
using namespace hygipo;

/// Largest |blocked − reference| over the lifted matrices, relative to the largest entry.
double kernel_difference(const NominalModel& model, const Policy& policy, const SensitivityRows& rows,
                         const Trajectory& traj, const Vector& theta, bool* blocked_used) {
  LiftedSensitivities Lb, Lr;
  Matrix db, dr;
  const Linearizer blocked(model, policy, rows, RecursionKernel::blocked);
  const Linearizer reference(model, policy, rows, RecursionKernel::reference);
  *blocked_used = blocked.uses_blocked_kernel();
  EXPECT_FALSE(reference.uses_blocked_kernel());
  LinearizationWorkspace wb(model, policy), wr(model, policy);
  // Twice on the same workspace: the second call must not depend on what the first left.
  blocked.compute(traj, theta, wb, Lb, db);
  blocked.compute(traj, theta, wb, Lb, db);
  reference.compute(traj, theta, wr, Lr, dr);
  EXPECT_EQ(db, dr);  // the residuals do not involve the recursion
  double diff = 0, scale = 0;
  const Matrix* pairs[][2] = {{&Lb.cost_theta, &Lr.cost_theta}, {&Lb.constraint_theta, &Lr.constraint_theta},
                              {&Lb.input_theta, &Lr.input_theta}, {&Lb.cost_x0, &Lr.cost_x0},
                              {&Lb.constraint_x0, &Lr.constraint_x0}, {&Lb.input_x0, &Lr.input_x0}};
  for (const auto& p : pairs) {
    EXPECT_EQ(p[0]->rows(), p[1]->rows());
    EXPECT_EQ(p[0]->cols(), p[1]->cols());
    if (p[1]->size() == 0) continue;
    diff = std::max(diff, (*p[0] - *p[1]).lpNorm<Eigen::Infinity>());
    scale = std::max(scale, p[1]->lpNorm<Eigen::Infinity>());
  }
  EXPECT_GT(scale, 0.0);
  return diff / scale;
}

// The blocked kernel and the reference products compute the same sums in another order.
TEST(LiftedSensitivities, BlockedKernelMatchesReferenceProducts) {
  const quad::Benchmark b = quad::make_benchmark(quad::BenchmarkConfig{});
  Rng rng(4, 0);
  const Vector theta = b.policy->initial_parameters(rng) * 2.0;
  ModelRealSystem sys(b.nominal);
  const Trajectory traj =
      sys.rollout(*b.policy, theta, b.task.initial_state, quad::waypoint_reference({0.6, 0.4, 0.8}), 150);
  bool used = false;
  // All rows (n + |in| = 22 rows: three packets of 8 or six of 4 … the widest case of the task),
  // the task's own rows, and a selection with repeated and unordered components.
  SensitivityRows odd;
  odd.cost_states = {5, 0, 17, 0};
  odd.constraint_states = {};
  odd.constraint_inputs = {2, 0};
  for (const SensitivityRows& rows : {all_rows(18, b.nominal->input_dim()),
                                      SensitivityRows::for_task(b.task), odd}) {
    EXPECT_LT(kernel_difference(*b.nominal, *b.policy, rows, traj, theta, &used), 1e-12);
  }
#if defined(__AVX512F__) || (defined(__AVX2__) && defined(__FMA__))
  EXPECT_TRUE(used);
#endif
  // A small system: n + |in| = 6 rows, one or two packets.
  const test_systems::DoubleIntegratorModel model(test_systems::DoubleIntegrator{});
  const auto policy = test_systems::double_integrator_policy();
  const Vector th = policy->initial_parameters(rng) * 3.0;
  ModelRealSystem di(std::shared_ptr<const NominalModel>(std::shared_ptr<const NominalModel>{}, &model));
  const Trajectory t2 = di.rollout(*policy, th, Vector::Zero(4), (Vector(4) << 1.0, 0.5, 0, 0).finished(), 37);
  EXPECT_LT(kernel_difference(model, *policy, all_rows(4, model.input_dim()), t2, th, &used), 1e-12);
}

}  // namespace

namespace {
using namespace hygipo;

// The kernel alone against a plain product, for every row count it takes (1 … 32 rows, all
// packet counts and column-block remainders of this build's ISA), with the padding rows of C
// zero as the linearizer keeps them; rows beyond 32 are refused. The padding rows stay zero.
TEST(LiftedKernel, EveryRowCountMatchesAPlainProduct) {
  EXPECT_EQ(detail::blocked_lifted_rows(33), 0);
  EXPECT_EQ(detail::blocked_lifted_rows(0), 0);
  if (!detail::kBlockedLiftedKernel) GTEST_SKIP() << "built without AVX2+FMA or AVX-512";
  Rng rng(5, 0);
  for (int R = 1; R <= 32; ++R) {
    for (int m : {1, 4}) {
      const int n = std::max(1, R - 2);
      const Index rows = detail::blocked_lifted_rows(R);
      ASSERT_GE(rows, R);
      ASSERT_EQ(rows % detail::Packet::width, 0);
      const Index k = 37;  // not a multiple of any column block
      Matrix C = Matrix::Zero(rows, n + m), X = Matrix::Zero(rows, k), H(m, k);
      for (Index i = 0; i < R; ++i)
        for (Index j = 0; j < n + m; ++j) C(i, j) = rng.uniform(-1, 1);
      for (Index i = 0; i < n; ++i)
        for (Index j = 0; j < k; ++j) X(i, j) = rng.uniform(-1, 1);
      for (Index i = 0; i < m; ++i)
        for (Index j = 0; j < k; ++j) H(i, j) = rng.uniform(-1, 1);
      Matrix input(n + m, k);
      input << X.topRows(n), H;
      const Matrix expected = C * input;
      // All rows computed (used rows = rows), as the reference for the kernel told of R.
      Matrix X_all_rows = X;
      detail::lifted_columns(rows, rows, C.data(), n, m, X_all_rows.data(), H.data(), 0, k);
      // Two calls over a split column range: the kernel must touch only its columns.
      detail::lifted_columns(rows, R, C.data(), n, m, X.data(), H.data(), 0, 11);
      detail::lifted_columns(rows, R, C.data(), n, m, X.data(), H.data(), 11, k);
      EXPECT_LT((X - expected).cwiseAbs().maxCoeff(), 1e-14 * (n + m)) << "R = " << R << ", m = " << m;
      // Told that only R rows are used (a half last packet with AVX-512 when R ends in its
      // first half), it computes those rows bitwise as before and leaves the padding zero.
      EXPECT_EQ(X.topRows(R), X_all_rows.topRows(R)) << "R = " << R << ", m = " << m;
      EXPECT_TRUE(X.bottomRows(rows - R).isZero(0.0)) << "R = " << R << ", m = " << m;
    }
  }
}

}  // namespace
