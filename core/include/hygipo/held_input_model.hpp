// A model whose step is k steps of another with the input held (zero-order hold): the command
// period of a policy that runs slower than the simulation/controller rate (e.g. 50 Hz commands
// over a 200 Hz controller, k = 4). Its Jacobians are those of the composition,
//   A = A_{k−1} ⋯ A_0,   B = Σ_i A_{k−1} ⋯ A_{i+1} B_i,
// so the lifted matrices, the cost and the constraints are per command step.
#pragma once

#include <memory>
#include <stdexcept>

#include "hygipo/interfaces.hpp"

namespace hygipo {

class HeldInputModel final : public NominalModel {
 public:
  HeldInputModel(std::shared_ptr<const NominalModel> base, int substeps)
      : base_(std::move(base)), k_(substeps) {
    if (!base_) throw std::invalid_argument("HeldInputModel: no base model");
    if (k_ < 1) throw InputError("substeps must be >= 1");
  }
  int state_dim() const override { return base_->state_dim(); }
  int input_dim() const override { return base_->input_dim(); }
  int substeps() const { return k_; }
  const NominalModel& base() const { return *base_; }

  void step(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
            Eigen::Ref<Vector> x_next) const override {
    Vector a = x, b(x.size());
    for (int i = 0; i < k_; ++i) {
      base_->step(a, u, b);
      a.swap(b);
    }
    x_next = a;
  }

  void linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                 Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                 Eigen::Ref<Matrix> B) const override {
    const Index n = x.size(), m = u.size();
    Vector a = x, b(n);
    Matrix Ai(n, n), Bi(n, m);
    A.setIdentity();
    B.setZero();
    for (int i = 0; i < k_; ++i) {
      base_->linearize(a, u, b, Ai, Bi);
      B = Ai * B + Bi;  // before A: uses A_i and the old B
      A = Ai * A;
      a.swap(b);
    }
    x_next = a;
  }

 private:
  std::shared_ptr<const NominalModel> base_;
  int k_;
};

}  // namespace hygipo
