#include "hygipo/lifted.hpp"

#include <algorithm>
#include <chrono>

#include "lifted_kernel.hpp"

namespace hygipo {

namespace {
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}
void resize_if_needed(Matrix& M, Index rows, Index cols) {
  if (M.rows() != rows || M.cols() != cols) M.resize(rows, cols);
}
/// out(first … first + rows − 1, j) ← stage(0 … rows − 1, j) for every column j.
void flush_stage(const Matrix& stage, Index rows, Matrix& out, Index first) {
  if (rows == 0) return;
  for (Index j = 0; j < out.cols(); ++j)
    detail::copy_streaming(stage.data() + j * stage.rows(), out.data() + j * out.rows() + first, rows);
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
  mx_prev.resize(n, n);
  mx_next.resize(n, n);
  u.resize(m);
  x_next.resize(n);
  policy_data = policy.make_data();
}

Linearizer::Linearizer(const NominalModel& model, const Policy& policy, SensitivityRows rows,
                       RecursionKernel kernel)
    : model_(model), policy_(policy), rows_(std::move(rows)) {
  if (kernel == RecursionKernel::blocked)
    blocked_rows_ = detail::blocked_lifted_rows(model_.state_dim() +
                                                static_cast<Index>(rows_.constraint_inputs.size()));
}

LinearizationTimings Linearizer::compute(const Trajectory& traj, const Vector& theta,
                                         LinearizationWorkspace& ws,
                                         LiftedSensitivities& out, Matrix& residuals) const {
  const int n = model_.state_dim(), m = model_.input_dim(), k = policy_.num_params();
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
  if (blocked_rows_ > 0) {
    resize_if_needed(ws.columns, blocked_rows_, k);
    resize_if_needed(ws.closed_loop, blocked_rows_, n + m);
    ws.columns.setZero();  // M_θ(−1) = 0
    // The padding rows stay zero, and row n + r's right part is e_iᵀ at every step.
    ws.closed_loop.setZero();
    for (Index r = 0; r < ni; ++r) ws.closed_loop(n + r, n + rows_.constraint_inputs[r]) = 1.0;
  } else {
    resize_if_needed(ws.m_prev, n, k);
    resize_if_needed(ws.m_next, n, k);
    resize_if_needed(ws.n_theta, m, k);
    ws.m_prev.setZero();
  }
  ws.mx_prev.setIdentity();
  for (Index t = 0; t < N; ++t) {
    auto t0 = Clock::now();
    const auto x = traj.states.col(t);
    policy_.jacobians(x, traj.reference, theta, *ws.policy_data, ws.u, ws.h_x, ws.h_theta);
    model_.linearize(x, traj.inputs.col(t), ws.x_next, ws.f_x, ws.f_u);
    residuals.col(t) = traj.states.col(t + 1) - ws.x_next;
    timings.jacobians_seconds += seconds_since(t0);

    t0 = Clock::now();
    ws.A = ws.f_x;
    ws.A.noalias() += ws.f_u * ws.h_x;
    const Index s = t % S;  // position in the stage
    for (Index r = 0; r < ni; ++r) {
      const int i = rows_.constraint_inputs[r];
      out.input_x0.row(t * ni + r).noalias() = ws.h_x.row(i) * ws.mx_prev;
    }
    ws.mx_next.noalias() = ws.A * ws.mx_prev;
    for (Index r = 0; r < nc; ++r) out.cost_x0.row(t * nc + r) = ws.mx_next.row(rows_.cost_states[r]);
    for (Index r = 0; r < ng; ++r)
      out.constraint_x0.row(t * ng + r) = ws.mx_next.row(rows_.constraint_states[r]);
    if (blocked_rows_ > 0)
      recursion_step_blocked(t, ws);
    else
      recursion_step_reference(t, ws);
    if (s == S - 1 || t == N - 1) {  // flush steps t − s … t
      const Index first = t - s, steps = s + 1;
      flush_stage(ws.stage_input, steps * ni, out.input_theta, first * ni);
      flush_stage(ws.stage_cost, steps * nc, out.cost_theta, first * nc);
      flush_stage(ws.stage_constraint, steps * ng, out.constraint_theta, first * ng);
    }
    ws.mx_prev.swap(ws.mx_next);
    timings.recursion_seconds += seconds_since(t0);
  }
  detail::finish_streaming_copies();
  return timings;
}

void Linearizer::recursion_step_reference(Index t, LinearizationWorkspace& ws) const {
  // N_θ(t) = h_x M_θ(t−1) + h_θ;  M_θ(t) = f_x M_θ(t−1) + f_u N_θ(t)  (= A M + B).
  ws.n_theta = ws.h_theta;
  if (t > 0) ws.n_theta.noalias() += ws.h_x * ws.m_prev;
  ws.m_next.noalias() = ws.f_u * ws.n_theta;
  if (t > 0) ws.m_next.noalias() += ws.f_x * ws.m_prev;
  const Index s = t % kLiftedStageSteps;
  const auto nc = static_cast<Index>(rows_.cost_states.size());
  const auto ng = static_cast<Index>(rows_.constraint_states.size());
  const auto ni = static_cast<Index>(rows_.constraint_inputs.size());
  for (Index r = 0; r < ni; ++r) ws.stage_input.row(s * ni + r) = ws.n_theta.row(rows_.constraint_inputs[r]);
  for (Index r = 0; r < nc; ++r) ws.stage_cost.row(s * nc + r) = ws.m_next.row(rows_.cost_states[r]);
  for (Index r = 0; r < ng; ++r)
    ws.stage_constraint.row(s * ng + r) = ws.m_next.row(rows_.constraint_states[r]);
  ws.m_prev.swap(ws.m_next);
}

void Linearizer::recursion_step_blocked(Index t, LinearizationWorkspace& ws) const {
  const int n = model_.state_dim(), m = model_.input_dim(), k = policy_.num_params();
  const Index s = t % kLiftedStageSteps;
  const auto nc = static_cast<Index>(rows_.cost_states.size());
  const auto ng = static_cast<Index>(rows_.constraint_states.size());
  const auto ni = static_cast<Index>(rows_.constraint_inputs.size());
  // C = [A | ∂f_A/∂u] on rows 0 … n−1; row n + r = [∂h_i/∂x | e_iᵀ] gives N_θ's kept row i from
  // the same column [M_θ(t−1); ∂h/∂θ] (e_iᵀ and the zero padding rows are set in compute()).
  ws.closed_loop.topLeftCorner(n, n) = ws.A;
  ws.closed_loop.block(0, n, n, m) = ws.f_u;
  for (Index r = 0; r < ni; ++r)
    ws.closed_loop.block(n + r, 0, 1, n) = ws.h_x.row(rows_.constraint_inputs[r]);
  const Index R = blocked_rows_;
  const double* C = ws.closed_loop.data();
  double* X = ws.columns.data();
  const double* H = ws.h_theta.data();
  // Chunks of columns small enough to stay in L1 between the product and the row gathering.
  constexpr Index kChunk = 64;
  for (Index first = 0; first < k; first += kChunk) {
    const Index last = std::min<Index>(first + kChunk, k);
    detail::lifted_columns(R, n + ni, C, n, m, X, H, first, last);
    for (Index j = first; j < last; ++j) {
      const double* col = X + j * R;
      double* cost = ws.stage_cost.data() + j * ws.stage_cost.rows() + s * nc;
      for (Index r = 0; r < nc; ++r) cost[r] = col[rows_.cost_states[r]];
      double* con = ws.stage_constraint.data() + j * ws.stage_constraint.rows() + s * ng;
      for (Index r = 0; r < ng; ++r) con[r] = col[rows_.constraint_states[r]];
      double* in = ws.stage_input.data() + j * ws.stage_input.rows() + s * ni;
      for (Index r = 0; r < ni; ++r) in[r] = col[n + r];
    }
  }
}

}  // namespace hygipo
