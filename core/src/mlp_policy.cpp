#include "hygipo/mlp_policy.hpp"

#include <cmath>
#include <cstdio>

namespace hygipo {

struct MlpPolicy::Data final : PolicyData {
  std::vector<Vector> activations;  // a_0 = input, a_l = tanh(z_l) (hidden), a_L = output
  Matrix cotangent, next_cotangent; // ∂u/∂z_l (m × width_l)
  Vector tanh_slope;                // 1 − a_l² of the layer being back-propagated
};

namespace {

std::string shape_of(const std::vector<std::int64_t>& layers) {
  std::string s;
  for (size_t i = 0; i < layers.size(); ++i) s += (i ? "-" : "") + std::to_string(layers[i]);
  return s;
}

std::vector<std::int64_t> widened(const std::vector<int>& layers) {
  return {layers.begin(), layers.end()};
}

}  // namespace

std::int64_t mlp_parameter_count(const std::vector<std::int64_t>& layers,
                                 const std::string& source) {
  if (layers.size() < 2)
    throw InputError(source + ": layers need at least an input and an output size");
  for (std::int64_t w : layers)
    if (w <= 0 || w > kMaxPolicyParameters)
      throw InputError(source + ": layer size " + std::to_string(w) + " in layers " +
                       shape_of(layers) + " must be in [1, " +
                       std::to_string(kMaxPolicyParameters) + "]");
  // Each term is at most 2^31 · (2^31 + 1) < 2^63, and the sum stops growing past the limit,
  // so no intermediate overflows; the message's total is computed in double, which cannot.
  std::int64_t count = 0;
  for (size_t l = 1; l < layers.size() && count <= kMaxPolicyParameters; ++l)
    count += layers[l] * (layers[l - 1] + 1);
  if (count > kMaxPolicyParameters) {
    double total = 0;
    for (size_t l = 1; l < layers.size(); ++l)
      total += static_cast<double>(layers[l]) * (static_cast<double>(layers[l - 1]) + 1);
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.3g", total);
    throw InputError(source + ": layers " + shape_of(layers) + " need " + buf +
                     " parameters, more than the " + std::to_string(kMaxPolicyParameters) +
                     " supported (use smaller layers)");
  }
  return count;
}

MlpPolicy::MlpPolicy(std::vector<int> layers, int state_dim, int reference_dim,
                     std::vector<int> reference_inputs)
    : layers_(std::move(layers)),
      state_dim_(state_dim),
      reference_dim_(reference_dim),
      reference_inputs_(std::move(reference_inputs)) {
  num_params_ = static_cast<int>(mlp_parameter_count(widened(layers_), "policy"));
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

}  // namespace hygipo
