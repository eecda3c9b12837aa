// A second, tiny system for the core's tests: a planar double integrator with a smoothly
// saturating acceleration command and linear drag. Mismatch between model and "real" system is
// in mass and drag. It proves the core is generic (nothing quadcopter-specific is used).
#pragma once

#include <cmath>
#include <limits>

#include "hygipo/autodiff_model.hpp"
#include "hygipo/mlp_policy.hpp"
#include "hygipo/model_system.hpp"

namespace hygipo::test_systems {

struct DoubleIntegrator {
  static constexpr int kStateDim = 4;  // [p_x, p_y, v_x, v_y]
  static constexpr int kInputDim = 2;  // acceleration command (before saturation)
  double mass = 1.0;
  double drag = 0.1;   // 1/s
  double dt = 0.05;    // s
  template <class T>
  Eigen::Matrix<T, 4, 1> step(const Eigen::Matrix<T, 4, 1>& x, const Eigen::Matrix<T, 2, 1>& u) const {
    using std::tanh;
    Eigen::Matrix<T, 4, 1> y;
    for (int i = 0; i < 2; ++i) {
      const T a = T(2.0) * tanh(u[i] * 0.5) / mass - drag * x[2 + i];
      y[i] = x[i] + dt * x[2 + i] + (0.5 * dt * dt) * a;
      y[2 + i] = x[2 + i] + dt * a;
    }
    return y;
  }
};

using DoubleIntegratorModel = AutoDiffModel<DoubleIntegrator>;

inline TaskSpec double_integrator_task(int horizon = 40) {
  const double inf = std::numeric_limits<double>::infinity();
  TaskSpec t;
  t.horizon = horizon;
  t.initial_state = Vector::Zero(4);
  t.running_weight = (Vector(4) << 1, 1, 0, 0).finished();
  t.terminal_weight = (Vector(4) << 100, 100, 0, 0).finished();
  t.state_lower = (Vector(4) << -inf, -inf, -1.5, -1.5).finished();
  t.state_upper = (Vector(4) << inf, inf, 1.5, 1.5).finished();
  t.input_lower = Vector::Constant(2, -inf);
  t.input_upper = Vector::Constant(2, inf);
  return t;
}

inline std::shared_ptr<MlpPolicy> double_integrator_policy() {
  return std::make_shared<MlpPolicy>(std::vector<int>{6, 8, 2}, 4, 4, std::vector<int>{0, 1});
}

}  // namespace hygipo::test_systems
