#include "hygipo/mlp_policy.hpp"

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "hygipo/io.hpp"

namespace hygipo {

struct MlpPolicy::Data final : PolicyData {
  std::vector<Vector> activations;  // a_0 = input, a_l = tanh(z_l) (hidden), a_L = output
  Matrix cotangent, next_cotangent; // ∂u/∂z_l (m × width_l)
  Vector tanh_slope;                // 1 − a_l² of the layer being back-propagated
};

MlpPolicy::MlpPolicy(std::vector<int> layers, int state_dim, int reference_dim,
                     std::vector<int> reference_inputs)
    : layers_(std::move(layers)),
      state_dim_(state_dim),
      reference_dim_(reference_dim),
      reference_inputs_(std::move(reference_inputs)) {
  if (layers_.size() < 2) throw InputError("policy layers: need at least input and output sizes");
  for (int w : layers_)
    if (w <= 0) throw InputError("policy layers: every layer size must be positive");
  if (layers_.front() != state_dim_ + static_cast<int>(reference_inputs_.size()))
    throw InputError("policy layers: input size " + std::to_string(layers_.front()) +
                     " must equal state dimension " + std::to_string(state_dim_) + " + " +
                     std::to_string(reference_inputs_.size()) + " reference inputs");
  for (int r : reference_inputs_)
    if (r < 0 || r >= reference_dim_)
      throw InputError("policy reference_inputs: index " + std::to_string(r) + " out of range");
  Index offset = 0;
  for (size_t l = 1; l < layers_.size(); ++l) {
    weight_offset_.push_back(offset);
    offset += static_cast<Index>(layers_[l]) * layers_[l - 1];
    bias_offset_.push_back(offset);
    offset += layers_[l];
  }
  num_params_ = static_cast<int>(offset);
}

std::unique_ptr<PolicyData> MlpPolicy::make_data() const {
  auto d = std::make_unique<Data>();
  for (int w : layers_) d->activations.emplace_back(w);
  int widest = 0;
  for (int w : layers_) widest = std::max(widest, w);
  d->cotangent.resize(output_dim(), widest);
  d->next_cotangent.resize(output_dim(), widest);
  d->tanh_slope.resize(widest);
  return d;
}

Vector MlpPolicy::initial_parameters(Rng& rng) const {
  Vector theta(num_params_);
  for (size_t l = 1; l < layers_.size(); ++l) {
    const double bound = 1.0 / std::sqrt(static_cast<double>(layers_[l - 1]));
    const Index begin = weight_offset_[l - 1];
    const Index end = bias_offset_[l - 1] + layers_[l];
    for (Index i = begin; i < end; ++i) theta[i] = rng.uniform(-bound, bound);
  }
  return theta;
}

void MlpPolicy::forward(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& ref,
                        const Vector& theta, Data& d) const {
  Vector& a0 = d.activations[0];
  a0.head(state_dim_) = x;
  for (size_t i = 0; i < reference_inputs_.size(); ++i)
    a0[state_dim_ + static_cast<Index>(i)] = ref[reference_inputs_[i]];
  const size_t L = layers_.size() - 1;
  for (size_t l = 1; l <= L; ++l) {
    const int out = layers_[l], in = layers_[l - 1];
    Eigen::Map<const RowMatrix> W(theta.data() + weight_offset_[l - 1], out, in);
    Eigen::Map<const Vector> b(theta.data() + bias_offset_[l - 1], out);
    Vector& a = d.activations[l];
    a.noalias() = W * d.activations[l - 1];
    a += b;
    if (l < L) a = a.array().tanh();
  }
}

void MlpPolicy::evaluate(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& ref,
                         const Vector& theta, PolicyData& data, Eigen::Ref<Vector> u) const {
  auto& d = static_cast<Data&>(data);
  forward(x, ref, theta, d);
  u = d.activations.back();
}

// Backward pass with an m-column cotangent G_l = ∂u/∂z_l, starting at G_L = I:
//   ∂u/∂W_l[r, c] = G_l[:, r] a_{l−1}[c],  ∂u/∂b_l = G_l,
//   G_{l−1} = (G_l W_l) diag(1 − a_{l−1}²),  ∂u/∂a_0 = G_1 W_1.
void MlpPolicy::jacobians(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& ref,
                          const Vector& theta, PolicyData& data, Eigen::Ref<Vector> u,
                          Eigen::Ref<Matrix> du_dx, Eigen::Ref<Matrix> du_dtheta) const {
  auto& d = static_cast<Data&>(data);
  forward(x, ref, theta, d);
  u = d.activations.back();
  const int m = output_dim();
  const size_t L = layers_.size() - 1;
  d.cotangent.leftCols(m).setIdentity();
  for (size_t l = L; l >= 1; --l) {
    const int out = layers_[l], in = layers_[l - 1];
    const auto G = d.cotangent.leftCols(out);
    const Vector& a_prev = d.activations[l - 1];
    const Index w0 = weight_offset_[l - 1];
    for (int r = 0; r < out; ++r)
      du_dtheta.middleCols(w0 + static_cast<Index>(r) * in, in).noalias() =
          G.col(r) * a_prev.transpose();
    du_dtheta.middleCols(bias_offset_[l - 1], out) = G;
    Eigen::Map<const RowMatrix> W(theta.data() + w0, out, in);
    auto next = d.next_cotangent.leftCols(in);
    next.noalias() = G * W;
    if (l > 1) {
      // A plain vector operand: broadcasting an expression would allocate its evaluation.
      auto slope = d.tanh_slope.head(in);
      slope.array() = 1.0 - a_prev.array().square();
      next.array().rowwise() *= slope.array().transpose();
    }
    d.cotangent.leftCols(in) = next;
  }
  du_dx = d.cotangent.leftCols(state_dim_);
}

PolicyFile read_policy_file(const std::string& path) {
  return policy_from_json(read_json_file(path, "policy file"), "policy file " + path);
}

PolicyFile policy_from_json(const nlohmann::json& j, const std::string& source) {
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
  PolicyFile pf;
  if (!j.contains("layers") || !j["layers"].is_array()) fail("\"layers\" must be an array");
  for (const auto& v : j["layers"]) {
    if (!v.is_number_integer() || v.get<int>() <= 0) fail("\"layers\" must hold positive integers");
    pf.layers.push_back(v.get<int>());
  }
  if (pf.layers.size() < 2) fail("\"layers\" needs at least two sizes");
  if (j.contains("reference_inputs")) {
    if (!j["reference_inputs"].is_array()) fail("\"reference_inputs\" must be an array");
    for (const auto& v : j["reference_inputs"]) {
      if (!v.is_number_integer()) fail("\"reference_inputs\" must hold integers");
      pf.reference_inputs.push_back(v.get<int>());
    }
  }
  if (!j.contains("theta") || !j["theta"].is_array()) fail("\"theta\" must be an array of numbers");
  const auto& t = j["theta"];
  Index expected = 0;
  for (size_t l = 1; l < pf.layers.size(); ++l)
    expected += static_cast<Index>(pf.layers[l]) * (pf.layers[l - 1] + 1);
  if (static_cast<Index>(t.size()) != expected)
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
