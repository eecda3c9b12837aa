// A command that acts one command period late (the latency of a ground-station policy),
// modelled exactly by augmenting the state with the pending command: z = [x, u_prev],
//   z_{t+1} = [f(x_t, u_prev,t), u_t],   A = [[f_x, f_u], [0, 0]],   B = [[0], [I]].
// The policy still sees only x (its Jacobian w.r.t. u_prev is zero, StatePrefixPolicy), and a
// real system's measured trajectories are augmented with their previous commands by
// ModelObservedSystem (u_prev,0 = 0: hover).
#pragma once

#include <memory>

#include "hygipo/interfaces.hpp"

namespace hygipo {

class DelayedCommandModel final : public NominalModel {
 public:
  explicit DelayedCommandModel(std::shared_ptr<const NominalModel> base) : base_(std::move(base)) {}
  int state_dim() const override { return base_->state_dim() + base_->input_dim(); }
  int input_dim() const override { return base_->input_dim(); }
  void step(const Eigen::Ref<const Vector>& z, const Eigen::Ref<const Vector>& u,
            Eigen::Ref<Vector> z_next) const override {
    const Index n = base_->state_dim(), m = base_->input_dim();
    Vector x_next(n);
    base_->step(z.head(n), z.tail(m), x_next);
    z_next.head(n) = x_next;
    z_next.tail(m) = u;
  }
  void linearize(const Eigen::Ref<const Vector>& z, const Eigen::Ref<const Vector>& u,
                 Eigen::Ref<Vector> z_next, Eigen::Ref<Matrix> A, Eigen::Ref<Matrix> B) const override {
    const Index n = base_->state_dim(), m = base_->input_dim();
    Vector x_next(n);
    Matrix fx(n, n), fu(n, m);
    base_->linearize(z.head(n), z.tail(m), x_next, fx, fu);
    z_next.head(n) = x_next;
    z_next.tail(m) = u;
    A.setZero();
    A.topLeftCorner(n, n) = fx;
    A.topRightCorner(n, m) = fu;
    B.setZero();
    B.bottomRows(m).setIdentity();
  }

 private:
  std::shared_ptr<const NominalModel> base_;
};

/// A policy on x used on an augmented state [x, e] (it ignores e).
class StatePrefixPolicy final : public Policy {
 public:
  StatePrefixPolicy(std::shared_ptr<const Policy> inner, int extra)
      : inner_(std::move(inner)), extra_(extra) {}
  int state_dim() const override { return inner_->state_dim() + extra_; }
  int reference_dim() const override { return inner_->reference_dim(); }
  int output_dim() const override { return inner_->output_dim(); }
  int num_params() const override { return inner_->num_params(); }
  std::unique_ptr<PolicyData> make_data() const override { return inner_->make_data(); }
  Vector initial_parameters(Rng& rng) const override { return inner_->initial_parameters(rng); }
  void evaluate(const Eigen::Ref<const Vector>& z, const Eigen::Ref<const Vector>& ref,
                const Vector& theta, PolicyData& data, Eigen::Ref<Vector> u) const override {
    inner_->evaluate(z.head(inner_->state_dim()), ref.head(inner_->reference_dim()), theta, data, u);
  }
  void jacobians(const Eigen::Ref<const Vector>& z, const Eigen::Ref<const Vector>& ref,
                 const Vector& theta, PolicyData& data, Eigen::Ref<Vector> u,
                 Eigen::Ref<Matrix> du_dz, Eigen::Ref<Matrix> du_dtheta) const override {
    const int n = inner_->state_dim();
    du_dz.setZero();
    inner_->jacobians(z.head(n), ref.head(inner_->reference_dim()), theta, data, u,
                      du_dz.leftCols(n), du_dtheta);
  }
  const Policy& inner() const { return *inner_; }

 private:
  std::shared_ptr<const Policy> inner_;
  int extra_;
};

}  // namespace hygipo
