#include "hygipo/model_system.hpp"

#include <limits>

namespace hygipo {

ModelRealSystem::ModelRealSystem(std::shared_ptr<const NominalModel> model,
                                 double divergence_bound)
    : model_(std::move(model)), divergence_bound_(divergence_bound) {}

Trajectory ModelRealSystem::rollout(const Policy& policy, const Vector& theta, const Vector& x0,
                                    const Vector& ref, int horizon) const {
  const int n = model_->state_dim(), m = model_->input_dim();
  Trajectory traj;
  traj.reference = ref;
  traj.states.resize(n, horizon + 1);
  traj.inputs.resize(m, horizon);
  traj.states.col(0) = x0;
  auto data = policy.make_data();
  Vector u(m), x_next(n);
  for (int t = 0; t < horizon; ++t) {
    policy.evaluate(traj.states.col(t), ref, theta, *data, u);
    traj.inputs.col(t) = u;
    model_->step(traj.states.col(t), u, x_next);
    traj.states.col(t + 1) = x_next;
    if (!x_next.allFinite() || x_next.lpNorm<Eigen::Infinity>() > divergence_bound_) {
      const double nan = std::numeric_limits<double>::quiet_NaN();
      traj.states.rightCols(horizon - t).setConstant(nan);
      traj.inputs.rightCols(horizon - t - 1).setConstant(nan);
      break;
    }
  }
  return traj;
}

}  // namespace hygipo
