// Quadcopter dynamics (spec §1–2): AD Jacobians against finite differences, AD values against
// double values, hover equilibrium, rotation drift, the do-nothing baseline.
#include <gtest/gtest.h>

#include "finite_difference.hpp"

#include <Eigen/Geometry>

#include "hygipo/quadcopter/benchmark.hpp"

namespace {
using namespace hygipo;
using namespace hygipo::quad;
using State = Eigen::Matrix<double, 18, 1>;

/// A state with a random rotation (via the exponential of a random axis-angle), velocity and
/// body rate.
State random_state(Rng& rng, double speed, double rate) {
  State x = hover_state({rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0, 1)});
  Eigen::Vector3d axis(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1));
  const double angle = rng.uniform(0, 0.8);
  const Eigen::Matrix3d R = Eigen::AngleAxisd(angle, axis.normalized()).toRotationMatrix();
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) x[3 + 3 * i + j] = R(i, j);
  for (int i = 0; i < 3; ++i) x[12 + i] = rng.uniform(-speed, speed);
  for (int i = 0; i < 3; ++i) x[15 + i] = rng.uniform(-rate, rate);
  return x;
}

/// A model's A, B at (x, u) against central differences, column by column (relative 1e-6), and
/// linearize()'s x_next against step() (to roundoff).
void expect_jacobians_match(const NominalModel& model, const Vector& x, const Vector& u,
                            int trial) {
  const Index n = x.size(), m = u.size();
  Vector xn(n), xs(n);
  Matrix A(n, n), B(n, m);
  model.linearize(x, u, xn, A, B);
  model.step(x, u, xs);
  EXPECT_LT((xs - xn).lpNorm<Eigen::Infinity>(), 1e-13);  // dual and double paths: roundoff
  const Matrix fd_x = test_support::central_difference(
      [&](const Vector& a, Vector& out) { model.step(a, u, out); }, x, n);
  const Matrix fd_u = test_support::central_difference(
      [&](const Vector& a, Vector& out) { model.step(x, a, out); }, u, n);
  for (Index j = 0; j < n; ++j)
    EXPECT_LT((fd_x.col(j) - A.col(j)).lpNorm<Eigen::Infinity>(),
              1e-6 * (1 + A.col(j).lpNorm<Eigen::Infinity>()))
        << "state column " << j << " trial " << trial;
  for (Index j = 0; j < m; ++j)
    EXPECT_LT((fd_u.col(j) - B.col(j)).lpNorm<Eigen::Infinity>(),
              1e-6 * (1 + B.col(j).lpNorm<Eigen::Infinity>()))
        << "input column " << j << " trial " << trial;
}

TEST(QuadDynamics, JacobiansMatchCentralDifferences) {
  const QuadModel model(QuadDynamics{QuadParams{}});
  Rng rng(7, 0);
  for (int trial = 0; trial < 20; ++trial) {
    const Vector x = random_state(rng, 1.0, 3.0);
    Vector u(3);
    for (int i = 0; i < 3; ++i) u[i] = rng.uniform(-1.5, 1.5);
    expect_jacobians_match(model, x, u, trial);
  }
}

/// Controller parameters with a thrust limit that random commands reach, under either
/// saturation rule.
QuadParams low_thrust_margin(bool vertical_first) {
  QuadParams p;
  p.controller.max_thrust_factor = 1.45;
  p.controller.vertical_first = vertical_first;
  return p;
}

// The vertical-first branch (|F_des| > F_max) and its F_z ≥ F_max corner have exact AD
// derivatives too; the branch must be exercised, not just present.
TEST(QuadDynamics, VerticalFirstSaturationJacobiansMatchCentralDifferences) {
  const QuadParams params = low_thrust_margin(true);
  const QuadModel model(QuadDynamics{params});
  Rng rng(5, 0);
  int saturated = 0;
  for (int trial = 0; trial < 30; ++trial) {
    const State x = random_state(rng, 1.0, 3.0);
    Vector u(3);
    for (int i = 0; i < 3; ++i) u[i] = rng.uniform(-1.9, 1.9);
    const AttitudeSetpoint<double> vertical_first = mellinger_setpoint<double>(params.controller, 9.81, x, u);
    const AttitudeSetpoint<double> spec =
        mellinger_setpoint<double>(low_thrust_margin(false).controller, 9.81, x, u);
    saturated += (vertical_first.attitude - spec.attitude).norm() > 1e-9;
    expect_jacobians_match(model, x, u, trial);
  }
  EXPECT_GE(saturated, 10);
}

