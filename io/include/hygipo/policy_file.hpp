// Policy files (docs/formats.md): the hygipo-policy JSON document of an MLP policy.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "hygipo/mlp_policy.hpp"

namespace hygipo {

/// Policy files: {"format": "hygipo-policy", "version": 1, "layers": [...], "activation": "tanh",
/// "theta": [...]} (+ optional "reference_inputs"). Errors are InputError naming file and fix;
/// integers are range-checked before narrowing (no silent wrap), θ's size is checked against
/// the layers (mlp_parameter_count) and every entry must be finite.
struct PolicyFile {
  std::vector<int> layers;
  std::vector<int> reference_inputs;
  Vector theta;
};
PolicyFile read_policy_file(const std::string& path);
/// The hygipo-policy JSON document (docs/formats.md); `source` names it in error messages.
PolicyFile policy_from_json(const nlohmann::json& j, const std::string& source);
nlohmann::json policy_to_json(const MlpPolicy& policy, const Vector& theta);
void write_policy_file(const std::string& path, const MlpPolicy& policy, const Vector& theta);

}  // namespace hygipo
