#include "hygipo/learner.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "hygipo/blas.hpp"

namespace hygipo {

namespace {
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}
}  // namespace

void TrustRegionSettings::validate() const {
  auto bad = [](const std::string& m) { throw InputError("trust_region." + m); };
  if (!(initial_radius > 0)) bad("initial_radius must be > 0 (e.g. 0.02)");
  if (!(min_radius > 0)) bad("min_radius must be > 0");
  if (!(max_radius >= initial_radius)) bad("max_radius must be >= initial_radius");
  if (!(min_radius <= initial_radius)) bad("min_radius must be <= initial_radius");
  if (!(shrink_factor > 0 && shrink_factor < 1)) bad("shrink_factor must be in (0, 1)");
  if (!(grow_factor >= 1)) bad("grow_factor must be >= 1");
  if (!(accept_ratio < grow_ratio)) bad("accept_ratio must be below grow_ratio");
  if (max_reoptimizations < 0) bad("max_reoptimizations must be >= 0");
  if (!(constraint_tolerance >= 0)) bad("constraint_tolerance must be >= 0");
  if (!(realized_increase_factor == 0 || realized_increase_factor >= 1))
    bad("realized_increase_factor must be 0 (off) or >= 1");
  if (!(rollback_factor == 0 || rollback_factor >= 1)) bad("rollback_factor must be 0 (off) or >= 1");
}

void LearnerSettings::validate() const {
  trust_region.validate();
  qp.validate();
  if (replay_batches < 0) throw InputError("learner.replay_batches must be >= 0");
  if (!(replay_decay > 0 && replay_decay <= 1))
    throw InputError("learner.replay_decay must be in (0, 1]");
  if (!(step_regularization > 0))
    throw InputError("learner.step_regularization must be > 0 (it makes the QP strictly convex)");
  if (!(output_regularization >= 0))
    throw InputError("learner.output_regularization must be >= 0 (0: off)");
  if (threads < 1) throw InputError("threads must be >= 1");
}

/// Quadratic model q(θ̂) = c0 + ½θ̂ᵀHθ̂ + gᵀθ̂ of the batch's mean predicted cost, built at θ.
struct Learner::BatchModel {
  Matrix H;
  Vector g;
  double c0 = 0;
  Vector theta;
  std::vector<RowBlock> blocks;  // constraint rows of the current batch (point into lifted_)
  double value(const Vector& z) const { return c0 + 0.5 * z.dot(H * z) + g.dot(z); }
};

Learner::Learner(std::shared_ptr<const NominalModel> model, std::shared_ptr<const Policy> policy,
                 TaskSpec task, LearnerSettings settings)
    : model_(std::move(model)),
      policy_(std::move(policy)),
      task_(std::move(task)),
      settings_(std::move(settings)),
      linearizer_(*model_, *policy_, SensitivityRows::for_task(task_)) {
  task_.validate(model_->state_dim(), model_->input_dim());
  settings_.validate();
  if (policy_->state_dim() != model_->state_dim() || policy_->output_dim() != model_->input_dim())
    throw InputError("policy and model dimensions disagree");
  state_.radius = settings_.trust_region.initial_radius;
}

Learner::~Learner() = default;

void Learner::shrink_radius() {
  state_.radius = std::max(settings_.trust_region.min_radius,
                           state_.radius * settings_.trust_region.shrink_factor);
}

