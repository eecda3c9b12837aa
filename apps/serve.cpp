// `hygipo serve`: the built-in simulators as an external real system (protocol
// "hygipo-rollout" v1, docs/protocol.md): one JSON request per stdin line, one reply per
// stdout line. Training through it gives the same results as training in-process.
#include <iostream>

#include "commands.hpp"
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
  std::string line;
  while (std::getline(std::cin, line)) {
    nlohmann::json rep = {{"protocol", "hygipo-rollout"}, {"version", 1}};
    try {
      const nlohmann::json req = nlohmann::json::parse(line, nullptr, false);
      if (req.is_discarded() || !req.is_object()) throw InputError("request is not a JSON object");
      if (req.contains("id")) rep["id"] = req["id"];
      if (req.value("protocol", "") != "hygipo-rollout" || req.value("version", 0) != 1)
        throw InputError("request is not protocol hygipo-rollout version 1");
      const PolicyFile pf = policy_from_json(req.at("policy"), "request policy");
      if (pf.layers != bench.policy->layers())
        throw InputError("request policy: layers do not match the served config's network");
      if (!req.contains("horizon") || !req["horizon"].is_number_integer() || req["horizon"] < 1)
        throw InputError("\"horizon\" must be a positive integer");
      const Trajectory tr = bench.real->rollout_seeded(
          *bench.policy, pf.theta, vector_of(req, "start_state", n), vector_of(req, "reference", n),
          req["horizon"].get<int>(), req.value("seed", std::uint64_t{0}));
      rep["states"] = columns(tr.states);
      rep["inputs"] = columns(tr.inputs);
    } catch (const std::exception& e) {
      rep["error"] = e.what();
    }
    std::cout << rep.dump() << '\n' << std::flush;
  }
  return 0;
}

}  // namespace hygipo::app
