#include "hygipo/policy_file.hpp"

#include <cmath>
#include <cstdint>
#include <limits>

#include "hygipo/io.hpp"
#include "hygipo/types.hpp"

namespace hygipo {

PolicyFile read_policy_file(const std::string& path) {
  return policy_from_json(read_json_file(path, "policy file"), "policy file " + path);
}

PolicyFile policy_from_json(const nlohmann::json& j, const std::string& source) {
  using json = nlohmann::json;
  auto fail = [&](const std::string& what) {
    throw InputError(source + ": " + what +
                     " (expected {\"format\": \"hygipo-policy\", \"version\": 1, \"layers\": "
                     "[21, 32, 32, 3], \"activation\": \"tanh\", \"theta\": [...]})");
  };
  if (!j.is_object()) fail("top level is not a JSON object");
  if (!j.contains("format") || j["format"] != "hygipo-policy")
    fail("\"format\" must be \"hygipo-policy\"");
  if (!j.contains("version") || !j["version"].is_number_integer() || j["version"] != 1)
    fail("\"version\" must be 1");
  if (j.contains("activation") && j["activation"] != "tanh") fail("\"activation\" must be \"tanh\"");
  // Integers are read as 64-bit and range-checked here: get<int>() would wrap 4294967317 to 21.
  auto small_integer = [&](const json& v, std::int64_t low, std::int64_t high,
                           const std::string& what) {
    const std::string range = "[" + std::to_string(low) + ", " + std::to_string(high) + "]";
    if (!v.is_number_integer()) fail(what + " must hold integers in " + range);
    const bool too_big =
        v.is_number_unsigned() && v.get<std::uint64_t>() > static_cast<std::uint64_t>(high);
    if (too_big || v.get<std::int64_t>() < low || v.get<std::int64_t>() > high)
      fail(what + " holds " + v.dump() + ", outside " + range);
    return v.get<std::int64_t>();
  };
  PolicyFile pf;
  if (!j.contains("layers") || !j["layers"].is_array()) fail("\"layers\" must be an array");
  std::vector<std::int64_t> layers;
  for (const auto& v : j["layers"])
    layers.push_back(small_integer(v, 1, kMaxPolicyParameters, "\"layers\""));
  if (layers.size() < 2) fail("\"layers\" needs at least two sizes");
  const std::int64_t expected = mlp_parameter_count(layers, source);
  pf.layers.assign(layers.begin(), layers.end());
  if (j.contains("reference_inputs")) {
    if (!j["reference_inputs"].is_array()) fail("\"reference_inputs\" must be an array");
    for (const auto& v : j["reference_inputs"])
      pf.reference_inputs.push_back(static_cast<int>(
          small_integer(v, 0, std::numeric_limits<int>::max(), "\"reference_inputs\"")));
  }
  if (!j.contains("theta") || !j["theta"].is_array()) fail("\"theta\" must be an array of numbers");
  const auto& t = j["theta"];
  if (static_cast<std::int64_t>(t.size()) != expected)
    fail("\"theta\" has " + std::to_string(t.size()) + " numbers but layers need " +
         std::to_string(expected));
  pf.theta.resize(expected);
  for (Index i = 0; i < expected; ++i) {
    if (!t[i].is_number()) fail("\"theta\"[" + std::to_string(i) + "] is not a number");
    pf.theta[i] = t[i].get<double>();
    if (!std::isfinite(pf.theta[i])) fail("\"theta\"[" + std::to_string(i) + "] is not finite");
  }
  return pf;
}

nlohmann::json policy_to_json(const MlpPolicy& policy, const Vector& theta) {
  nlohmann::json j;
  j["format"] = "hygipo-policy";
  j["version"] = 1;
  j["layers"] = policy.layers();
  j["activation"] = "tanh";
  j["reference_inputs"] = policy.reference_inputs();
  j["theta"] = std::vector<double>(theta.data(), theta.data() + theta.size());
  return j;
}

void write_policy_file(const std::string& path, const MlpPolicy& policy, const Vector& theta) {
  write_text_file_atomic(path, policy_to_json(policy, theta).dump() + "\n");
}

}  // namespace hygipo
