// A model whose step is k steps of another with the input held (zero-order hold): the command
// period of a policy that runs slower than the simulation/controller rate (e.g. 50 Hz commands
// over a 200 Hz controller, k = 4). Its Jacobians are those of the composition,
//   A = A_{k−1} ⋯ A_0,   B = Σ_i A_{k−1} ⋯ A_{i+1} B_i,
// so the lifted matrices, the cost and the constraints are per command step.
#pragma once

#include <cstddef>
#include <memory>
#include <stdexcept>
#include <vector>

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
    const ScratchLease lease(x.size(), u.size());
    Scratch& s = *lease;
    s.a = x;
    for (int i = 0; i < k_; ++i) {
      base_->step(s.a, u, s.b);
      s.a.swap(s.b);
    }
    x_next = s.a;
  }

  void linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                 Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                 Eigen::Ref<Matrix> B) const override {
    const ScratchLease lease(x.size(), u.size());
    Scratch& s = *lease;
    base_->linearize(x, u, s.b, A, B);  // A_0, B_0
    for (int i = 1; i < k_; ++i) {
      s.a.swap(s.b);
      base_->linearize(s.a, u, s.b, s.Ai, s.Bi);
      s.product_B.noalias() = s.Ai * B;  // before A: uses A_i and the old B
      B = s.product_B + s.Bi;
      s.product_A.noalias() = s.Ai * A;
      A = s.product_A;
    }
    x_next = s.b;
  }

 private:
  /// Per-thread buffers (the model is shared by the learner's threads), sized once; one set
  /// per nesting level, in case a held-input model ends up inside another's base model.
  struct Scratch {
    Vector a, b;
    Matrix Ai, Bi, product_A, product_B;
  };
  struct ScratchPool {
    std::vector<std::unique_ptr<Scratch>> levels;
    std::size_t depth = 0;
  };
  class ScratchLease {
   public:
    ScratchLease(Index n, Index m) : pool_(pool()) {
      if (pool_.depth == pool_.levels.size()) pool_.levels.push_back(std::make_unique<Scratch>());
      Scratch& s = *pool_.levels[pool_.depth++];
      if (s.a.size() != n || s.Bi.cols() != m) {
        s.a.resize(n);
        s.b.resize(n);
        s.Ai.resize(n, n);
        s.product_A.resize(n, n);
        s.Bi.resize(n, m);
        s.product_B.resize(n, m);
      }
      scratch_ = &s;
    }
    ~ScratchLease() { --pool_.depth; }
    ScratchLease(const ScratchLease&) = delete;
    ScratchLease& operator=(const ScratchLease&) = delete;
    Scratch& operator*() const { return *scratch_; }

   private:
    static ScratchPool& pool() {
      thread_local ScratchPool p;
      return p;
    }
    ScratchPool& pool_;
    Scratch* scratch_ = nullptr;
  };

  std::shared_ptr<const NominalModel> base_;
  int k_;
};

}  // namespace hygipo
