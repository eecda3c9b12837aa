// `hygipo serve`: the built-in simulators as an external real system (protocol
// "hygipo-rollout" v1, docs/protocol.md): one JSON request per stdin line, one reply per
// stdout line. Training through it gives the same results as training in-process.
#include <cmath>
#include <cstdint>
#include <iostream>

#include "hygipo/policy_file.hpp"
#include "hygipo/commands.hpp"
#include "hygipo/io.hpp"
#include "hygipo/quadcopter/benchmark.hpp"

namespace hygipo::app {

namespace {
Vector vector_of(const nlohmann::json& j, const char* key, Index size) {
  if (!j.contains(key) || !j[key].is_array() || static_cast<Index>(j[key].size()) != size)
    throw InputError(std::string("\"") + key + "\" must be an array of " + std::to_string(size) +
                     " numbers");
  Vector v(size);
  for (Index i = 0; i < size; ++i) {
    if (!j[key][i].is_number()) throw InputError(std::string("\"") + key + "\" must hold numbers");
    v[i] = j[key][i].get<double>();
  }
  return v;
}

/// Longest horizon served: the config reader's limit on task.horizon.
constexpr std::int64_t kMaxHorizon = 1000000;

/// req[key] as a 64-bit integer in [low, high]; nlohmann's get<int>() would wrap 2^32 + 5 to 5.
std::int64_t integer_of(const nlohmann::json& j, const char* key, std::int64_t low,
                        std::int64_t high) {
  const std::string range = "[" + std::to_string(low) + ", " + std::to_string(high) + "]";
  if (!j.contains(key) || !j[key].is_number_integer())
    throw InputError(std::string("\"") + key + "\" must be an integer in " + range);
  const nlohmann::json& v = j[key];
  const bool too_big =
      v.is_number_unsigned() && v.get<std::uint64_t>() > static_cast<std::uint64_t>(high);
  if (too_big || v.get<std::int64_t>() < low || v.get<std::int64_t>() > high)
    throw InputError(std::string("\"") + key + "\" is " + v.dump() + ", outside " + range);
  return v.get<std::int64_t>();
}

/// The request's seed: any 64-bit unsigned integer (default 0); a negative one is refused
/// rather than reinterpreted as a huge unsigned.
std::uint64_t seed_of(const nlohmann::json& j) {
  if (!j.contains("seed")) return 0;
  const nlohmann::json& v = j["seed"];
  if (!v.is_number_integer() || (!v.is_number_unsigned() && v.get<std::int64_t>() < 0))
    throw InputError("\"seed\" must be an integer in [0, 2^64 - 1]");
  return v.get<std::uint64_t>();
}

/// The learner's model f_A assumes the onboard controller (its controller section) and the
/// command period it sends; this system flies with the served config's. If they differ, f_A
/// would predict another closed loop than the one that flies and the learner's gradients would
/// be wrong for every request: refuse to fly, naming the first differing setting.
void check_model_assumptions(const nlohmann::json& req, const nlohmann::json& served_controller,
                             double served_period) {
  if (req.contains("controller")) {
    const nlohmann::json& theirs = req["controller"];
    if (!theirs.is_object())
      throw InputError("\"controller\" must be an object (the learner's controller section)");
    for (const auto& [key, mine] : served_controller.items())
      if (!theirs.contains(key) || theirs[key] != mine)
        throw InputError("the learner's controller." + key + " " +
                         (theirs.contains(key) ? theirs[key].dump() : std::string("(not sent)")) +
                         " differs from this system's " + mine.dump() +
                         " (the controller that flies): give both configs the same controller section");
    for (const auto& [key, value] : theirs.items())
      if (!served_controller.contains(key))
        throw InputError("the learner's controller." + key + " is unknown to this system; "
                         "serve with a hygipo that has the same controller settings");
  }
  if (req.contains("command_period")) {
    const nlohmann::json& p = req["command_period"];
    // Relative tolerance 1e-12: both sides compute dt · command_substeps.
    if (!p.is_number() || std::abs(p.get<double>() - served_period) > 1e-12 * served_period)
      throw InputError("the learner's command period " + p.dump() + " s differs from this system's " +
                       nlohmann::json(served_period).dump() +
                       " s: give both configs the same simulation.dt and simulation.command_substeps");
  }
}

/// Columns of m as arrays; non-finite entries (a diverged rollout) as null.
nlohmann::json columns(const Matrix& m) {
  nlohmann::json out = nlohmann::json::array();
  for (Index t = 0; t < m.cols(); ++t) {
    nlohmann::json c = nlohmann::json::array();
    for (Index i = 0; i < m.rows(); ++i)
      c.push_back(std::isfinite(m(i, t)) ? nlohmann::json(m(i, t)) : nlohmann::json(nullptr));
    out.push_back(std::move(c));
  }
  return out;
}
}  // namespace

int run_serve(const ServeOptions& o) {
  quad::BenchmarkConfig cfg;
  if (!o.config_path.empty()) cfg = quad::load_config(o.config_path);
  if (cfg.real_system == "external")
    throw InputError("serve: the config's real.system is \"external\"; serve a built-in system "
                     "(\"model\" or \"hardware\")");
  const quad::Benchmark bench = quad::make_benchmark(cfg);
  const Index n = bench.task.initial_state.size();
  const nlohmann::json served_controller = quad::config_to_json(cfg)["controller"];
  std::string line;
  while (std::getline(std::cin, line)) {
    nlohmann::json rep = {{"protocol", "hygipo-rollout"}, {"version", 1}};
    try {
      const nlohmann::json req = parse_json_text(line, "request");
      if (!req.is_object()) throw InputError("request is not a JSON object");
      // The learner is stopping (docs/protocol.md, "Shutdown"): nothing to land, exit.
      if (req.contains("type") && req["type"] == "shutdown") return 0;
      if (req.contains("id")) rep["id"] = req["id"];
      // Compared as JSON values: value<int>("version") would wrap 2^32 + 1 to 1.
      if (!req.contains("protocol") || req["protocol"] != "hygipo-rollout" ||
          !req.contains("version") || req["version"] != 1)
        throw InputError("request is not protocol hygipo-rollout version 1");
      const PolicyFile pf = policy_from_json(req.at("policy"), "request policy");
      if (pf.layers != bench.policy->layers())
        throw InputError("request policy: layers do not match the served config's network");
      const auto horizon = static_cast<int>(integer_of(req, "horizon", 1, kMaxHorizon));
      // The learner's model clamps commands at its controller.command_limit; this system's
      // controller clamps at the served config's. If they differ the learner would use a wrong
      // ∂f/∂u for every command between the two limits: refuse to fly.
      if (req.contains("command_limit")) {
        const double served = cfg.nominal.controller.command_limit;
        if (!req["command_limit"].is_number())
          throw InputError("\"command_limit\" must be a number (the learner's controller.command_limit)");
        if (req["command_limit"].get<double>() != served)
          throw InputError("the learner's controller.command_limit " + req["command_limit"].dump() +
                           " differs from this system's " + nlohmann::json(served).dump() +
                           " (it clamps commands there): give both configs the same "
                           "controller.command_limit");
      }
      check_model_assumptions(req, served_controller, bench.command_period);
      const Trajectory tr = bench.real->rollout_seeded(
          *bench.policy, pf.theta, vector_of(req, "start_state", n), vector_of(req, "reference", n),
          horizon, seed_of(req));
      rep["states"] = columns(tr.states);
      rep["inputs"] = columns(tr.inputs);
    } catch (const std::exception& e) {
      rep["error"] = e.what();
    }
    // Replacing invalid UTF-8 (echoed from a hostile request) keeps dump() from throwing.
    std::cout << rep.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) << '\n'
              << std::flush;
  }
  return 0;
}

}  // namespace hygipo::app
