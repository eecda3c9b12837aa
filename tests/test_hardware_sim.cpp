// The hardware-like simulated Crazyflie: with every effect off it is the plain model at the
// command rate; each effect does what it claims (latency delays, motors hold hover, noise has
// its standard deviation); rollouts are reproducible from their seed.
#include <gtest/gtest.h>

#include "hygipo/quadcopter/benchmark.hpp"
#include "hygipo/quadcopter/hardware_sim.hpp"
#include "hygipo/rng.hpp"

namespace {
using namespace hygipo;
using namespace hygipo::quad;

HardwareSimSettings everything_off() {
  HardwareSimSettings s;
  s.command_period = 0.02;
  s.controller_period = 0.005;
  s.physics_period = 0.005;
  s.motors = false;
  s.latency_periods = 0;
  s.measurement_noise = false;
  s.estimate_velocity = false;
  s.extra_mass = 0;
  s.extra_inertia_scale = 1;
  s.start_scatter = false;
  return s;
}

struct Scenario {
  Benchmark b;
  Vector theta, ref;
  Scenario() {
    BenchmarkConfig cfg;
    cfg.command_substeps = 4;
    cfg.task.horizon = 100;
    cfg.task.start_position = {0, 0, 0.5};
    cfg.real_mass_scale = cfg.real_inertia_scale = 1.0;
    b = make_benchmark(cfg);
    Rng rng(5, 0);
    theta = b.policy->initial_parameters(rng) * 1.5;
    ref = waypoint_reference({0.5, 0.7, 0.9});
  }
};

TEST(HardwareSim, WithEveryEffectOffItIsThePlainModelAtTheCommandRate) {
  Scenario s;
  const HardwareLikeSystem hw(QuadParams{}, everything_off());
  const Trajectory a = hw.rollout_seeded(*s.b.policy, s.theta, s.b.task.initial_state, s.ref, 100, 1);
  // b.real_model is f with nominal parameters composed over 4 held 5 ms steps.
  const Trajectory b = ModelRealSystem(s.b.real_model).rollout(*s.b.policy, s.theta,
                                                               s.b.task.initial_state, s.ref, 100);
  EXPECT_LT((a.states - b.states).lpNorm<Eigen::Infinity>(), 1e-12);
  EXPECT_LT((a.inputs - b.inputs).lpNorm<Eigen::Infinity>(), 1e-12);
}

TEST(HardwareSim, LatencyDelaysTheAppliedCommandByWholePeriods) {
  Scenario s;
  HardwareSimSettings set = everything_off();
  set.latency_periods = 2;
  const HardwareLikeSystem hw(QuadParams{}, set);
  Trajectory measured;
  const Trajectory truth = hw.rollout_true(*s.b.policy, s.theta, s.b.task.initial_state, s.ref,
                                           50, 3, &measured);
  EXPECT_EQ(truth.inputs.col(0), Eigen::Vector3d::Zero());  // hover until the first command acts
  EXPECT_EQ(truth.inputs.col(1), Eigen::Vector3d::Zero());
  for (int t = 2; t < 50; ++t) EXPECT_EQ(truth.inputs.col(t), measured.inputs.col(t - 2));
}

TEST(HardwareSim, MotorsWithLagAndLimitsHoldHover) {
  Scenario s;
  HardwareSimSettings set = everything_off();
  set.motors = true;
  set.controller_period = 0.002;
  set.physics_period = 0.001;
  const HardwareLikeSystem hw(QuadParams{}, set);
  const Vector zero_policy = Vector::Zero(s.theta.size());  // commands v = 0
  const Trajectory tr = hw.rollout_seeded(*s.b.policy, zero_policy, s.b.task.initial_state,
                                          s.ref, 100, 0);
  const Vector drift = tr.states.col(100) - s.b.task.initial_state;
  EXPECT_LT(drift.lpNorm<Eigen::Infinity>(), 1e-9);
}

TEST(HardwareSim, NoiseHasItsStandardDeviationAndSeedsReproduce) {
  Scenario s;
  HardwareSimSettings set = everything_off();
  set.measurement_noise = true;
  set.position_noise = 0.002;
  const HardwareLikeSystem hw(QuadParams{}, set);
  Trajectory measured;
  const Trajectory truth = hw.rollout_true(*s.b.policy, s.theta, s.b.task.initial_state, s.ref,
                                           100, 11, &measured);
  const Matrix err = measured.states.topRows(3) - truth.states.topRows(3);
  const double std = std::sqrt(err.squaredNorm() / static_cast<double>(err.size()));
  EXPECT_NEAR(std, 0.002, 0.0003);
  const Trajectory again = hw.rollout_seeded(*s.b.policy, s.theta, s.b.task.initial_state, s.ref, 100, 11);
  const Trajectory other = hw.rollout_seeded(*s.b.policy, s.theta, s.b.task.initial_state, s.ref, 100, 12);
  EXPECT_EQ(again.states, measured.states);
  EXPECT_NE(other.states, measured.states);
}

TEST(HardwareSim, StartScatterMissesTheRequestedHover) {
  Scenario s;
  HardwareSimSettings set = everything_off();
  set.start_scatter = true;
  const HardwareLikeSystem hw(QuadParams{}, set);
  const Trajectory a = hw.rollout_seeded(*s.b.policy, s.theta, s.b.task.initial_state, s.ref, 5, 1);
  const double miss = (a.states.col(0).head(3) - s.b.task.initial_state.head(3)).norm();
  EXPECT_GT(miss, 1e-4);
  EXPECT_LT(miss, 0.2);
}

// The simulator's onboard controller clamps commands where the learner's model f_A does (both
// use the nominal controller.command_limit), and it reports the commands the policy sent —
// what f_A clamps in the learner's model. Checked with commands well beyond the limit, for the
// default limit and another one (issue 10 #18).
TEST(HardwareSim, ClampsCommandsWhereTheNominalModelDoes) {
  for (const double limit : {2.0, 0.7}) {
    BenchmarkConfig cfg;
    cfg.command_substeps = 4;
    cfg.task.horizon = 60;
    cfg.task.start_position = {0, 0, 0.5};
    cfg.real_mass_scale = cfg.real_inertia_scale = 1.0;
    cfg.nominal.controller.command_limit = limit;
    const Benchmark b = make_benchmark(cfg);
    Rng rng(5, 0);
    const Vector theta = b.policy->initial_parameters(rng) * 25.0;  // saturating commands
    const Vector ref = waypoint_reference({0.5, 0.7, 0.9});
    const HardwareLikeSystem hw(cfg.nominal, everything_off());
    const Trajectory a = hw.rollout_seeded(*b.policy, theta, b.task.initial_state, ref, 60, 1);
    const Trajectory m = ModelRealSystem(b.real_model).rollout(*b.policy, theta, b.task.initial_state, ref, 60);
    ASSERT_GT(a.inputs.lpNorm<Eigen::Infinity>(), 1.5 * limit) << "the test needs saturated commands";
    EXPECT_LT((a.states - m.states).lpNorm<Eigen::Infinity>(), 1e-12) << limit;
    EXPECT_LT((a.inputs - m.inputs).lpNorm<Eigen::Infinity>(), 1e-12) << limit;
  }
}

TEST(HardwareSim, BadSettingsAreNamed) {
  HardwareSimSettings set;
  set.controller_period = 0.0015;  // not a multiple of 1 ms
  try {
    set.validate();
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("hardware.controller_period"), std::string::npos);
  }
}

}  // namespace