Matrix Learner::output_metric(const std::vector<Trajectory>& batch, const Vector& theta) const {
  // Measured states every `stride` steps of every rollout, each paired with the next reference
  // of the list (spread references, then the batch's own) in turn.
  std::vector<Vector> refs = regularization_refs_;
  for (const auto& tr : batch) refs.push_back(tr.reference);
  const int N = task_.horizon, stride = std::max(1, N / 10);
  std::vector<std::pair<const Trajectory*, int>> points;
  for (const auto& tr : batch)
    for (int t = 0; t < N; t += stride) points.emplace_back(&tr, t);
  const int m = policy_->output_dim(), k = policy_->num_params(), n = policy_->state_dim();
  const auto S = static_cast<Index>(points.size());
  Matrix J(m * S, k);
#pragma omp parallel num_threads(settings_.threads)
  {
    auto data = policy_->make_data();
    Vector u(m);
    Matrix du_dx(m, n), du_dtheta(m, k);
#pragma omp for schedule(static)
    for (Index j = 0; j < S; ++j) {
      const auto& [tr, t] = points[j];
      policy_->jacobians(tr->states.col(t), refs[j % refs.size()], theta, *data, u, du_dx,
                         du_dtheta);
      J.middleRows(m * j, m) = du_dtheta;
    }
  }
  Matrix G = Matrix::Zero(k, k);
  syrk_lower_add(J, 1.0 / static_cast<double>(S), G, settings_.threads);
  G.triangularView<Eigen::StrictlyUpper>() = G.transpose();
  return G;
}

Vector Learner::rollout_start(const Trajectory& tr) const {
  return settings_.start_correction ? task_.initial_state : Vector(tr.states.col(0));
}

void Learner::shrink_radius_below(double step_norm) {
  const TrustRegionSettings& trs = settings_.trust_region;
  state_.radius = std::max(trs.min_radius, trs.shrink_factor * std::min(state_.radius, step_norm));
}

void Learner::build_batch_model(const std::vector<Trajectory>& batch, const Vector& theta,
                                BatchModel& bm, UpdateRecord* rec) {
  const auto B = static_cast<int>(batch.size());
  const int k = policy_->num_params();
  const SensitivityRows& rows = linearizer_.rows();
  while (static_cast<int>(workspaces_.size()) < B)
    workspaces_.push_back(std::make_unique<LinearizationWorkspace>(*model_, *policy_));
  if (static_cast<int>(lifted_.size()) < B) lifted_.resize(B);

  auto t0 = Clock::now();
  std::vector<LinearizationTimings> timings(B);
#pragma omp parallel for num_threads(settings_.threads) schedule(static)
  for (int b = 0; b < B; ++b)
    timings[b] = linearizer_.compute(batch[b], theta, *workspaces_[b], lifted_[b]);
  const double wall = seconds_since(t0);
  if (rec) {
    // Split the parallel wall time between the two phases in proportion to their CPU time.
    double jac = 0, rec_s = 0;
    for (const auto& t : timings) jac += t.jacobians_seconds, rec_s += t.recursion_seconds;
    const double total = std::max(jac + rec_s, 1e-12);
    rec->linearization_seconds = wall * jac / total;
    rec->lifted_seconds = wall * rec_s / total;
  }

  t0 = Clock::now();
  const Index N = task_.horizon;
  const auto nc = static_cast<Index>(rows.cost_states.size());
  bm.H.setZero(k, k);
  bm.g.setZero(k);
  bm.c0 = 0;
  bm.theta = theta;
  bm.blocks.clear();
  const double scale = 2.0 / B;  // q = (1/B) Σ_b |J_b θ̂ + r_b|²  →  H = (2/B) Σ J_bᵀJ_b
  for (int b = 0; b < B; ++b) {
    const Trajectory& tr = batch[b];
    LiftedSensitivities& L = lifted_[b];
    const Vector start = rollout_start(tr);
    const Vector dx0 = start - tr.states.col(0);  // x̂(0)
    // Rows of J_b = √w ⊙ M_θ rows and r_b = √w ⊙ (x_meas + M_x0 x̂0 − x_ref), weight w = Q for
    // t < N and P for t = N.
    Vector r(N * nc);
    const Vector shift = L.cost_x0 * dx0;
    for (Index t = 1; t <= N; ++t)
      for (Index c = 0; c < nc; ++c) {
        const int i = rows.cost_states[c];
        const double w = t < N ? task_.running_weight[i] : task_.terminal_weight[i];
        const double sw = std::sqrt(w);
        const Index row = (t - 1) * nc + c;
        r[row] = sw * (tr.states(i, t) + shift[row] - tr.reference[i]);
        L.cost_theta.row(row) *= sw;
      }
    // The t = 0 term of (12) is constant in θ̂.
    bm.c0 += ((task_.running_weight.array() *
               (start - tr.reference).array().square())
                  .sum() +
              r.squaredNorm()) /
             B;
    syrk_lower_add(L.cost_theta, scale, bm.H, settings_.threads);
    bm.g.noalias() += scale * (L.cost_theta.transpose() * r);

    // State rows: lo' ≤ x_base + M θ̂ ≤ hi' with x_base = x_meas + M_x0 x̂0 and the bounds relaxed
    // to include x_base, so θ̂ = 0 is always feasible and a measured violation may not worsen.
    const auto& cs = rows.constraint_states;
    const auto ng = static_cast<Index>(cs.size());
    if (ng > 0) {
      RowBlock blk;
      blk.rows = &L.constraint_theta;
      blk.stride = ng;
      blk.lo.resize(N * ng);
      blk.hi.resize(N * ng);
      const Vector base_shift = L.constraint_x0 * dx0;
      for (Index t = 1; t <= N; ++t)
        for (Index c = 0; c < ng; ++c) {
          const Index row = (t - 1) * ng + c;
          const double base = tr.states(cs[c], t) + base_shift[row];
          blk.lo[row] = std::min(task_.state_lower[cs[c]], base) - base;
          blk.hi[row] = std::max(task_.state_upper[cs[c]], base) - base;
        }
      bm.blocks.push_back(std::move(blk));
    }
    const auto& ci = rows.constraint_inputs;
    const auto ni = static_cast<Index>(ci.size());
    if (ni > 0) {
      RowBlock blk;
      blk.rows = &L.input_theta;
      blk.stride = ni;
      blk.lo.resize(N * ni);
      blk.hi.resize(N * ni);
      const Vector base_shift = L.input_x0 * dx0;
      for (Index t = 0; t < N; ++t)
        for (Index c = 0; c < ni; ++c) {
          const Index row = t * ni + c;
          const double base = tr.inputs(ci[c], t) + base_shift[row];
          blk.lo[row] = std::min(task_.input_lower[ci[c]], base) - base;
          blk.hi[row] = std::max(task_.input_upper[ci[c]], base) - base;
        }
      bm.blocks.push_back(std::move(blk));
    }
  }
  bm.H.triangularView<Eigen::StrictlyUpper>() = bm.H.transpose();
  if (rec) rec->qp_build_seconds = seconds_since(t0);
}

