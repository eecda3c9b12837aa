// The quadcopter benchmark's config file: one field table for BenchmarkConfig's own sections
// (experiment, simulation, nominal, real, hardware, controller, task, policy) composed with the
// core's tables (trust_region, qp, learner). Reading, writing, range validation, `--set` and
// the docs table are all made from for_each_table below.
#include <cmath>
#include <limits>
#include <set>

#include "hygipo/settings_json.hpp"
#include "hygipo/io.hpp"
#include "hygipo/quadcopter/benchmark.hpp"
#include "hygipo/settings_fields.hpp"

namespace hygipo::quad {

namespace {
using nlohmann::json;
using C = BenchmarkConfig;
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kBig = 1e12;
constexpr Range kPositive{0.0, kBig, true, false};
constexpr Range kNonNegative{0.0, kBig};
constexpr Range kAny{-kBig, kBig};

const SettingTable<C>& benchmark_fields() {
  static const SettingTable<C> t = {
      {"experiment.trials", "", "trials (trial s uses seed + s)", +[](C& c) -> int& { return c.trials; }, Range{1, 1000}},
      {"experiment.updates", "", "updates per trial (with a sample budget: at most)",
       +[](C& c) -> int& { return c.trial.updates; }, Range{0, 100000}},
      {"experiment.sample_budget", "", "real rollouts a trial may spend (batches and checks); 0: none",
       +[](C& c) -> int& { return c.trial.sample_budget; }, Range{0, 100000000}},
      {"experiment.batch_size", "", "real rollouts per update", +[](C& c) -> int& { return c.trial.batch_size; },
       Range{1, 10000}},
      {"experiment.test_waypoints", "", "test rollouts per evaluation",
       +[](C& c) -> int& { return c.trial.test_references; }, Range{1, 100000}},
      {"experiment.max_consecutive_failures", "", "failed updates in a row that stop a trial",
       +[](C& c) -> int& { return c.trial.max_consecutive_failures; }, Range{1, 1000}},
      {"experiment.rollouts_per_waypoint", "", "rollouts per fixed training waypoint",
       +[](C& c) -> int& { return c.trial.rollouts_per_reference; }, Range{1, 10000}},
      {"experiment.seed", "", "seed of trial 0", +[](C& c) -> std::uint64_t& { return c.seed; },
       Range{0, static_cast<double>(1 << 30)}},
      {"simulation.dt", "s", "RK4 step of f_A and f_R (controller output held)",
       +[](C& c) -> double& { return c.nominal.dt; }, Range{0.0, 1.0, true, false}},
      {"simulation.command_substeps", "", "simulation steps per policy command",
       +[](C& c) -> int& { return c.command_substeps; }, Range{1, 10000}},
      {"simulation.gravity", "m/s²", "g", +[](C& c) -> double& { return c.nominal.body.gravity; },
       Range{0.0, 100.0, true, false}},
      {"nominal.mass", "kg", "m of f_A", +[](C& c) -> double& { return c.nominal.body.mass; }, Range{0.0, 1e4, true, false}},
      {"nominal.inertia", "kg m²", "diag(J) of f_A", +[](C& c) -> Eigen::Vector3d& { return c.nominal.body.inertia; },
       Range{0.0, 1e4, true, false}},
      {"real.system", "", "f_R: the plain model with the scales below, the hardware-like simulator, or an external process",
       +[](C& c) -> std::string& { return c.real_system; }, Range{}, {"model", "hardware", "external"}},
      {"real.command", "", "argv of the external process (real.system \"external\")",
       +[](C& c) -> std::vector<std::string>& { return c.external_command; }},
      {"real.timeout_seconds", "s", "longest wait for one external rollout",
       +[](C& c) -> double& { return c.external_timeout; }, Range{0.0, 1e9, true, false}},
      {"real.mass_scale", "", "f_R mass = scale · nominal mass", +[](C& c) -> double& { return c.real_mass_scale; },
       Range{1e-3, 1e3}},
      {"real.inertia_scale", "", "f_R inertia = scale · nominal inertia",
       +[](C& c) -> double& { return c.real_inertia_scale; }, Range{1e-3, 1e3}},
      {"hardware.command_period", "s", "policy command period", +[](C& c) -> double& { return c.hardware.command_period; },
       Range{0.0, 10.0, true, false}},
      {"hardware.controller_period", "s", "onboard controller period",
       +[](C& c) -> double& { return c.hardware.controller_period; }, Range{0.0, 10.0, true, false}},
      {"hardware.physics_period", "s", "rigid-body integration step",
       +[](C& c) -> double& { return c.hardware.physics_period; }, Range{0.0, 10.0, true, false}},
      {"hardware.motors", "", "mixer, per-motor limits and motor lag", +[](C& c) -> bool& { return c.hardware.motors; }},
      {"hardware.max_motor_thrust", "N", "thrust limit per motor", +[](C& c) -> double& { return c.hardware.max_motor_thrust; },
       kPositive},
      {"hardware.arm_length", "m", "centre to motor", +[](C& c) -> double& { return c.hardware.arm_length; }, kPositive},
      {"hardware.yaw_torque_ratio", "m", "km/kf", +[](C& c) -> double& { return c.hardware.yaw_torque_ratio; }, kPositive},
      {"hardware.motor_time_constant", "s", "first-order motor lag (0: none)",
       +[](C& c) -> double& { return c.hardware.motor_time_constant; }, kNonNegative},
      {"hardware.latency_periods", "", "command periods a command acts late",
       +[](C& c) -> int& { return c.hardware.latency_periods; }, Range{0, 1000}},
      {"hardware.measurement_noise", "", "mocap and gyro noise on", +[](C& c) -> bool& { return c.hardware.measurement_noise; }},
      {"hardware.position_noise", "m", "std of mocap position", +[](C& c) -> double& { return c.hardware.position_noise; },
       kNonNegative},
      {"hardware.attitude_noise", "rad", "std of mocap attitude", +[](C& c) -> double& { return c.hardware.attitude_noise; },
       kNonNegative},
      {"hardware.angular_rate_noise", "rad/s", "std of the gyro",
       +[](C& c) -> double& { return c.hardware.angular_rate_noise; }, kNonNegative},
      {"hardware.estimate_velocity", "", "v from differenced mocap positions",
       +[](C& c) -> bool& { return c.hardware.estimate_velocity; }},
      {"hardware.velocity_filter", "", "weight of the newest difference",
       +[](C& c) -> double& { return c.hardware.velocity_filter; }, Range{0.0, 1.0, true, false}},
      {"hardware.velocity_noise", "m/s", "std of v when not estimated",
       +[](C& c) -> double& { return c.hardware.velocity_noise; }, kNonNegative},
      {"hardware.extra_mass", "kg", "markers and their base", +[](C& c) -> double& { return c.hardware.extra_mass; },
       kNonNegative},
      {"hardware.extra_inertia_scale", "", "inertia factor from the markers",
       +[](C& c) -> double& { return c.hardware.extra_inertia_scale; }, kPositive},
      {"hardware.mass_scale", "", "body mass = scale · nominal + extra_mass",
       +[](C& c) -> double& { return c.hardware.mass_scale; }, kPositive},
      {"hardware.inertia_scale", "", "body inertia = scale · extra_inertia_scale · nominal",
       +[](C& c) -> double& { return c.hardware.inertia_scale; }, kPositive},
      {"hardware.start_scatter", "", "the start misses the requested hover",
       +[](C& c) -> bool& { return c.hardware.start_scatter; }},
      {"hardware.start_position_std", "m", "start position scatter",
       +[](C& c) -> double& { return c.hardware.start_position_std; }, kNonNegative},
      {"hardware.start_velocity_std", "m/s", "start velocity scatter",
       +[](C& c) -> double& { return c.hardware.start_velocity_std; }, kNonNegative},
      {"hardware.start_attitude_std", "rad", "start attitude scatter",
       +[](C& c) -> double& { return c.hardware.start_attitude_std; }, kNonNegative},
      {"controller.mass", "kg", "m_c of the onboard controller (f_A and f_R)",
       +[](C& c) -> double& { return c.nominal.controller.mass; }, Range{0.0, 1e4, true, false}},
      {"controller.kv", "N s/m", "velocity gains", +[](C& c) -> Eigen::Vector3d& { return c.nominal.controller.kv; },
       kNonNegative},
      {"controller.kr", "N m/rad", "attitude gains", +[](C& c) -> Eigen::Vector3d& { return c.nominal.controller.kr; },
       kNonNegative},
      {"controller.kw", "N m s/rad", "rate gains", +[](C& c) -> Eigen::Vector3d& { return c.nominal.controller.kw; },
       kNonNegative},
      {"controller.max_thrust_factor", "", "F_max = factor · m_c g",
       +[](C& c) -> double& { return c.nominal.controller.max_thrust_factor; }, Range{0.0, 1e3, true, false}},
      {"controller.min_vertical_force_factor", "", "F_des,z ≥ factor · m_c g",
       +[](C& c) -> double& { return c.nominal.controller.min_vertical_force_factor; }, Range{0.0, 1e3, true, false}},
      {"controller.vertical_first", "", "thrust-vector saturation when F_des exceeds F_max: keep its vertical component and shorten the horizontal one, limiting the tilt (false: F_T clamped along F_des, spec §2)",
       +[](C& c) -> bool& { return c.nominal.controller.vertical_first; }},
      {"controller.command_limit", "m/s", "|v_cmd,i| clamp", +[](C& c) -> double& { return c.nominal.controller.command_limit; },
       kPositive},
      {"task.horizon", "", "N command steps per rollout", +[](C& c) -> int& { return c.task.horizon; }, Range{1, 1000000}},
      {"task.start_position", "m", "hover start", +[](C& c) -> Eigen::Vector3d& { return c.task.start_position; }, kAny},
      {"task.waypoint_low", "m", "training waypoint box, low corner",
       +[](C& c) -> Eigen::Vector3d& { return c.task.waypoint_low; }, kAny},
      {"task.waypoint_high", "m", "training waypoint box, high corner",
       +[](C& c) -> Eigen::Vector3d& { return c.task.waypoint_high; }, kAny},
      {"task.test_waypoint_low", "m", "test waypoint box, low corner (default: waypoint_low)",
       +[](C& c) -> Eigen::Vector3d& { return c.task.test_waypoint_low; }, kAny},
      {"task.test_waypoint_high", "m", "test waypoint box, high corner (default: waypoint_high)",
       +[](C& c) -> Eigen::Vector3d& { return c.task.test_waypoint_high; }, kAny},
      {"task.training_waypoints", "m", "fixed training waypoints (empty: sampled from the box)",
       +[](C& c) -> std::vector<Eigen::Vector3d>& { return c.task.training_waypoints; }, kAny},
      {"task.running_position_weight", "1/m²", "Q on p", +[](C& c) -> double& { return c.task.running_position_weight; },
       kNonNegative},
      {"task.terminal_position_weight", "1/m²", "P on p",
       +[](C& c) -> double& { return c.task.terminal_position_weight; }, kNonNegative},
      {"task.max_velocity", "m/s", "|v_i| bound on the predictions",
       +[](C& c) -> double& { return c.task.max_velocity; }, Range{0.0, kInf, true, false, true}},
      {"task.max_angular_rate", "rad/s", "|ω_i| bound on the predictions",
       +[](C& c) -> double& { return c.task.max_angular_rate; }, Range{0.0, kInf, true, false, true}},
      {"task.max_tilt", "rad", "tilt bound on the predictions, R₃₃ ≥ cos(max_tilt) (inf: none)",
       +[](C& c) -> double& { return c.task.max_tilt; }, Range{0.0, kInf, true, false, true}},
      {"policy.hidden_layers", "", "hidden layer widths of the MLP", +[](C& c) -> std::vector<int>& { return c.hidden_layers; },
       Range{1, 100000}},
  };
  return t;
}

/// The composition of the config file: every table with the section it lives under. The one
/// place that lists them; reading, writing, checking and the docs iterate over it.
template <class Config, class F>
void for_each_table(Config& c, F&& f) {
  f(benchmark_fields(), std::string_view(""), c);
  f(external_process_fields(), std::string_view("real."), c.external);
  f(trust_region_fields(), std::string_view("trust_region."), c.learner.trust_region);
  f(qp_fields(), std::string_view("qp."), c.learner.qp);
  f(learner_fields(), std::string_view("learner."), c.learner);
}

/// Where the core's settings errors point in the config (TrialSettings uses the core's names).
std::string config_key_of_trial_field(const std::string& key) {
  if (key == "test_references") return "experiment.test_waypoints";
  if (key == "rollouts_per_reference") return "experiment.rollouts_per_waypoint";
  return "experiment." + key;
}

const json* find_path(const json& root, const std::string& key, std::set<std::string>& used,
                      const std::string& source) {
  const json* node = &root;
  std::string path;
  size_t start = 0;
  while (true) {
    const size_t dot = key.find('.', start);
    const std::string part = key.substr(start, dot == std::string::npos ? dot : dot - start);
    if (!node->is_object())
      throw InputError("config " + source + ": key '" + path + "': must be an object");
    path += (path.empty() ? "" : ".") + part;
    const auto it = node->find(part);
    if (it == node->end()) return nullptr;
    used.insert(path);
    node = &*it;
    if (dot == std::string::npos) return node;
    start = dot + 1;
  }
}

void reject_unknown(const json& node, const std::string& prefix, const std::set<std::string>& used,
                    const std::string& source) {
  for (auto it = node.begin(); it != node.end(); ++it) {
    const std::string path = prefix.empty() ? it.key() : prefix + "." + it.key();
    if (!used.count(path))
      throw InputError("config " + source + ": key '" + path +
                       "': unknown key (check the spelling; docs/formats.md lists every key)");
    if (it->is_object()) reject_unknown(*it, path, used, source);
  }
}

void set_path(json& root, std::string_view key, json value) {
  json* node = &root;
  size_t start = 0;
  while (true) {
    const size_t dot = key.find('.', start);
    const std::string part(key.substr(start, dot == std::string_view::npos ? key.size() - start : dot - start));
    if (dot == std::string_view::npos) {
      (*node)[part] = std::move(value);
      return;
    }
    node = &(*node)[part];
    start = dot + 1;
  }
}
}  // namespace

void check_config_ranges(const BenchmarkConfig& c, std::initializer_list<std::string_view> prefixes) {
  SettingTable<C> rows;
  for (const auto& f : benchmark_fields())
    for (std::string_view p : prefixes)
      if (f.key.substr(0, p.size()) == p) {
        rows.push_back(f);
        break;
      }
  fields::check(rows, c);
}

void BenchmarkConfig::validate() const {
  for_each_table(const_cast<BenchmarkConfig&>(*this), [](const auto& table, std::string_view prefix, auto& s) {
    try {
      fields::check(table, s);
    } catch (const SettingError& e) {
      throw SettingError(std::string(prefix) + e.key(), e.rule());
    }
  });
  nominal.validate();
  if (real_system == "external" && external_command.empty())
    throw SettingError("real.command", "must give the process to run for real.system \"external\", e.g. "
                                       "[\"build/hygipo\", \"serve\", \"--config\", \"configs/paper_sim.json\"]");
  if (real_system == "hardware") {
    hardware.validate();
    if (std::abs(hardware.command_period - nominal.dt * command_substeps) > 1e-12)
      throw SettingError("hardware.command_period", "must equal simulation.dt × simulation.command_substeps "
                                                    "(the policy's command period on f_A)");
  }
  for (int i = 0; i < 3; ++i) {
    if (task.test_waypoint_low[i] > task.test_waypoint_high[i])
      throw SettingError("task.test_waypoint_low", "must not exceed task.test_waypoint_high");
    if (task.waypoint_low[i] > task.waypoint_high[i])
      throw SettingError("task.waypoint_low", "must not exceed task.waypoint_high");
  }
  if (!(task.running_position_weight + task.terminal_position_weight > 0))
    throw SettingError("task.terminal_position_weight",
                       "and task.running_position_weight must not both be 0 (nothing to learn)");
  if (hidden_layers.empty()) throw SettingError("policy.hidden_layers", "must not be empty");
  try {
    learner.validate();
  } catch (const SettingError& e) {
    const bool nested = e.key().rfind("trust_region.", 0) == 0 || e.key().rfind("qp.", 0) == 0;
    throw SettingError(nested ? e.key() : "learner." + e.key(), e.rule());
  }
  try {
    trial.validate();
  } catch (const SettingError& e) {
    throw SettingError(config_key_of_trial_field(e.key()), e.rule());
  }
  try {
    validate_realized_check(trial, learner.trust_region);
  } catch (const SettingError& e) {
    throw SettingError("trust_region." + e.key(), e.rule() + " (experiment.batch_size)");
  }
}

BenchmarkConfig config_from_json(const json& j, const std::string& source) {
  if (!j.is_object()) throw InputError("config " + source + ": the top level must be a JSON object");
  BenchmarkConfig c;
  std::set<std::string> used;
  bool test_low = false, test_high = false;
  for_each_table(c, [&](const auto& table, std::string_view prefix, auto& s) {
    for (const auto& f : table) {
      const std::string key = std::string(prefix) + std::string(f.key);
      const json* v = find_path(j, key, used, source);
      if (!v) continue;
      if (key == "task.test_waypoint_low") test_low = true;
      if (key == "task.test_waypoint_high") test_high = true;
      try {
        fields::set(f, s, *v);
      } catch (const SettingError& e) {
        throw InputError("config " + source + ": key '" + key + "': " + e.rule());
      }
    }
  });
  reject_unknown(j, "", used, source);
  // Derived defaults and values.
  if (!test_low) c.task.test_waypoint_low = c.task.waypoint_low;
  if (!test_high) c.task.test_waypoint_high = c.task.waypoint_high;
  c.trial.training_references.clear();
  for (const auto& p : c.task.training_waypoints) c.trial.training_references.push_back(waypoint_reference(p));
  try {
    c.validate();
  } catch (const SettingError& e) {
    throw InputError("config " + source + ": key '" + e.key() + "': " + e.rule());
  } catch (const InputError& e) {
    throw InputError("config " + source + ": " + e.what());
  }
  return c;
}

json config_to_json(const BenchmarkConfig& c_const) {
  json j = json::object();
  BenchmarkConfig& c = const_cast<BenchmarkConfig&>(c_const);  // read through the accessors only
  for_each_table(c, [&](const auto& table, std::string_view prefix, auto& s) {
    for (const auto& f : table) set_path(j, std::string(prefix) + std::string(f.key), fields::get(f, s));
  });
  return j;
}

std::string config_markdown() {
  BenchmarkConfig c;
  std::string out = "| key | unit | range | default | meaning |\n|---|---|---|---|---|\n";
  for_each_table(c, [&](const auto& table, std::string_view prefix, auto&) {
    out += fields::markdown_rows(table, prefix);
  });
  return out;
}

}  // namespace hygipo::quad
