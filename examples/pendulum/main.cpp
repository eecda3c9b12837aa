// HyGIPO on a torque-limited pendulum, built against the installed hygipo package.
//
// Task: from rest hanging down (φ = 0), swing to the target angle φ_ref (|φ_ref| ∈ [0.3, 1.0]
// rad) within T = 2 s and hold it there. The nominal model f_A is a rigid pendulum with viscous
// damping; the "real" system is the same template with a heavier, longer pendulum, more damping
// and Coulomb friction the nominal model lacks. HyGIPO learns an MLP policy from rollouts of the
// real system using the nominal model's gradients.
//
// Usage: pendulum [--updates K] [--seed S] [--out DIR]
//   Prints the mean test terminal distance |φ_N − φ_ref| after each update; with --out, writes
//   DIR/policy.json (hygipo-policy file) and DIR/metrics.csv. Exit status 0 only when the final
//   test distance is below a quarter of the initial one (seed 1: 0.62 → 0.02 rad in 10 updates).
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "hygipo/autodiff_model.hpp"
#include "hygipo/experiment.hpp"
#include "hygipo/io.hpp"
#include "hygipo/mlp_policy.hpp"
#include "hygipo/model_system.hpp"
#include "hygipo/policy_file.hpp"
#include "hygipo/run_output.hpp"

namespace {

using hygipo::Vector;

/// Pendulum, point mass m at distance l from a motor-driven pivot, angle φ from hanging down.
///   m l² φ̈ = τ − m g l sin φ − b φ̇ − c tanh(φ̇ / ω_c),   τ = τ_max tanh(u / τ_max)
/// The motor saturates smoothly at τ_max (so ∂τ/∂u stays informative); the Coulomb term is a
/// smooth sign with velocity scale ω_c. Integrated with semi-implicit Euler, `substeps` per
/// control period dt. One template serves double (values) and hygipo::Dual (Jacobians).
struct Pendulum {
  static constexpr int kStateDim = 2;  // [φ (rad), φ̇ (rad/s)]
  static constexpr int kInputDim = 1;  // torque command u (N·m)
  double mass = 1.0;       // kg
  double length = 0.5;     // m
  double damping = 0.05;   // b, N·m·s/rad
  double coulomb = 0.0;    // c, N·m
  double max_torque = 6.0; // τ_max, N·m
  double dt = 0.04;        // s, control period
  int substeps = 4;

  template <class T>
  Eigen::Matrix<T, 2, 1> step(const Eigen::Matrix<T, 2, 1>& x,
                              const Eigen::Matrix<T, 1, 1>& u) const {
    using std::sin;
    using std::tanh;
    constexpr double g = 9.81;  // m/s²
    constexpr double coulomb_velocity = 0.05;  // ω_c, rad/s
    const double inertia = mass * length * length;  // kg·m²
    const double h = dt / substeps;
    const T torque = max_torque * tanh(u[0] / max_torque);
    T phi = x[0], omega = x[1];
    for (int k = 0; k < substeps; ++k) {
      const T friction = damping * omega + coulomb * tanh(omega / coulomb_velocity);
      const T accel = (torque - (mass * g * length) * sin(phi) - friction) / inertia;
      omega = omega + h * accel;
      phi = phi + h * omega;
    }
    Eigen::Matrix<T, 2, 1> y;
    y << phi, omega;
    return y;
  }
};

using PendulumModel = hygipo::AutoDiffModel<Pendulum>;

/// Target angles φ_ref = s·a with a ~ U(lo, hi) and the sign s = ±1 equally likely; the target
/// velocity is 0. spread() gives ±lo, ±(lo+hi)/2, ±hi for the output regularization.
class TargetAngleSampler final : public hygipo::ReferenceSampler {
 public:
  TargetAngleSampler(double lo, double hi) : lo_(lo), hi_(hi) {}
  Vector sample(hygipo::Rng& rng) const override {
    const double a = rng.uniform(lo_, hi_);
    return (Vector(2) << (rng.uniform() < 0.5 ? -a : a), 0.0).finished();
  }
  std::vector<Vector> spread() const override {
    std::vector<Vector> pts;
    for (double a : {lo_, 0.5 * (lo_ + hi_), hi_})
      for (double s : {-1.0, 1.0}) pts.push_back((Vector(2) << s * a, 0.0).finished());
    return pts;
  }