// At a horizontal demand beyond the thrust limit the spec's rule keeps the desired direction
// (a tilt at which F_max no longer carries m_c g); vertical-first keeps F_z = m_c g, so the
// desired tilt is acos(m_c g / F_max) and |F_des| = F_max along the same horizontal direction.
// A vertical demand beyond F_max gives a level setpoint.
TEST(QuadDynamics, VerticalFirstKeepsTheVerticalForceAndLimitsTheTilt) {
  const State x = hover_state({0, 0, 0.5});
  Vector u(3);
  u << 2.0, 0.0, 0.0;  // F_h = 0.4 N against m_c g = 0.265 N, F_max = 0.384 N
  const QuadParams spec = low_thrust_margin(false), vertical = low_thrust_margin(true);
  const double mg = spec.controller.mass * 9.81, f_max = 1.45 * mg;
  const Eigen::Vector3d z_spec = mellinger_setpoint<double>(spec.controller, 9.81, x, u).attitude.col(2);
  const Eigen::Vector3d z_vert = mellinger_setpoint<double>(vertical.controller, 9.81, x, u).attitude.col(2);
  EXPECT_NEAR(z_spec.z(), mg / std::hypot(0.4, mg), 1e-12);
  EXPECT_LT(f_max * z_spec.z(), mg);  // clamped along F_des: loses altitude at that tilt
  EXPECT_NEAR(f_max * z_vert.z(), mg, 1e-12);
  EXPECT_GT(z_vert.x(), 0.0);
  EXPECT_NEAR(z_vert.y(), 0.0, 1e-15);
  // Flown at its own setpoint the thrust is F_max and its vertical part carries m_c g.
  State tilted = x;
  Eigen::Matrix3d R = mellinger_setpoint<double>(vertical.controller, 9.81, x, u).attitude;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) tilted[3 + 3 * i + j] = R(i, j);
  const AttitudeSetpoint<double> at_tilt = mellinger_setpoint<double>(vertical.controller, 9.81, tilted, u);
  EXPECT_NEAR(at_tilt.thrust, f_max, 1e-12);
  EXPECT_NEAR(at_tilt.thrust * R(2, 2), mg, 1e-12);
  // Vertical demand above F_max: level, full thrust.
  u << 0.5, 0.0, 2.0;  // F_z = m_c g + 1 N
  const AttitudeSetpoint<double> up = mellinger_setpoint<double>(vertical.controller, 9.81, x, u);
  EXPECT_NEAR((up.attitude.col(2) - Eigen::Vector3d::UnitZ()).norm(), 0.0, 1e-15);
  EXPECT_NEAR(up.thrust, f_max, 1e-15);
  // Below the limit both rules give the same setpoint.
  u << 0.3, -0.2, 0.1;
  EXPECT_EQ(mellinger_setpoint<double>(vertical.controller, 9.81, x, u).attitude,
            mellinger_setpoint<double>(spec.controller, 9.81, x, u).attitude);
}

TEST(QuadDynamics, AutodiffValueEqualsDoubleValue) {
  const QuadModel model(QuadDynamics{QuadParams{}});
  Rng rng(3, 0);
  for (int trial = 0; trial < 20; ++trial) {
    const State x = random_state(rng, 1.5, 5.0);
    Vector u(3);
    for (int i = 0; i < 3; ++i) u[i] = rng.uniform(-3, 3);  // includes the clamp
    Vector x1(18), x2(18);
    Matrix A(18, 18), B(18, 3);
    model.step(x, u, x1);
    model.linearize(x, u, x2, A, B);
    EXPECT_LT((x1 - x2).lpNorm<Eigen::Infinity>(), 1e-14);
  }
}

TEST(QuadDynamics, CommandClampHasZeroDerivative) {
  const QuadModel model(QuadDynamics{QuadParams{}});
  const State x = hover_state({0, 0, 0.5});
  Vector u(3);
  u << 2.5, 0.0, -0.3;  // x component beyond the ±2 m/s clamp
  Vector xn(18);
  Matrix A(18, 18), B(18, 3);
  model.linearize(x, u, xn, A, B);
  EXPECT_EQ(B.col(0).lpNorm<Eigen::Infinity>(), 0.0);
  EXPECT_GT(B.col(2).lpNorm<Eigen::Infinity>(), 0.0);
}

TEST(QuadDynamics, HoverIsEquilibriumOfNominalModel) {
  const QuadModel model(QuadDynamics{QuadParams{}});
  const State x = hover_state({0.3, -0.2, 0.1});
  Vector xn(18);
  model.step(x, Vector::Zero(3), xn);
  EXPECT_LT((xn - x).lpNorm<Eigen::Infinity>(), 1e-15);
  // With 20 % more mass the same command sinks (the benchmark's mismatch).
  QuadParams heavy;
  heavy.body.mass *= 1.2;
  const QuadModel real(QuadDynamics{heavy});
  real.step(x, Vector::Zero(3), xn);
  EXPECT_LT(xn[14], 0.0);
  const double expected_vz = -(1 - 1 / 1.2) * 9.81 * 0.005;  // before the velocity loop reacts
  EXPECT_NEAR(xn[14], expected_vz, 2e-4);
}

