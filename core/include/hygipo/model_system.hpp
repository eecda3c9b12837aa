// A simulated real system: rolls a policy out on any discrete model (the built-in f_R is the
// nominal dynamics source instantiated with mismatched parameters).
#pragma once

#include <memory>

#include "hygipo/interfaces.hpp"

namespace hygipo {

class ModelRealSystem final : public RealSystem {
 public:
  /// `divergence_bound`: a rollout whose state leaves |x|∞ ≤ bound is stopped and the rest of
  /// the trajectory is filled with NaN (reported as diverged, never used for learning).
  explicit ModelRealSystem(std::shared_ptr<const NominalModel> model,
                           double divergence_bound = 1e6);
  Trajectory rollout(const Policy& policy, const Vector& theta, const Vector& x0,
                     const Vector& ref, int horizon) const override;
  const NominalModel& model() const { return *model_; }

 private:
  std::shared_ptr<const NominalModel> model_;
  double divergence_bound_;
};

}  // namespace hygipo