 private:
  double lo_, hi_;
};

hygipo::TaskSpec swing_task() {
  const double inf = std::numeric_limits<double>::infinity();
  hygipo::TaskSpec t;
  t.horizon = 50;  // 50 × 0.04 s = 2 s
  t.initial_state = Vector::Zero(2);
  // Cost Σ (φ_t − φ_ref)² + 100 (φ_N − φ_ref)² (rad²); the velocity enters only via the bound.
  t.running_weight = (Vector(2) << 1.0, 0.0).finished();
  t.terminal_weight = (Vector(2) << 100.0, 0.0).finished();
  t.state_lower = (Vector(2) << -inf, -8.0).finished();  // |φ̇| ≤ 8 rad/s
  t.state_upper = (Vector(2) << inf, 8.0).finished();
  t.input_lower = Vector::Constant(1, -12.0);  // command |u| ≤ 12 N·m (2 τ_max)
  t.input_upper = Vector::Constant(1, 12.0);
  return t;
}

struct Options {
  int updates = 10;
  std::uint64_t seed = 1;
  std::string out;
};

Options parse(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (i + 1 < argc && a == "--updates") o.updates = std::atoi(argv[++i]);
    else if (i + 1 < argc && a == "--seed") o.seed = std::strtoull(argv[++i], nullptr, 10);
    else if (i + 1 < argc && a == "--out") o.out = argv[++i];
    else {
      std::fprintf(stderr, "usage: %s [--updates K] [--seed S] [--out DIR]\n", argv[0]);
      std::exit(2);
    }
  }
  if (o.updates < 1) {
    std::fprintf(stderr, "--updates must be at least 1\n");
    std::exit(2);
  }
  return o;
}

}  // namespace

int main(int argc, char** argv) {
  const Options opt = parse(argc, argv);

  auto nominal = std::make_shared<PendulumModel>(Pendulum{});
  Pendulum real_params;
  real_params.mass = 1.15;     // +15 %
  real_params.length = 0.55;   // +10 %: gravity torque m g l +27 %, inertia m l² +39 %
  real_params.damping = 0.15;
  real_params.coulomb = 0.2;   // absent from f_A
  auto real = std::make_shared<hygipo::ModelRealSystem>(std::make_shared<PendulumModel>(real_params));

  // Input [φ, φ̇, φ_ref] → 16 tanh units → torque command.
  auto policy = std::make_shared<hygipo::MlpPolicy>(std::vector<int>{3, 16, 1}, 2, 2,
                                                    std::vector<int>{0});
  auto sampler = std::make_shared<TargetAngleSampler>(0.3, 1.0);
  const hygipo::TaskSpec task = swing_task();

  hygipo::LearnerSettings learner;
  learner.trust_region.initial_radius = 0.05;
  learner.trust_region.max_radius = 0.2;
  hygipo::TrialSettings trial;
  trial.updates = opt.updates;
  trial.batch_size = 4;
  trial.test_references = 20;

  hygipo::TrialRunner runner(nominal, policy, real, task, sampler, learner, trial);
  hygipo::TrialState state = hygipo::initial_trial_state(
      0, opt.seed, *policy, *sampler, trial.test_references, learner.trust_region);
  std::printf("%7s %8s %14s %12s  %s\n", "update", "rollouts", "terminal [rad]", "test cost",
              "step");
  runner.run(state, [](const hygipo::TrialState& s, const std::vector<hygipo::Trajectory>&) {
    const hygipo::IterationMetrics& m = s.history.back();
    const std::string step =
        m.update == 0 ? "-" : std::string(hygipo::to_string(m.update_summary.outcome));
    std::printf("%7d %8d %14.4f %12.3f  %s\n", m.update, m.samples, m.terminal_mean, m.test_cost,
                step.c_str());
    std::fflush(stdout);
  });

  if (!opt.out.empty()) {
    std::filesystem::create_directories(opt.out);
    hygipo::write_policy_file(opt.out + "/policy.json", *policy, state.theta);
    hygipo::write_text_file_atomic(opt.out + "/metrics.csv", hygipo::io::metrics_csv(state));
  }

  const double first = state.history.front().terminal_mean;
  const double last = state.history.back().terminal_mean;
  if (state.finished() && !state.stop_message().empty())
    std::printf("trial stopped: %s\n", state.stop_message().c_str());
  const bool learned = std::isfinite(last) && last < 0.25 * first;
  std::printf("terminal distance %.4f -> %.4f rad: %s\n", first, last,
              learned ? "learned" : "NOT learned (expected below a quarter of the initial distance)");
  return learned ? 0 : 1;
}
