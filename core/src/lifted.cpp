#include "hygipo/lifted.hpp"

#include <chrono>

namespace hygipo {

namespace {
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}
void resize_if_needed(Matrix& M, Index rows, Index cols) {
  if (M.rows() != rows || M.cols() != cols) M.resize(rows, cols);
}
}  // namespace

SensitivityRows SensitivityRows::for_task(const TaskSpec& task) {
  return {task.cost_components(), task.constrained_states(), task.constrained_inputs()};
}

LinearizationWorkspace::LinearizationWorkspace(const NominalModel& model, const Policy& policy) {
  const int n = model.state_dim(), m = model.input_dim(), k = policy.num_params();
  f_x.resize(n, n);
  f_u.resize(n, m);
  h_x.resize(m, n);
  h_theta.resize(m, k);
  A.resize(n, n);
  m_prev.resize(n, k);
  m_next.resize(n, k);
  mx_prev.resize(n, n);
  mx_next.resize(n, n);
  n_theta.resize(m, k);
  u.resize(m);
  x_next.resize(n);
  policy_data = policy.make_data();
}

Linearizer::Linearizer(const NominalModel& model, const Policy& policy, SensitivityRows rows)
    : model_(model), policy_(policy), rows_(std::move(rows)) {}

LinearizationTimings Linearizer::compute(const Trajectory& traj, const Vector& theta,
                                         LinearizationWorkspace& ws,
                                         LiftedSensitivities& out, Matrix& residuals) const {
  const int n = model_.state_dim(), k = policy_.num_params();
  const Index N = traj.horizon();
  const auto nc = static_cast<Index>(rows_.cost_states.size());
  const auto ng = static_cast<Index>(rows_.constraint_states.size());
  const auto ni = static_cast<Index>(rows_.constraint_inputs.size());
  resize_if_needed(out.cost_theta, N * nc, k);
  resize_if_needed(out.cost_x0, N * nc, n);
  resize_if_needed(out.constraint_theta, N * ng, k);
  resize_if_needed(out.constraint_x0, N * ng, n);
  resize_if_needed(out.input_theta, N * ni, k);
  resize_if_needed(out.input_x0, N * ni, n);
  resize_if_needed(residuals, n, N);

  constexpr Index S = kLiftedStageSteps;
  resize_if_needed(ws.stage_cost, S * nc, k);
  resize_if_needed(ws.stage_constraint, S * ng, k);
  resize_if_needed(ws.stage_input, S * ni, k);

  LinearizationTimings timings;
  ws.m_prev.setZero();
  ws.mx_prev.setIdentity();
  for (Index t = 0; t < N; ++t) {
    auto t0 = Clock::now();
    const auto x = traj.states.col(t);
    policy_.jacobians(x, traj.reference, theta, *ws.policy_data, ws.u, ws.h_x, ws.h_theta);
    model_.linearize(x, traj.inputs.col(t), ws.x_next, ws.f_x, ws.f_u);
    residuals.col(t) = traj.states.col(t + 1) - ws.x_next;
    timings.jacobians_seconds += seconds_since(t0);

    t0 = Clock::now();
    // N_θ(t) = h_x M_θ(t−1) + h_θ;  M_θ(t) = f_x M_θ(t−1) + f_u N_θ(t)  (= A M + B).
    ws.n_theta = ws.h_theta;
    if (t > 0) ws.n_theta.noalias() += ws.h_x * ws.m_prev;
    ws.m_next.noalias() = ws.f_u * ws.n_theta;
    if (t > 0) ws.m_next.noalias() += ws.f_x * ws.m_prev;
    ws.A = ws.f_x;
    ws.A.noalias() += ws.f_u * ws.h_x;
    const Index s = t % S;  // position in the stage
    for (Index r = 0; r < ni; ++r) {
      const int i = rows_.constraint_inputs[r];
      ws.stage_input.row(s * ni + r) = ws.n_theta.row(i);
      out.input_x0.row(t * ni + r).noalias() = ws.h_x.row(i) * ws.mx_prev;
    }
    ws.mx_next.noalias() = ws.A * ws.mx_prev;
    for (Index r = 0; r < nc; ++r) {
      const int i = rows_.cost_states[r];
      ws.stage_cost.row(s * nc + r) = ws.m_next.row(i);
      out.cost_x0.row(t * nc + r) = ws.mx_next.row(i);
    }
    for (Index r = 0; r < ng; ++r) {
      const int i = rows_.constraint_states[r];
      ws.stage_constraint.row(s * ng + r) = ws.m_next.row(i);
      out.constraint_x0.row(t * ng + r) = ws.mx_next.row(i);
    }
    if (s == S - 1 || t == N - 1) {  // flush steps t − s … t
      const Index first = t - s, steps = s + 1;
      out.input_theta.middleRows(first * ni, steps * ni) = ws.stage_input.topRows(steps * ni);
      out.cost_theta.middleRows(first * nc, steps * nc) = ws.stage_cost.topRows(steps * nc);
      out.constraint_theta.middleRows(first * ng, steps * ng) = ws.stage_constraint.topRows(steps * ng);
    }
    ws.m_prev.swap(ws.m_next);
    ws.mx_prev.swap(ws.mx_next);
    timings.recursion_seconds += seconds_since(t0);
  }
  return timings;
}

}  // namespace hygipo