double Learner::hybrid_cost(const std::vector<Trajectory>& batch,
                            const std::vector<Matrix>& residuals, const Vector& theta_new,
                            double* max_violation) const {
  const auto B = static_cast<int>(batch.size());
  const int n = model_->state_dim(), m = model_->input_dim();
  const std::vector<int> constrained = task_.constrained_states();
  std::vector<double> cost(B), viol(B);
#pragma omp parallel for num_threads(settings_.threads) schedule(static)
  for (int b = 0; b < B; ++b) {
    const Trajectory& tr = batch[b];
    // Residual-corrected nominal rollout: x̃_{t+1} = f_A(x̃_t, h(x̃_t; θ + θ̂)) + d_t with the
    // measured one-step model errors d_t. It reproduces the measurement at θ̂ = 0 and x̂0 = 0,
    // and its first-order change is exactly the lifted prediction.
    Trajectory hyb;
    hyb.reference = tr.reference;
    hyb.states.resize(n, task_.horizon + 1);
    hyb.inputs.resize(m, task_.horizon);
    hyb.states.col(0) = rollout_start(tr);
    auto data = policy_->make_data();
    Vector u(m), x_next(n);
    for (int t = 0; t < task_.horizon; ++t) {
      policy_->evaluate(hyb.states.col(t), tr.reference, theta_new, *data, u);
      hyb.inputs.col(t) = u;
      model_->step(hyb.states.col(t), u, x_next);
      hyb.states.col(t + 1) = x_next + residuals[b].col(t);
    }
    double v = 0;
    if (hyb.states.allFinite()) {
      for (int i : constrained) {
        const double lo = task_.state_lower[i], hi = task_.state_upper[i];
        for (Index t = 1; t <= task_.horizon; ++t) {
          const double x = hyb.states(i, t), xm = tr.states(i, t);
          if (std::isfinite(hi) && x > std::max(hi, xm))
            v = std::max(v, (x - std::max(hi, xm)) / std::max(std::abs(hi), 1e-9));
          if (std::isfinite(lo) && x < std::min(lo, xm))
            v = std::max(v, (std::min(lo, xm) - x) / std::max(std::abs(lo), 1e-9));
        }
      }
      cost[b] = task_.cost(hyb);
    } else {
      cost[b] = std::numeric_limits<double>::infinity();
    }
    viol[b] = v;
  }
  double mean = 0;
  for (double c : cost) mean += c / B;
  if (max_violation) *max_violation = *std::max_element(viol.begin(), viol.end());
  return mean;
}

