// A hardware-like simulated Crazyflie: the honest stand-in for the drone in the hardware
// protocol (paper Sec. VI, spec §8). The policy sees *measured* states at the command rate;
// between commands the onboard Mellinger controller runs at its own rate on the true state,
// its wrench goes through the X-frame mixer, per-motor thrust limits and first-order motor
// dynamics, and the rigid body is integrated at the physics rate. Every effect can be switched
// off; with all of them off (and rates equal) it reproduces the plain model at the command rate.
// Defaults and their sources: docs/hardware.md.
#pragma once

#include <Eigen/Core>
#include <memory>

#include "hygipo/interfaces.hpp"
#include "hygipo/quadcopter/dynamics.hpp"

namespace hygipo::quad {

struct HardwareSimSettings {
  double command_period = 0.02;     ///< s, policy commands (50 Hz)
  double controller_period = 0.002; ///< s, onboard controller (500 Hz)
  double physics_period = 0.001;    ///< s, RK4 integration of the rigid body

  bool motors = true;               ///< mixer, per-motor limits and motor lag (else the wrench acts directly)
  double max_motor_thrust = 0.15;   ///< N per motor
  double arm_length = 0.0397;       ///< m, centre to motor (X frame: a = L/√2)
  double yaw_torque_ratio = 0.006;  ///< m, km/kf (torque per thrust)
  double motor_time_constant = 0.065; ///< s, first-order lag of each motor's thrust (0: none)

  int latency_periods = 1;          ///< a command acts this many command periods late

  bool measurement_noise = true;
  double position_noise = 0.0005;   ///< m, std of mocap position
  double attitude_noise = 0.005;    ///< rad, std of mocap attitude (small rotation)
  double angular_rate_noise = 0.02; ///< rad/s, std of the gyro
  bool estimate_velocity = true;    ///< v from differenced mocap positions (else true v + noise)
  double velocity_filter = 0.5;     ///< weight of the newest difference (exponential filter)
  double velocity_noise = 0.01;     ///< m/s, std when not estimated

  double extra_mass = 0.002;        ///< kg, markers and their base
  double extra_inertia_scale = 1.05;///< inertia factor from the markers
  double mass_scale = 1.0;          ///< body mass = scale · nominal mass + extra_mass
  double inertia_scale = 1.0;       ///< body inertia = scale · extra_inertia_scale · nominal

  bool start_scatter = true;        ///< start state misses the requested hover
  double start_position_std = 0.02; ///< m
  double start_velocity_std = 0.02; ///< m/s
  double start_attitude_std = 0.02; ///< rad

  /// Throws InputError naming the violated rule (e.g. periods not integer multiples).
  void validate() const;
};

/// RealSystem for the hardware protocol. Rollouts with the same episode seed are identical; the
/// trainer derives the seed from the trial seed, the update and the rollout index.
class HardwareLikeSystem final : public RealSystem {
 public:
  HardwareLikeSystem(QuadParams nominal, HardwareSimSettings settings);
  Trajectory rollout(const Policy& policy, const Vector& theta, const Vector& x0,
                     const Vector& ref, int horizon) const override;
  Trajectory rollout_seeded(const Policy& policy, const Vector& theta, const Vector& x0,
                            const Vector& ref, int horizon, std::uint64_t seed) const override;
  const HardwareSimSettings& settings() const { return s_; }
  const QuadParams& true_params() const { return true_; }
  /// The true states of the last seeded rollout are not kept; this returns them for tests.
  Trajectory rollout_true(const Policy& policy, const Vector& theta, const Vector& x0,
                          const Vector& ref, int horizon, std::uint64_t seed,
                          Trajectory* measured) const;

 private:
  QuadParams controller_;  // the onboard controller's parameters (nominal)
  QuadParams true_;        // the flying vehicle
  HardwareSimSettings s_;
  Eigen::Matrix4d mix_;    // [F, τx, τy, τz] = mix_ · f
  Eigen::Matrix4d unmix_;
};

}  // namespace hygipo::quad
