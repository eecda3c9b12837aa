#include "hygipo/quadcopter/hardware_sim.hpp"

#include <Eigen/Geometry>
#include <cmath>
#include <deque>
#include <limits>

#include "hygipo/quadcopter/benchmark.hpp"
#include "hygipo/rng.hpp"

namespace hygipo::quad {

namespace {

/// Number of `fine` periods in `coarse` if it is a positive integer, else 0.
int ratio(double coarse, double fine) {
  const double r = coarse / fine;
  const long k = std::lround(r);
  return k >= 1 && std::abs(r - static_cast<double>(k)) < 1e-9 * r ? static_cast<int>(k) : 0;
}

double gaussian(Rng& rng) {
  // Box–Muller on the project's own generator (deterministic across platforms).
  const double u1 = std::max(rng.uniform(0.0, 1.0), 1e-300), u2 = rng.uniform(0.0, 1.0);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

using State = Eigen::Matrix<double, layout::kStateDim, 1>;

Eigen::Matrix3d small_rotation(const Eigen::Vector3d& phi) {
  const double a = phi.norm();
  if (a == 0) return Eigen::Matrix3d::Identity();
  return Eigen::AngleAxisd(a, phi / a).toRotationMatrix();
}

void set_rotation(State& x, const Eigen::Matrix3d& R) {
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) x[layout::kRotation + 3 * i + j] = R(i, j);
}

}  // namespace

void HardwareSimSettings::validate() const {
  BenchmarkConfig c;
  c.hardware = *this;
  check_config_ranges(c, {"hardware."});
  if (ratio(controller_period, physics_period) == 0)
    throw SettingError("hardware.controller_period", "must be an integer multiple of hardware.physics_period");
  if (ratio(command_period, controller_period) == 0)
    throw SettingError("hardware.command_period", "must be an integer multiple of hardware.controller_period");
}

HardwareLikeSystem::HardwareLikeSystem(QuadParams nominal, HardwareSimSettings settings)
    : controller_(nominal), true_(nominal), s_(settings) {
  s_.validate();
  true_.body.mass = nominal.body.mass * s_.mass_scale + s_.extra_mass;
  true_.body.inertia = nominal.body.inertia * (s_.inertia_scale * s_.extra_inertia_scale);
  true_.dt = s_.physics_period;
  controller_.dt = s_.controller_period;
  // X frame, motors 1…4 at (+a, −a), (−a, −a), (−a, +a), (+a, +a) in the body frame, spinning
  // alternately: τ = Σ r_i × (0, 0, f_i) + Σ s_i c f_i e3 with s = (−1, +1, −1, +1).
  const double a = s_.arm_length / std::sqrt(2.0), c = s_.yaw_torque_ratio;
  const double x[4] = {a, -a, -a, a}, y[4] = {-a, -a, a, a}, spin[4] = {-1, 1, -1, 1};
  for (int i = 0; i < 4; ++i) {
    mix_(0, i) = 1.0;
    mix_(1, i) = y[i];
    mix_(2, i) = -x[i];
    mix_(3, i) = spin[i] * c;
  }
  unmix_ = mix_.inverse();
}

Trajectory HardwareLikeSystem::rollout(const Policy& policy, const Vector& theta,
                                       const Vector& x0, const Vector& ref, int horizon) const {
  return rollout_seeded(policy, theta, x0, ref, horizon, 0);
}

Trajectory HardwareLikeSystem::rollout_seeded(const Policy& policy, const Vector& theta,
                                              const Vector& x0, const Vector& ref, int horizon,
                                              std::uint64_t seed) const {
  Trajectory measured;
  rollout_true(policy, theta, x0, ref, horizon, seed, &measured);
  return measured;
}

Trajectory HardwareLikeSystem::rollout_true(const Policy& policy, const Vector& theta,
                                            const Vector& x0, const Vector& ref, int horizon,
                                            std::uint64_t seed, Trajectory* measured_out) const {
  const int n = layout::kStateDim;
  const int control_steps = ratio(s_.command_period, s_.controller_period);
  const int physics_steps = ratio(s_.controller_period, s_.physics_period);
  Rng rng(seed, 7);  // stream 7: hardware-simulator effects
  const double g = true_.body.gravity;

  State x = x0;
  if (s_.start_scatter) {
    for (int i = 0; i < 3; ++i) x[layout::kPosition + i] += s_.start_position_std * gaussian(rng);
    for (int i = 0; i < 3; ++i) x[layout::kVelocity + i] += s_.start_velocity_std * gaussian(rng);
    Eigen::Vector3d phi;
    for (int i = 0; i < 3; ++i) phi[i] = s_.start_attitude_std * gaussian(rng);
    set_rotation(x, rotation_of<double>(x) * small_rotation(phi));
  }
  // Motors start at the thrusts that hold the true vehicle in hover.
  Eigen::Vector4d motor = Eigen::Vector4d::Constant(true_.body.mass * g / 4);
  const double lag = s_.motor_time_constant > 0
                         ? 1.0 - std::exp(-s_.physics_period / s_.motor_time_constant)
                         : 1.0;

  Trajectory truth, meas;
  truth.reference = meas.reference = ref;
  truth.states.resize(n, horizon + 1);
  meas.states.resize(n, horizon + 1);
  truth.inputs.resize(3, horizon);
  meas.inputs.resize(3, horizon);

  Eigen::Vector3d last_position = x.segment<3>(layout::kPosition);
  Eigen::Vector3d velocity_estimate = x.segment<3>(layout::kVelocity);
  auto measure = [&](const State& xt, bool first) {
    State y = xt;
    if (s_.measurement_noise) {
      for (int i = 0; i < 3; ++i) y[layout::kPosition + i] += s_.position_noise * gaussian(rng);
      Eigen::Vector3d phi;
      for (int i = 0; i < 3; ++i) phi[i] = s_.attitude_noise * gaussian(rng);
      set_rotation(y, rotation_of<double>(xt) * small_rotation(phi));
      for (int i = 0; i < 3; ++i) y[layout::kAngularRate + i] += s_.angular_rate_noise * gaussian(rng);
    }
    const Eigen::Vector3d p = y.segment<3>(layout::kPosition);
    if (s_.estimate_velocity) {
      if (!first)
        velocity_estimate = s_.velocity_filter * (p - last_position) / s_.command_period +
                            (1.0 - s_.velocity_filter) * velocity_estimate;
      y.segment<3>(layout::kVelocity) = velocity_estimate;
    } else if (s_.measurement_noise) {
      for (int i = 0; i < 3; ++i) y[layout::kVelocity + i] += s_.velocity_noise * gaussian(rng);
    }
    last_position = p;
    return y;
  };

  truth.states.col(0) = x;
  meas.states.col(0) = measure(x, true);
  auto data = policy.make_data();
  Vector u(3);
  std::deque<Eigen::Vector3d> pending;
  bool diverged = false;
  int t = 0;
  for (; t < horizon && !diverged; ++t) {
    policy.evaluate(meas.states.col(t), ref, theta, *data, u);
    meas.inputs.col(t) = u;
    pending.push_back(u);
    Eigen::Vector3d applied = Eigen::Vector3d::Zero();  // hover until the first command arrives
    if (static_cast<int>(pending.size()) > s_.latency_periods) {
      applied = pending.front();
      pending.pop_front();
    }
    truth.inputs.col(t) = applied;
    for (int c = 0; c < control_steps && !diverged; ++c) {
      // Onboard controller on the (true) state; its wrench is held for the controller period.
      const Wrench<double> w = mellinger<double>(controller_.controller, g, x, applied);
      Eigen::Vector4d command;
      if (s_.motors) {
        Eigen::Vector4d wrench(w.thrust, w.torque[0], w.torque[1], w.torque[2]);
        command = (unmix_ * wrench).cwiseMax(0.0).cwiseMin(s_.max_motor_thrust);
      }
      for (int k = 0; k < physics_steps; ++k) {
        Wrench<double> acting = w;
        if (s_.motors) {
          motor += lag * (command - motor);
          const Eigen::Vector4d wr = mix_ * motor;
          acting.thrust = wr[0];
          acting.torque = wr.tail<3>();
        }
        const double h = s_.physics_period;
        const State k1 = rigid_body_derivative<double>(true_.body, x, acting);
        const State k2 = rigid_body_derivative<double>(true_.body, State(x + 0.5 * h * k1), acting);
        const State k3 = rigid_body_derivative<double>(true_.body, State(x + 0.5 * h * k2), acting);
        const State k4 = rigid_body_derivative<double>(true_.body, State(x + h * k3), acting);
        x += (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
      }
      diverged = !x.allFinite() || x.lpNorm<Eigen::Infinity>() > 1e6;
    }
    truth.states.col(t + 1) = x;
    meas.states.col(t + 1) = measure(x, false);
  }
  if (diverged) {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    truth.states.rightCols(horizon + 1 - t).setConstant(nan);
    meas.states.rightCols(horizon + 1 - t).setConstant(nan);
    meas.inputs.rightCols(horizon - t).setConstant(nan);
    truth.inputs.rightCols(horizon - t).setConstant(nan);
  }
  if (measured_out) *measured_out = std::move(meas);
  return truth;
}

}  // namespace hygipo::quad
