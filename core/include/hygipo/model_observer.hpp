// A real system that measures only part of the nominal model's state. The model works on
// z = [x, e]: x (n entries) is measured, e (a pending command, a lagging actuator, …) is not.
// The unmeasured part is propagated by the nominal model from the measured one, an open-loop
// observer:
//   e_0 = the requested start's tail,   e_{t+1} = tail_q( f_A([x_t, e_t], u_t) ).
// With the inner system equal to f_A itself this reconstructs e exactly; with a real system it
// is the model's best guess of what it cannot see, and the lifted matrices are taken along it.
#pragma once

#include <memory>
#include <stdexcept>

#include "hygipo/interfaces.hpp"

namespace hygipo {

class ModelObservedSystem final : public RealSystem {
 public:
  /// `inner` flies `inner_policy` (the policy on x) whatever policy object the caller passes;
  /// `model` is f_A on z; the measured part is the first `measured_dim` entries.
  ModelObservedSystem(std::shared_ptr<const RealSystem> inner,
                      std::shared_ptr<const Policy> inner_policy,
                      std::shared_ptr<const NominalModel> model, int measured_dim)
      : inner_(std::move(inner)), policy_(std::move(inner_policy)), model_(std::move(model)),
        n_(measured_dim) {
    if (!inner_ || !policy_ || !model_) throw std::invalid_argument("ModelObservedSystem: null part");
    if (n_ < 1 || n_ >= model_->state_dim())
      throw std::invalid_argument("ModelObservedSystem: measured_dim must be in [1, model state_dim)");
  }
  Trajectory rollout(const Policy& p, const Vector& theta, const Vector& z0, const Vector& ref,
                     int horizon) const override {
    return rollout_seeded(p, theta, z0, ref, horizon, 0);
  }
  Trajectory rollout_seeded(const Policy&, const Vector& theta, const Vector& z0, const Vector& ref,
                            int horizon, std::uint64_t seed) const override {
    const int nz = model_->state_dim(), q = nz - n_;
    Trajectory in = inner_->rollout_seeded(*policy_, theta, z0.head(n_), ref.head(n_), horizon, seed);
    Trajectory out;
    out.reference = Vector::Zero(nz);
    out.reference.head(n_) = ref.head(n_);
    out.failure = in.failure;
    out.inputs = in.inputs;
    out.states.resize(nz, in.states.cols());
    out.states.topRows(n_) = in.states;
    out.states.col(0).tail(q) = z0.tail(q);
    Vector z_next(nz);
    for (Index t = 0; t + 1 < in.states.cols(); ++t) {
      model_->step(out.states.col(t), in.inputs.col(t), z_next);
      out.states.col(t + 1).tail(q) = z_next.tail(q);
    }
    return out;
  }
  bool concurrent_rollouts() const override { return inner_->concurrent_rollouts(); }

 private:
  std::shared_ptr<const RealSystem> inner_;
  std::shared_ptr<const Policy> policy_;
  std::shared_ptr<const NominalModel> model_;
  int n_;
};

}  // namespace hygipo
