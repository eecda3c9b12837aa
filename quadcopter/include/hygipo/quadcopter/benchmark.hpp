// The quadcopter waypoint benchmark (benchmark spec): configuration with the spec's defaults,
// its validated loading from JSON, and the construction of f_A, f_R, policy, task and samplers.
#pragma once

#include <limits>

#include <nlohmann/json.hpp>
#include <memory>
#include <string>

#include "hygipo/experiment.hpp"
#include "hygipo/external_system.hpp"
#include "hygipo/held_input_model.hpp"
#include "hygipo/quadcopter/hardware_sim.hpp"
#include "hygipo/mlp_policy.hpp"
#include "hygipo/model_system.hpp"
#include "hygipo/quadcopter/dynamics.hpp"

namespace hygipo::quad {

struct TaskConfig {
  int horizon = 400;                                   ///< N steps of dt
  Eigen::Vector3d start_position{0.0, 0.0, 0.1};       ///< hover start, m
  Eigen::Vector3d waypoint_low{0.0, 0.0, 0.1};         ///< waypoint box, m
  Eigen::Vector3d waypoint_high{1.0, 1.0, 1.1};
  Eigen::Vector3d test_waypoint_low{0.0, 0.0, 0.1};    ///< test waypoint box (default: the same)
  Eigen::Vector3d test_waypoint_high{1.0, 1.0, 1.1};
  /// Fixed training waypoints (hardware protocol); empty: sampled from the waypoint box.
  std::vector<Eigen::Vector3d> training_waypoints;
  double running_position_weight = 1.0;                ///< Q on p, 1/m²
  double terminal_position_weight = 1000.0;            ///< P on p, 1/m²
  double max_velocity = 1.5;                           ///< |v_i| bound, m/s (inf = none)
  double max_angular_rate = 4.0;                       ///< |ω_i| bound, rad/s (inf = none)
  /// Tilt bound, rad: the body z axis's world z component R₃₃ = cos(tilt) ≥ cos(max_tilt)
  /// (inf = none). With thrust at most F_max, altitude holds up to acos(m g / F_max).
  double max_tilt = std::numeric_limits<double>::infinity();
};

struct BenchmarkConfig {
  QuadParams nominal;              ///< f_A and the onboard controller
  double real_mass_scale = 1.2;    ///< f_R mass = scale · nominal mass
  double real_inertia_scale = 0.8; ///< f_R inertia = scale · nominal inertia
  /// Simulation steps per policy command (zero-order hold); 1 = the policy runs at 1/dt.
  int command_substeps = 1;
  /// "model": f_R is the plain model with the scales above; "hardware": HardwareLikeSystem;
  /// "external": another process over the hygipo-rollout protocol (docs/protocol.md).
  std::string real_system = "model";
  std::vector<std::string> external_command;  ///< argv of the external process
  double external_timeout = 60.0;             ///< s, longest wait for one rollout
  ExternalProcessOptions external;            ///< start-up, restarts, shutdown, processes
  HardwareSimSettings hardware;
  TaskConfig task;
  std::vector<int> hidden_layers{32, 32};
  LearnerSettings learner;
  TrialSettings trial;
  int trials = 5;
  std::uint64_t seed = 0;
  /// Ranges of every key (from the field tables) and the relations between keys; throws
  /// SettingError with the config key.
  void validate() const;
};

/// The config table's range rules (its only owner) for the keys that start with one of
/// `prefixes`, applied to `c`; throws SettingError with the key. QuadParams and
/// HardwareSimSettings check their fields through it, so a struct built in code obeys the same
/// ranges as a config file.
void check_config_ranges(const BenchmarkConfig& c, std::initializer_list<std::string_view> prefixes);

/// Loads a config file over the defaults. Unknown keys, wrong types and out-of-range values
/// throw InputError naming the file, the key and the fix.
BenchmarkConfig load_config(const std::string& path);
/// Applies "dotted.key=VALUE" overrides to a config document (VALUE is JSON; a bare word that
/// is not JSON counts as a string). Throws InputError on a malformed override; unknown keys are
/// reported by config_from_json like those of the file.
void apply_overrides(nlohmann::json& j, const std::vector<std::string>& overrides);
BenchmarkConfig config_from_json(const nlohmann::json& j, const std::string& source);
nlohmann::json config_to_json(const BenchmarkConfig& c);
/// The config keys as a Markdown table (key, unit, range, default, meaning), made from the same
/// field tables as the reader; docs/formats.md holds it.
std::string config_markdown();

struct Benchmark {
  /// f_A and the simulated f_R at the command rate: the 200 Hz map (QuadModel) composed over
  /// `command_substeps` steps with the command held (HeldInputModel) when that is > 1.
  std::shared_ptr<const NominalModel> nominal;
  std::shared_ptr<const NominalModel> real_model;
  double command_period = 0;  ///< s, dt · command_substeps
  std::shared_ptr<const RealSystem> real;
  std::shared_ptr<const MlpPolicy> policy;
  TaskSpec task;
  std::shared_ptr<const BoxReferenceSampler> waypoints;       ///< training waypoints
  std::shared_ptr<const BoxReferenceSampler> test_waypoints;  ///< test waypoints
};
Benchmark make_benchmark(const BenchmarkConfig& c);

/// Reference x_ref = [p_ref, 0…] for a waypoint.
Vector waypoint_reference(const Eigen::Vector3d& p);

}  // namespace hygipo::quad
