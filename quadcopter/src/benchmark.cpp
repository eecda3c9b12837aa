#include "hygipo/quadcopter/benchmark.hpp"

#include "hygipo/external_system.hpp"

#include <cmath>
#include <limits>
#include <set>

#include "hygipo/io.hpp"

namespace hygipo::quad {

namespace {

/// Reads typed values from a JSON object tree, remembering which keys were used so that
/// unknown keys can be reported. Errors name the file and the dotted key.
class Reader {
 public:
  Reader(const nlohmann::json& j, std::string source) : root_(j), source_(std::move(source)) {
    if (!j.is_object()) fail("", "the top level must be a JSON object");
  }
  [[noreturn]] void fail(const std::string& key, const std::string& what) const {
    throw InputError("config " + source_ + (key.empty() ? "" : ": key '" + key + "'") + ": " +
                     what);
  }
  const nlohmann::json* find(const std::string& key) {
    const nlohmann::json* node = &root_;
    std::string path;
    size_t start = 0;
    while (true) {
      const size_t dot = key.find('.', start);
      const std::string part = key.substr(start, dot == std::string::npos ? dot : dot - start);
      path += (path.empty() ? "" : ".") + part;
      if (!node->is_object()) fail(path, "must be an object");
      auto it = node->find(part);
      if (it == node->end()) return nullptr;
      used_.insert(path);
      node = &*it;
      if (dot == std::string::npos) return node;
      start = dot + 1;
    }
  }
  void number(const std::string& key, double& out, double lo, double hi, bool allow_inf = false) {
    const auto* v = find(key);
    if (!v) return;
    double x;
    if (allow_inf && v->is_string() && (*v == "inf" || *v == "none"))
      x = std::numeric_limits<double>::infinity();
    else if (v->is_number())
      x = v->get<double>();
    else
      fail(key, "must be a number" + std::string(allow_inf ? " or \"inf\"" : "") + ", got " +
                    std::string(v->type_name()));
    if (!(x >= lo && x <= hi))
      fail(key, "value " + nlohmann::json(x).dump() + " out of range [" + nlohmann::json(lo).dump() +
                    ", " + nlohmann::json(hi).dump() + "]");
    out = x;
  }
  void integer(const std::string& key, int& out, int lo, int hi) {
    const auto* v = find(key);
    if (!v) return;
    if (!v->is_number_integer()) fail(key, "must be an integer, got " + std::string(v->type_name()));
    const auto x = v->get<long long>();
    if (x < lo || x > hi)
      fail(key, "value " + std::to_string(x) + " out of range [" + std::to_string(lo) + ", " +
                    std::to_string(hi) + "]");
    out = static_cast<int>(x);
  }
  void boolean(const std::string& key, bool& out) {
    const auto* v = find(key);
    if (!v) return;
    if (!v->is_boolean()) fail(key, "must be true or false, got " + std::string(v->type_name()));
    out = v->get<bool>();
  }
  void vec3(const std::string& key, Eigen::Vector3d& out, double lo, double hi) {
    const auto* v = find(key);
    if (!v) return;
    if (!v->is_array() || v->size() != 3) fail(key, "must be an array of 3 numbers");
    for (int i = 0; i < 3; ++i) {
      if (!(*v)[i].is_number()) fail(key, "must be an array of 3 numbers");
      const double x = (*v)[i].get<double>();
      if (!(x >= lo && x <= hi))
        fail(key, "entry " + std::to_string(i) + " out of range [" + nlohmann::json(lo).dump() +
                      ", " + nlohmann::json(hi).dump() + "]");
      out[i] = x;
    }
  }
  void int_list(const std::string& key, std::vector<int>& out, int lo, int hi) {
    const auto* v = find(key);
    if (!v) return;
    if (!v->is_array()) fail(key, "must be an array of integers");
    out.clear();
    for (const auto& e : *v) {
      if (!e.is_number_integer() || e.get<int>() < lo || e.get<int>() > hi)
        fail(key, "must hold integers in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
      out.push_back(e.get<int>());
    }
  }
  void choice(const std::string& key, std::string& out, const std::vector<std::string>& allowed) {
    const auto* v = find(key);
    if (!v) return;
    std::string list;
    for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + ("\"" + a + "\"");
    if (!v->is_string()) fail(key, "must be one of " + list);
    const std::string x = v->get<std::string>();
    if (std::find(allowed.begin(), allowed.end(), x) == allowed.end())
      fail(key, "\"" + x + "\" is not one of " + list);
    out = x;
  }
  void string_list(const std::string& key, std::vector<std::string>& out) {
    const auto* v = find(key);
    if (!v) return;
    if (!v->is_array()) fail(key, "must be an array of strings (the command and its arguments)");
    out.clear();
    for (const auto& e : *v) {
      if (!e.is_string()) fail(key, "must be an array of strings (the command and its arguments)");
      out.push_back(e.get<std::string>());
    }
  }
  void vec3_list(const std::string& key, std::vector<Eigen::Vector3d>& out, double lo, double hi) {
    const auto* v = find(key);
    if (!v) return;
    if (!v->is_array()) fail(key, "must be an array of [x, y, z] arrays");
    out.clear();
    for (const auto& e : *v) {
      if (!e.is_array() || e.size() != 3 || !e[0].is_number() || !e[1].is_number() || !e[2].is_number())
        fail(key, "must be an array of [x, y, z] arrays");
      Eigen::Vector3d p(e[0].get<double>(), e[1].get<double>(), e[2].get<double>());
      if (!(p.minCoeff() >= lo && p.maxCoeff() <= hi)) fail(key, "coordinates out of range");
      out.push_back(p);
    }
  }
  /// Reports the first key present in the file but never read.
  void reject_unknown() const { walk(root_, ""); }

 private:
  void walk(const nlohmann::json& node, const std::string& prefix) const {
    for (auto it = node.begin(); it != node.end(); ++it) {
      const std::string path = prefix.empty() ? it.key() : prefix + "." + it.key();
      if (!used_.count(path))
        fail(path, "unknown key (check the spelling; configs/paper_sim.json lists every key)");
      if (it->is_object()) walk(*it, path);
    }
  }
  const nlohmann::json& root_;
  std::string source_;
  std::set<std::string> used_;
};

constexpr double kInf = std::numeric_limits<double>::infinity();

}  // namespace

void QuadParams::validate() const {
  auto positive = [](double x, const char* name) {
    if (!(x > 0 && std::isfinite(x))) throw InputError(std::string(name) + " must be > 0");
  };
  positive(body.mass, "nominal.mass");
  for (int i = 0; i < 3; ++i) positive(body.inertia[i], "nominal.inertia");
  positive(body.gravity, "simulation.gravity");
  positive(dt, "simulation.dt");
  positive(controller.mass, "controller.mass");
  positive(controller.command_limit, "controller.command_limit");
  positive(controller.max_thrust_factor, "controller.max_thrust_factor");
  positive(controller.min_vertical_force_factor, "controller.min_vertical_force_factor");
  for (int i = 0; i < 3; ++i) {
    if (!(controller.kv[i] >= 0)) throw InputError("controller.kv must be >= 0");
    if (!(controller.kr[i] >= 0)) throw InputError("controller.kr must be >= 0");
    if (!(controller.kw[i] >= 0)) throw InputError("controller.kw must be >= 0");
  }
  if (controller.min_vertical_force_factor >= controller.max_thrust_factor)
    throw InputError("controller.min_vertical_force_factor must be below max_thrust_factor");
}

void BenchmarkConfig::validate() const {
  nominal.validate();
  if (!(real_mass_scale > 0)) throw InputError("real.mass_scale must be > 0");
  if (!(real_inertia_scale > 0)) throw InputError("real.inertia_scale must be > 0");
  if (task.horizon < 1) throw InputError("task.horizon must be >= 1");
  if (command_substeps < 1) throw InputError("simulation.command_substeps must be >= 1");
  if (real_system == "external" && external_command.empty())
    throw InputError("real.command must give the process to run for real.system \"external\", "
                     "e.g. [\"build/hygipo\", \"serve\", \"--config\", \"configs/paper_sim.json\"]");
  if (real_system == "hardware") {
    hardware.validate();
    if (std::abs(hardware.command_period - nominal.dt * command_substeps) > 1e-12)
      throw InputError("hardware.command_period must equal simulation.dt × simulation.command_substeps "
                       "(the policy's command period on f_A)");
  }
  for (int i = 0; i < 3; ++i)
    if (task.test_waypoint_low[i] > task.test_waypoint_high[i])
      throw InputError("task.test_waypoint_low must not exceed task.test_waypoint_high");
  for (int i = 0; i < 3; ++i)
    if (task.waypoint_low[i] > task.waypoint_high[i])
      throw InputError("task.waypoint_low must not exceed task.waypoint_high");
  if (!(task.max_velocity > 0)) throw InputError("task.max_velocity must be > 0 (or \"inf\")");
  if (!(task.max_angular_rate > 0))
    throw InputError("task.max_angular_rate must be > 0 (or \"inf\")");
  if (hidden_layers.empty()) throw InputError("policy.hidden_layers must not be empty");
  learner.validate();
  trial.validate();
  if (trials < 1) throw InputError("experiment.trials must be >= 1");
}

BenchmarkConfig config_from_json(const nlohmann::json& j, const std::string& source) {
  BenchmarkConfig c;
  Reader r(j, source);
  const double big = 1e12;
  r.integer("experiment.trials", c.trials, 1, 1000);
  r.integer("experiment.updates", c.trial.updates, 0, 100000);
  r.integer("experiment.batch_size", c.trial.batch_size, 1, 10000);
  r.integer("experiment.test_waypoints", c.trial.test_references, 1, 100000);
  r.integer("experiment.max_consecutive_failures", c.trial.max_consecutive_failures, 1, 1000);
  r.integer("experiment.rollouts_per_waypoint", c.trial.rollouts_per_reference, 1, 10000);
  int seed = 0;
  r.integer("experiment.seed", seed, 0, 1 << 30);
  c.seed = static_cast<std::uint64_t>(seed);

  r.number("simulation.dt", c.nominal.dt, 1e-6, 1.0);
  r.integer("simulation.command_substeps", c.command_substeps, 1, 10000);
  r.number("simulation.gravity", c.nominal.body.gravity, 0.0, 100.0);
  r.number("nominal.mass", c.nominal.body.mass, 1e-6, 1e4);
  r.vec3("nominal.inertia", c.nominal.body.inertia, 1e-12, 1e4);
  r.number("real.mass_scale", c.real_mass_scale, 1e-3, 1e3);
  r.number("real.inertia_scale", c.real_inertia_scale, 1e-3, 1e3);
  r.choice("real.system", c.real_system, {"model", "hardware", "external"});
  r.string_list("real.command", c.external_command);
  r.number("real.timeout_seconds", c.external_timeout, 1e-3, 1e9);
  auto& hw = c.hardware;
  r.number("hardware.command_period", hw.command_period, 1e-6, 10.0);
  r.number("hardware.controller_period", hw.controller_period, 1e-6, 10.0);
  r.number("hardware.physics_period", hw.physics_period, 1e-6, 10.0);
  r.boolean("hardware.motors", hw.motors);
  r.number("hardware.max_motor_thrust", hw.max_motor_thrust, 1e-9, big);
  r.number("hardware.arm_length", hw.arm_length, 1e-9, big);
  r.number("hardware.yaw_torque_ratio", hw.yaw_torque_ratio, 1e-12, big);
  r.number("hardware.motor_time_constant", hw.motor_time_constant, 0.0, big);
  r.integer("hardware.latency_periods", hw.latency_periods, 0, 1000);
  r.boolean("hardware.measurement_noise", hw.measurement_noise);
  r.number("hardware.position_noise", hw.position_noise, 0.0, big);
  r.number("hardware.attitude_noise", hw.attitude_noise, 0.0, big);
  r.number("hardware.angular_rate_noise", hw.angular_rate_noise, 0.0, big);
  r.boolean("hardware.estimate_velocity", hw.estimate_velocity);
  r.number("hardware.velocity_filter", hw.velocity_filter, 1e-9, 1.0);
  r.number("hardware.velocity_noise", hw.velocity_noise, 0.0, big);
  r.number("hardware.extra_mass", hw.extra_mass, 0.0, big);
  r.number("hardware.extra_inertia_scale", hw.extra_inertia_scale, 1e-9, big);
  r.number("hardware.mass_scale", hw.mass_scale, 1e-9, big);
  r.number("hardware.inertia_scale", hw.inertia_scale, 1e-9, big);
  r.boolean("hardware.start_scatter", hw.start_scatter);
  r.number("hardware.start_position_std", hw.start_position_std, 0.0, big);
  r.number("hardware.start_velocity_std", hw.start_velocity_std, 0.0, big);
  r.number("hardware.start_attitude_std", hw.start_attitude_std, 0.0, big);

  auto& ctl = c.nominal.controller;
  r.number("controller.mass", ctl.mass, 1e-6, 1e4);
  r.vec3("controller.kv", ctl.kv, 0.0, big);
  r.vec3("controller.kr", ctl.kr, 0.0, big);
  r.vec3("controller.kw", ctl.kw, 0.0, big);
  r.number("controller.max_thrust_factor", ctl.max_thrust_factor, 1e-3, 1e3);
  r.number("controller.min_vertical_force_factor", ctl.min_vertical_force_factor, 1e-6, 1e3);
  r.number("controller.command_limit", ctl.command_limit, 1e-6, big);

  r.integer("task.horizon", c.task.horizon, 1, 1000000);
  r.vec3("task.start_position", c.task.start_position, -big, big);
  r.vec3("task.waypoint_low", c.task.waypoint_low, -big, big);
  r.vec3("task.waypoint_high", c.task.waypoint_high, -big, big);
  c.task.test_waypoint_low = c.task.waypoint_low;
  c.task.test_waypoint_high = c.task.waypoint_high;
  r.vec3("task.test_waypoint_low", c.task.test_waypoint_low, -big, big);
  r.vec3("task.test_waypoint_high", c.task.test_waypoint_high, -big, big);
  r.vec3_list("task.training_waypoints", c.task.training_waypoints, -big, big);
  c.trial.training_references.clear();
  for (const auto& p : c.task.training_waypoints)
    c.trial.training_references.push_back(waypoint_reference(p));
  r.number("task.running_position_weight", c.task.running_position_weight, 0.0, big);
  r.number("task.terminal_position_weight", c.task.terminal_position_weight, 0.0, big);
  r.number("task.max_velocity", c.task.max_velocity, 1e-9, kInf, true);
  r.number("task.max_angular_rate", c.task.max_angular_rate, 1e-9, kInf, true);

  r.int_list("policy.hidden_layers", c.hidden_layers, 1, 100000);

  auto& tr = c.learner.trust_region;
  r.number("trust_region.initial_radius", tr.initial_radius, 1e-12, big);
  r.number("trust_region.min_radius", tr.min_radius, 1e-12, big);
  r.number("trust_region.max_radius", tr.max_radius, 1e-12, big);
  r.number("trust_region.shrink_factor", tr.shrink_factor, 1e-6, 1.0);
  r.number("trust_region.grow_factor", tr.grow_factor, 1.0, 1e3);
  r.number("trust_region.accept_ratio", tr.accept_ratio, -big, big);
  r.number("trust_region.grow_ratio", tr.grow_ratio, -big, big);
  r.integer("trust_region.max_reoptimizations", tr.max_reoptimizations, 0, 1000);
  r.boolean("trust_region.model_check", tr.model_check);
  r.number("trust_region.constraint_tolerance", tr.constraint_tolerance, 0.0, kInf, true);

  auto& qp = c.learner.qp;
  r.integer("qp.max_iterations", qp.max_iterations, 1, 100000000);
  r.integer("qp.max_block_rounds", qp.max_block_rounds, 0, 100000);
  r.integer("qp.pdas_max_iter", qp.pdas_max_iter, 1, 100000);
  r.number("qp.pdas_dual_scale", qp.pdas_dual_scale, 1e-15, 1e15);
  r.number("qp.box_pass_fraction", qp.box_pass_fraction, 0.0, 1.0);
  r.number("qp.row_violation_tol", qp.row_violation_tol, 0.0, 1.0);
  r.number("qp.box_violation_tol", qp.box_violation_tol, 0.0, 1.0);
  r.number("qp.dual_tol", qp.dual_tol, 0.0, 1.0);
  r.number("qp.dependence_tol", qp.dependence_tol, 1e-300, 0.999);

  r.number("learner.step_regularization", c.learner.step_regularization, 1e-15, big);
  r.boolean("learner.start_correction", c.learner.start_correction);
  r.number("learner.output_regularization", c.learner.output_regularization, 0.0, big);
  r.reject_unknown();
  try {
    c.validate();
  } catch (const InputError& e) {
    throw InputError("config " + source + ": " + e.what());
  }
  return c;
}

void apply_overrides(nlohmann::json& j, const std::vector<std::string>& overrides) {
  for (const std::string& o : overrides) {
    const size_t eq = o.find('=');
    if (eq == std::string::npos || eq == 0 || eq + 1 == o.size())
      throw InputError("--set " + o + ": expected KEY=VALUE, e.g. --set trust_region.model_check=false");
    const std::string key = o.substr(0, eq), text = o.substr(eq + 1);
    nlohmann::json value = nlohmann::json::parse(text, nullptr, false);
    if (value.is_discarded()) value = text;
    nlohmann::json* node = &j;
    size_t start = 0;
    while (true) {
      const size_t dot = key.find('.', start);
      const std::string part = key.substr(start, dot == std::string::npos ? dot : dot - start);
      if (part.empty()) throw InputError("--set " + o + ": empty part in key '" + key + "'");
      if (!node->is_object()) throw InputError("--set " + o + ": '" + key.substr(0, start - 1) + "' is not a section");
      if (dot == std::string::npos) {
        (*node)[part] = value;
        break;
      }
      node = &(*node)[part];
      if (node->is_null()) *node = nlohmann::json::object();
      start = dot + 1;
    }
  }
}

BenchmarkConfig load_config(const std::string& path) {
  return config_from_json(read_json_file(path, "config"), path);
}

nlohmann::json config_to_json(const BenchmarkConfig& c) {
  auto v3 = [](const Eigen::Vector3d& v) { return std::vector<double>{v[0], v[1], v[2]}; };
  auto num = [](double x) -> nlohmann::json {
    if (std::isinf(x)) return "inf";
    return x;
  };
  const auto& ctl = c.nominal.controller;
  const auto& tr = c.learner.trust_region;
  const auto& qp = c.learner.qp;
  nlohmann::json j;
  j["experiment"] = {{"trials", c.trials},
                     {"updates", c.trial.updates},
                     {"batch_size", c.trial.batch_size},
                     {"test_waypoints", c.trial.test_references},
                     {"max_consecutive_failures", c.trial.max_consecutive_failures},
                     {"rollouts_per_waypoint", c.trial.rollouts_per_reference},
                     {"seed", c.seed}};
  j["simulation"] = {{"dt", c.nominal.dt},
                     {"command_substeps", c.command_substeps},
                     {"gravity", c.nominal.body.gravity}};
  j["nominal"] = {{"mass", c.nominal.body.mass}, {"inertia", v3(c.nominal.body.inertia)}};
  j["real"] = {{"system", c.real_system},
               {"command", c.external_command},
               {"timeout_seconds", c.external_timeout},
               {"mass_scale", c.real_mass_scale},
               {"inertia_scale", c.real_inertia_scale}};
  const auto& hw = c.hardware;
  j["hardware"] = {{"command_period", hw.command_period},
                   {"controller_period", hw.controller_period},
                   {"physics_period", hw.physics_period},
                   {"motors", hw.motors},
                   {"max_motor_thrust", hw.max_motor_thrust},
                   {"arm_length", hw.arm_length},
                   {"yaw_torque_ratio", hw.yaw_torque_ratio},
                   {"motor_time_constant", hw.motor_time_constant},
                   {"latency_periods", hw.latency_periods},
                   {"measurement_noise", hw.measurement_noise},
                   {"position_noise", hw.position_noise},
                   {"attitude_noise", hw.attitude_noise},
                   {"angular_rate_noise", hw.angular_rate_noise},
                   {"estimate_velocity", hw.estimate_velocity},
                   {"velocity_filter", hw.velocity_filter},
                   {"velocity_noise", hw.velocity_noise},
                   {"extra_mass", hw.extra_mass},
                   {"extra_inertia_scale", hw.extra_inertia_scale},
                   {"mass_scale", hw.mass_scale},
                   {"inertia_scale", hw.inertia_scale},
                   {"start_scatter", hw.start_scatter},
                   {"start_position_std", hw.start_position_std},
                   {"start_velocity_std", hw.start_velocity_std},
                   {"start_attitude_std", hw.start_attitude_std}};
  j["controller"] = {{"mass", ctl.mass},
                     {"kv", v3(ctl.kv)},
                     {"kr", v3(ctl.kr)},
                     {"kw", v3(ctl.kw)},
                     {"max_thrust_factor", ctl.max_thrust_factor},
                     {"min_vertical_force_factor", ctl.min_vertical_force_factor},
                     {"command_limit", ctl.command_limit}};
  j["task"] = {{"horizon", c.task.horizon},
               {"start_position", v3(c.task.start_position)},
               {"waypoint_low", v3(c.task.waypoint_low)},
               {"waypoint_high", v3(c.task.waypoint_high)},
               {"test_waypoint_low", v3(c.task.test_waypoint_low)},
               {"test_waypoint_high", v3(c.task.test_waypoint_high)},
               {"training_waypoints", [&] {
                  nlohmann::json a = nlohmann::json::array();
                  for (const auto& p : c.task.training_waypoints) a.push_back(v3(p));
                  return a;
                }()},
               {"running_position_weight", c.task.running_position_weight},
               {"terminal_position_weight", c.task.terminal_position_weight},
               {"max_velocity", num(c.task.max_velocity)},
               {"max_angular_rate", num(c.task.max_angular_rate)}};
  j["policy"] = {{"hidden_layers", c.hidden_layers}};
  j["trust_region"] = {{"initial_radius", tr.initial_radius},
                       {"min_radius", tr.min_radius},
                       {"max_radius", tr.max_radius},
                       {"shrink_factor", tr.shrink_factor},
                       {"grow_factor", tr.grow_factor},
                       {"accept_ratio", tr.accept_ratio},
                       {"grow_ratio", tr.grow_ratio},
                       {"max_reoptimizations", tr.max_reoptimizations},
                       {"model_check", tr.model_check},
                       {"constraint_tolerance", num(tr.constraint_tolerance)}};
  j["qp"] = {{"max_iterations", qp.max_iterations},
             {"max_block_rounds", qp.max_block_rounds},
             {"pdas_max_iter", qp.pdas_max_iter},
             {"pdas_dual_scale", qp.pdas_dual_scale},
             {"box_pass_fraction", qp.box_pass_fraction},
             {"row_violation_tol", qp.row_violation_tol},
             {"box_violation_tol", qp.box_violation_tol},
             {"dual_tol", qp.dual_tol},
             {"dependence_tol", qp.dependence_tol}};
  j["learner"] = {                  {"step_regularization", c.learner.step_regularization},
                  {"start_correction", c.learner.start_correction},
                  {"output_regularization", c.learner.output_regularization}};
  return j;
}

Eigen::Matrix<double, layout::kStateDim, 1> hover_state(const Eigen::Vector3d& p) {
  Eigen::Matrix<double, layout::kStateDim, 1> x = Eigen::Matrix<double, layout::kStateDim, 1>::Zero();
  x.segment<3>(layout::kPosition) = p;
  x[layout::kRotation + 0] = x[layout::kRotation + 4] = x[layout::kRotation + 8] = 1.0;
  return x;
}

Vector waypoint_reference(const Eigen::Vector3d& p) {
  Vector r = Vector::Zero(layout::kStateDim);
  r.segment<3>(layout::kPosition) = p;
  return r;
}

Benchmark make_benchmark(const BenchmarkConfig& c) {
  c.validate();
  Benchmark b;
  QuadDynamics nominal{c.nominal};
  QuadDynamics real{c.nominal};
  real.params.body.mass *= c.real_mass_scale;
  real.params.body.inertia *= c.real_inertia_scale;
  std::shared_ptr<const NominalModel> fa = std::make_shared<QuadModel>(nominal);
  std::shared_ptr<const NominalModel> fr = std::make_shared<QuadModel>(real);
  if (c.command_substeps > 1) {
    fa = std::make_shared<HeldInputModel>(fa, c.command_substeps);
    fr = std::make_shared<HeldInputModel>(fr, c.command_substeps);
  }
  b.nominal = fa;
  b.real_model = fr;
  b.command_period = c.nominal.dt * c.command_substeps;
  std::vector<int> layers{layout::kStateDim + 3};
  layers.insert(layers.end(), c.hidden_layers.begin(), c.hidden_layers.end());
  layers.push_back(layout::kInputDim);
  b.policy = std::make_shared<MlpPolicy>(layers, layout::kStateDim, layout::kStateDim,
                                         std::vector<int>{0, 1, 2});
  if (c.real_system == "hardware") {
    b.real = std::make_shared<HardwareLikeSystem>(c.nominal, c.hardware);
  } else if (c.real_system == "external") {
    std::shared_ptr<const MlpPolicy> policy = b.policy;
    b.real = std::make_shared<ExternalSystem>(
        c.external_command, c.external_timeout,
        [policy](const Vector& theta) { return policy_to_json(*policy, theta); },
        layout::kStateDim, layout::kInputDim);
  } else {
    b.real = std::make_shared<ModelRealSystem>(b.real_model);
  }
  const int n = layout::kStateDim, m = layout::kInputDim;
  TaskSpec& t = b.task;
  t.horizon = c.task.horizon;
  t.initial_state = hover_state(c.task.start_position);
  t.running_weight = Vector::Zero(n);
  t.terminal_weight = Vector::Zero(n);
  t.running_weight.segment<3>(layout::kPosition).setConstant(c.task.running_position_weight);
  t.terminal_weight.segment<3>(layout::kPosition).setConstant(c.task.terminal_position_weight);
  t.state_lower = Vector::Constant(n, -kInf);
  t.state_upper = Vector::Constant(n, kInf);
  t.state_lower.segment<3>(layout::kVelocity).setConstant(-c.task.max_velocity);
  t.state_upper.segment<3>(layout::kVelocity).setConstant(c.task.max_velocity);
  t.state_lower.segment<3>(layout::kAngularRate).setConstant(-c.task.max_angular_rate);
  t.state_upper.segment<3>(layout::kAngularRate).setConstant(c.task.max_angular_rate);
  t.input_lower = Vector::Constant(m, -kInf);
  t.input_upper = Vector::Constant(m, kInf);
  t.validate(n, m);
  b.waypoints = std::make_shared<BoxReferenceSampler>(waypoint_reference(c.task.waypoint_low),
                                                      waypoint_reference(c.task.waypoint_high));
  b.test_waypoints = std::make_shared<BoxReferenceSampler>(
      waypoint_reference(c.task.test_waypoint_low), waypoint_reference(c.task.test_waypoint_high));
  return b;
}

}  // namespace hygipo::quad
