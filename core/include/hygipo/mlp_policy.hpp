// Multilayer perceptron policy u = h([x, x_ref[S]]; θ): tanh hidden layers, linear output.
// θ is flat in PyTorch state_dict order: W1 (out×in, row-major), b1, W2, b2, …; the default
// initialization is nn.Linear's, every weight and bias ~ U(−1/√fan_in, 1/√fan_in).
#pragma once

#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "hygipo/interfaces.hpp"

namespace hygipo {

/// Largest θ supported: parameters are counted and indexed with int.
inline constexpr std::int64_t kMaxPolicyParameters = std::numeric_limits<int>::max();

/// Σ_l layers[l]·(layers[l−1] + 1), the parameter count of an MLP with these layer sizes,
/// computed without overflow. InputError naming `source` and the sizes when there are fewer
/// than two layers, a size is not positive, or the count exceeds kMaxPolicyParameters (the
/// message gives the count).
std::int64_t mlp_parameter_count(const std::vector<std::int64_t>& layers,
                                 const std::string& source);

class MlpPolicy final : public Policy {
 public:
  /// layers = {input, hidden…, output}; input must equal state_dim + reference_inputs.size();
  /// reference_inputs are the components of x_ref fed to the network after x.
  MlpPolicy(std::vector<int> layers, int state_dim, int reference_dim,
            std::vector<int> reference_inputs);

  int state_dim() const override { return state_dim_; }
  int reference_dim() const override { return reference_dim_; }
  int output_dim() const override { return layers_.back(); }
  int num_params() const override { return num_params_; }
  const std::vector<int>& layers() const { return layers_; }
  const std::vector<int>& reference_inputs() const { return reference_inputs_; }

  std::unique_ptr<PolicyData> make_data() const override;
  Vector initial_parameters(Rng& rng) const override;
  void evaluate(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& ref,
                const Vector& theta, PolicyData& data, Eigen::Ref<Vector> u) const override;
  void jacobians(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& ref,
                 const Vector& theta, PolicyData& data, Eigen::Ref<Vector> u,
                 Eigen::Ref<Matrix> du_dx, Eigen::Ref<Matrix> du_dtheta) const override;

 private:
  struct Data;
  void forward(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& ref,
               const Vector& theta, Data& d) const;
  std::vector<int> layers_;
  int state_dim_, reference_dim_;
  std::vector<int> reference_inputs_;
  std::vector<Index> weight_offset_, bias_offset_;
  int num_params_ = 0;
};

}  // namespace hygipo