TEST(HeldInputModel, IsTheCompositionAndItsJacobiansMatchCentralDifferences) {
  auto base = std::make_shared<QuadModel>(QuadDynamics{QuadParams{}});
  const HeldInputModel model(base, 4);
  Rng rng(8, 0);
  for (int trial = 0; trial < 5; ++trial) {
    const State x = random_state(rng, 1.0, 3.0);
    Vector u(3);
    for (int i = 0; i < 3; ++i) u[i] = rng.uniform(-1.5, 1.5);
    Vector xn(18), a = x, b(18);
    Matrix A(18, 18), B(18, 3);
    model.linearize(x, u, xn, A, B);
    for (int k = 0; k < 4; ++k) {
      base->step(a, u, b);
      a = b;
    }
    Vector stepped(18);
    model.step(x, u, stepped);
    EXPECT_EQ(stepped, a);  // exactly four held steps
    EXPECT_LT((xn - a).lpNorm<Eigen::Infinity>(), 1e-12);  // the AD pass's value
    const Matrix fd_x = test_support::central_difference(
        [&](const Vector& xs, Vector& out) { model.step(xs, u, out); }, x, 18);
    const Matrix fd_u = test_support::central_difference(
        [&](const Vector& us, Vector& out) { model.step(x, us, out); }, u, 18);
    EXPECT_LT((fd_x - A).lpNorm<Eigen::Infinity>(), 1e-6 * (1 + A.lpNorm<Eigen::Infinity>()));
    EXPECT_LT((fd_u - B).lpNorm<Eigen::Infinity>(), 1e-6 * (1 + B.lpNorm<Eigen::Infinity>()));
  }
}

TEST(QuadDynamics, RotationStaysOrthonormalOver400AggressiveSteps) {
  QuadParams params;
  params.body.mass *= 1.2;
  params.body.inertia *= 0.8;
  const QuadModel model(QuadDynamics{params});
  Rng rng(11, 0);
  State x = hover_state({0, 0, 0.1});
  Vector xn(18), u(3);
  double worst = 0, max_rate = 0;
  for (int t = 0; t < 400; ++t) {
    // Bang-bang commands switching every 20 steps: aggressive attitude motion.
    if (t % 20 == 0)
      for (int i = 0; i < 3; ++i) u[i] = rng.uniform() < 0.5 ? -2.0 : 2.0;
    model.step(x, u, xn);
    x = xn;
    Eigen::Matrix3d R;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) R(i, j) = x[3 + 3 * i + j];
    worst = std::max(worst, (R.transpose() * R - Eigen::Matrix3d::Identity()).lpNorm<Eigen::Infinity>());
    max_rate = std::max(max_rate, x.segment<3>(15).lpNorm<Eigen::Infinity>());
  }
  EXPECT_GT(max_rate, 3.0);  // the motion really was aggressive
  EXPECT_LT(worst, 1e-4);
}

TEST(QuadBenchmark, DoingNothingSinksAboutOneMetreFromWaypoints) {
  const Benchmark b = make_benchmark(BenchmarkConfig{});
  EXPECT_EQ(b.policy->num_params(), 1859);
  const Vector theta = Vector::Zero(b.policy->num_params());
  Rng rng(0, 2);
  double mean = 0;
  for (int i = 0; i < 50; ++i) {
    const Trajectory tr = b.real->rollout(*b.policy, theta, b.task.initial_state,
                                          b.waypoints->sample(rng), b.task.horizon);
    mean += b.task.terminal_error(tr) / 50;
  }
  EXPECT_GT(mean, 0.8);
  EXPECT_LT(mean, 1.3);
}

TEST(QuadBenchmark, TiltBoundIsALowerBoundOnTheBodyZAxisVerticalComponent) {
  BenchmarkConfig c;
  const Benchmark none = make_benchmark(c);
  EXPECT_EQ(none.task.constrained_states().size(), 6u);  // v and ω only
  c.task.max_tilt = 0.5;
  const Benchmark tilted = make_benchmark(c);
  EXPECT_DOUBLE_EQ(tilted.task.state_lower[layout::kRotation + 8], std::cos(0.5));
  EXPECT_EQ(tilted.task.constrained_states().size(), 7u);
  // Hover (R = I) satisfies it; a body tilted by 0.6 rad about x does not.
  const Vector hover = tilted.task.initial_state;
  EXPECT_GE(hover[layout::kRotation + 8], tilted.task.state_lower[layout::kRotation + 8]);
  const Eigen::Matrix3d R = Eigen::AngleAxisd(0.6, Eigen::Vector3d::UnitX()).toRotationMatrix();
  EXPECT_LT(R(2, 2), tilted.task.state_lower[layout::kRotation + 8]);
}

// f_A with the motor lag (state [x, F_T, τ_B]): Jacobians against central differences, hover
// with the hover wrench an equilibrium, the wrench relaxing by e^{−h/τ} per step, and a lag
// much shorter than the step reproducing the plain model.

}  // namespace