UpdateRecord Learner::update(const std::vector<Trajectory>& batch, Vector& theta) {
  const auto t_start = Clock::now();
  const TrustRegionSettings& trs = settings_.trust_region;
  UpdateRecord rec;
  if (batch.empty()) throw std::invalid_argument("Learner::update: empty batch");
  for (const auto& tr : batch)
    if (!tr.is_finite()) throw std::invalid_argument("Learner::update: non-finite trajectory");

  double batch_cost = 0;
  for (const auto& tr : batch) batch_cost += task_.cost(tr) / static_cast<double>(batch.size());
  if (trs.realized_increase_factor > 0 && state_.last_batch_cost > 0 &&
      batch_cost > trs.realized_increase_factor * state_.last_batch_cost) {
    shrink_radius();
    rec.event = "realized cost rose: radius shrunk; ";
  }
  state_.last_batch_cost = batch_cost;

  auto current = std::make_unique<BatchModel>();
  build_batch_model(batch, theta, *current, &rec);

  // Total model: current batch plus decayed replay models, each expanded around the current θ:
  // q_k(θ − θ_k + θ̂) = const + ½θ̂ᵀH_kθ̂ + (g_k + H_k(θ − θ_k))ᵀθ̂.
  auto t0 = Clock::now();
  Matrix H = current->H;
  Vector g = current->g;
  double w = 1.0;
  for (auto it = replay_models_.rbegin(); it != replay_models_.rend(); ++it) {
    w *= settings_.replay_decay;
    const BatchModel& m = **it;
    H += w * m.H;
    g.noalias() += w * (m.g + m.H * (theta - m.theta));
  }
  // Levenberg–Marquardt damping ½·ε·mean(diag H)·|θ̂|²: H = MᵀQM is numerically of low rank
  // (a few dozen directions), so without it the step is not unique in the null space.
  const double curvature = H.diagonal().mean();
  if (settings_.output_regularization > 0) {
    const Matrix G = output_metric(batch, theta);
    const double g_scale = G.diagonal().mean();
    if (g_scale > 0) H += (settings_.output_regularization * curvature / g_scale) * G;
  }
  H.diagonal().array() += settings_.step_regularization * curvature;
  rec.qp_build_seconds += seconds_since(t0);

  // One-step model errors along the measured trajectories, d_t = x_{t+1} − f_A(x_t, u_t).
  std::vector<Matrix> residuals;
  if (trs.model_check) {
    t0 = Clock::now();
    residuals.resize(batch.size());
    const int n = model_->state_dim();
#pragma omp parallel for num_threads(settings_.threads) schedule(static)
    for (int b = 0; b < static_cast<int>(batch.size()); ++b) {
      const Trajectory& tr = batch[b];
      residuals[b].resize(n, task_.horizon);
      Vector x_next(n);
      for (int t = 0; t < task_.horizon; ++t) {
        model_->step(tr.states.col(t), tr.inputs.col(t), x_next);
        residuals[b].col(t) = tr.states.col(t + 1) - x_next;
      }
    }
    rec.check_seconds += seconds_since(t0);
  }

  const int k = policy_->num_params();
  double delta = state_.radius;
  Vector step = Vector::Zero(k);
  // H is factored once; every radius tried below reuses the factor.
  t0 = Clock::now();
  QpSolver solver(H, g);
  rec.qp_solve_seconds += seconds_since(t0);
  rec.measured_cost = current->c0;
  // The check's own value at θ̂ = 0. It equals q(0) when the measured start is the task's; with
  // a scattered start it differs by the O(|x̂0|²) terms that the linear start correction drops,
  // and the realized decrease must be measured from it, not from q(0): at small radii that
  // offset would otherwise swamp the decrease and reject every step.
  double hybrid_start = current->c0;
  if (trs.model_check) {
    t0 = Clock::now();
    hybrid_start = hybrid_cost(batch, residuals, theta, nullptr);
    rec.hybrid_start_cost = hybrid_start;
    rec.check_seconds += seconds_since(t0);
  }
  for (int attempt = 0; attempt <= trs.max_reoptimizations; ++attempt) {
    rec.reoptimizations = attempt;
    rec.radius_used = delta;
    t0 = Clock::now();
    const Vector lb = Vector::Constant(k, -delta), ub = Vector::Constant(k, delta);
    QpResult qr = solver.solve(lb, ub, current->blocks, settings_.qp);
    rec.qp_solve_seconds += seconds_since(t0);
    rec.qp_status = to_string(qr.status);
    rec.qp_iterations += qr.iterations;
    rec.qp_active_rows = qr.active_rows;
    rec.qp_active_bounds = qr.active_bounds;
    const bool last = attempt == trs.max_reoptimizations || delta * trs.shrink_factor < trs.min_radius;
    if (qr.status != QpStatus::Solved) {
      rec.event += "qp " + rec.qp_status + " at radius " + std::to_string(delta) + "; ";
      if (last) break;
      delta *= trs.shrink_factor;
      continue;
    }
    rec.predicted_cost = current->value(qr.z);
    const double predicted_decrease = rec.measured_cost - rec.predicted_cost;
    if (!(predicted_decrease > 0)) {
      rec.event += "no predicted decrease; ";
      break;
    }
    if (!trs.model_check) {
      step = qr.z;
      rec.accepted = true;
      break;
    }
    t0 = Clock::now();
    double violation = 0;
    rec.hybrid_cost = hybrid_cost(batch, residuals, theta + qr.z, &violation);
    rec.check_seconds += seconds_since(t0);
    rec.ratio = (hybrid_start - rec.hybrid_cost) / predicted_decrease;
    const bool ratio_ok = rec.ratio >= trs.accept_ratio;
    const bool constraints_ok = violation <= trs.constraint_tolerance;
    if (ratio_ok && constraints_ok) {
      step = qr.z;
      rec.accepted = true;
      if (rec.ratio >= trs.grow_ratio && qr.z.lpNorm<Eigen::Infinity>() >= 0.99 * delta)
        delta = std::min(trs.max_radius, delta * trs.grow_factor);
      break;
    }
    rec.event += !ratio_ok ? "ratio " + std::to_string(rec.ratio) + " below accept; "
                           : "hybrid violates constraints; ";
    if (last) break;
    delta *= trs.shrink_factor;
  }
  if (!rec.accepted) {
    delta = std::max(trs.min_radius, delta * trs.shrink_factor);
    rec.event += "step rejected; ";
  }
  state_.radius = std::clamp(delta, trs.min_radius, trs.max_radius);
  rec.radius_next = state_.radius;
  rec.step_norm_inf = step.lpNorm<Eigen::Infinity>();

  if (settings_.replay_batches > 0) {
    current->blocks.clear();
    replay_models_.push_back(std::move(current));
    state_.replay.push_back({theta, batch});
    while (static_cast<int>(replay_models_.size()) > settings_.replay_batches) {
      replay_models_.erase(replay_models_.begin());
      state_.replay.erase(state_.replay.begin());
    }
  }
  theta += step;
  rec.total_seconds = seconds_since(t_start);
  return rec;
}

void Learner::restore(const LearnerState& state) {
  state_ = state;
  replay_models_.clear();
  for (const auto& e : state_.replay) {
    auto m = std::make_unique<BatchModel>();
    build_batch_model(e.batch, e.theta, *m, nullptr);
    m->blocks.clear();
    replay_models_.push_back(std::move(m));
  }
}

}  // namespace hygipo
