#include "hygipo/policy_file.hpp"
#include "hygipo/quadcopter/benchmark.hpp"

#include "hygipo/external_system.hpp"

#include <cmath>
#include <limits>
#include <set>

#include "hygipo/io.hpp"

namespace hygipo::quad {

namespace {
constexpr double kInf = std::numeric_limits<double>::infinity();

}  // namespace

void QuadParams::validate() const {
  BenchmarkConfig c;
  c.nominal = *this;
  check_config_ranges(c, {"simulation.dt", "simulation.gravity", "nominal.", "controller."});
  if (controller.min_vertical_force_factor >= controller.max_thrust_factor)
    throw SettingError("controller.min_vertical_force_factor", "must be below controller.max_thrust_factor");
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
        layout::kStateDim, layout::kInputDim,
        // What f_A assumes about the system: where it clamps commands, the onboard controller
        // it models and the command period. A process whose controller differs refuses the
        // request (serve; the bridge checks command_limit).
        nlohmann::json{{"command_limit", c.nominal.controller.command_limit},
                       {"controller", config_to_json(c)["controller"]},
                       {"command_period", b.command_period}},
        c.external);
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
  if (std::isfinite(c.task.max_tilt)) t.state_lower[layout::kRotation + 8] = std::cos(c.task.max_tilt);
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
