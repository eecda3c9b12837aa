#include "hygipo/learner.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "hygipo/blas.hpp"
#include "hygipo/settings_fields.hpp"
#include "update_stages.hpp"

namespace hygipo {

namespace {
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}
}  // namespace

void LearnerSettings::validate() const {
  try {
    trust_region.validate();
  } catch (const SettingError& e) {
    throw SettingError("trust_region." + e.key(), e.rule());
  }
  try {
    qp.validate();
  } catch (const SettingError& e) {
    throw SettingError("qp." + e.key(), e.rule());
  }
  fields::check(learner_fields(), *this);  // the ranges of single fields
  if (threads < 1) throw SettingError("threads", "must be >= 1");
}

void UpdateProblem::validate() const {
  if (!model || !policy) throw InputError("update problem: a nominal model and a policy are required");
  task.validate(model->state_dim(), model->input_dim());
  settings.validate();
  if (policy->state_dim() != model->state_dim() || policy->output_dim() != model->input_dim())
    throw InputError("update problem: the policy maps " + std::to_string(policy->state_dim()) +
                     " states to " + std::to_string(policy->output_dim()) +
                     " inputs, the nominal model has " + std::to_string(model->state_dim()) +
                     " states and " + std::to_string(model->input_dim()) + " inputs");
  for (const Vector& r : regularization_references)
    if (r.size() != policy->reference_dim())
      throw InputError("update problem: a regularization reference has " + std::to_string(r.size()) +
                       " entries, the policy's references have " +
                       std::to_string(policy->reference_dim()));
}

namespace {
std::shared_ptr<LinearlyCorrectedModel> corrected_model_for(const UpdateProblem& p) {
  p.validate();
  return p.settings.residual_correction != "none" ? std::make_shared<LinearlyCorrectedModel>(p.model)
                                                  : nullptr;
}
UpdateProblem with_model(UpdateProblem p, std::shared_ptr<const NominalModel> model) {
  if (model) p.model = std::move(model);
  return p;
}
}  // namespace

Learner::Learner(UpdateProblem problem, int max_batch_size)
    : corrected_model_(corrected_model_for(problem)),
      problem_(with_model(std::move(problem), corrected_model_)),
      linearizer_(*problem_.model, *problem_.policy, SensitivityRows::for_task(problem_.task)),
      trust_region_(problem_.settings.trust_region),
      ws_(std::make_unique<detail::UpdateWorkspace>(problem_, std::max(1, max_batch_size))) {}

Learner::~Learner() = default;

void Learner::set_threads(int threads) {
  if (threads < 1) throw SettingError("threads", "must be >= 1");
  problem_.settings.threads = threads;
  ws_->reserve_threads(problem_);
}

int output_pair_stride(int horizon) { return std::max(1, horizon / 10); }

void OutputAnchors::add_batch(const std::vector<Trajectory>& batch, int horizon, int max_batches) {
  if (max_batches <= 0) {
    *this = OutputAnchors{};
    return;
  }
  const int stride = output_pair_stride(horizon);
  int added = 0;
  for (const Trajectory& tr : batch)
    for (int t = 0; t < horizon; t += stride) {
      states.push_back(tr.states.col(t));
      references.push_back(tr.reference);
      ++added;
    }
  batch_pairs.push_back(added);
  if (static_cast<int>(batch_pairs.size()) > max_batches) {
    const auto batches = batch_pairs.size() - static_cast<std::size_t>(max_batches);
    std::ptrdiff_t pairs = 0;
    for (std::size_t b = 0; b < batches; ++b) pairs += batch_pairs[b];
    states.erase(states.begin(), states.begin() + pairs);
    references.erase(references.begin(), references.begin() + pairs);
    batch_pairs.erase(batch_pairs.begin(), batch_pairs.begin() + static_cast<std::ptrdiff_t>(batches));
  }
}

UpdateSummary Learner::update(const std::vector<Trajectory>& batch, Vector& theta) {
  UpdateSummary s;
  update(batch, theta, s);
  return s;
}

void Learner::update(const std::vector<Trajectory>& batch, const OutputAnchors& anchors,
                     Vector& theta, UpdateSummary& out) {
  const Policy& policy = *problem_.policy;
  if (anchors.references.size() != anchors.size())
    throw std::invalid_argument("Learner::update: anchors hold " + std::to_string(anchors.size()) +
                                " states but " + std::to_string(anchors.references.size()) + " references");
  for (std::size_t a = 0; a < anchors.size(); ++a)
    if (anchors.states[a].size() != policy.state_dim() ||
        anchors.references[a].size() != policy.reference_dim() || !anchors.states[a].allFinite() ||
        !anchors.references[a].allFinite())
      throw std::invalid_argument("Learner::update: anchor " + std::to_string(a) +
                                  " is not a finite state and reference of the policy's sizes");
  ws_->anchors = &anchors;
  try {
    update(batch, theta, out);
  } catch (...) {
    ws_->anchors = nullptr;
    throw;
  }
  ws_->anchors = nullptr;
}

void Learner::update(const std::vector<Trajectory>& batch, Vector& theta, UpdateSummary& rec) {
  const auto t_start = Clock::now();
  const TrustRegionSettings& trs = problem_.settings.trust_region;
  if (batch.empty()) throw std::invalid_argument("Learner::update: empty batch");
  for (const auto& tr : batch)
    if (!tr.is_finite()) throw std::invalid_argument("Learner::update: non-finite trajectory");
  rec.clear();
  rec.attempts.reserve(static_cast<size_t>(trs.max_reoptimizations) + 1);
  detail::UpdateWorkspace& ws = *ws_;
  ws.reserve_batch(problem_, static_cast<int>(batch.size()));

  double fit_seconds = 0;
  if (corrected_model_) {
    const auto t_fit = Clock::now();
    const double ridge = problem_.settings.residual_correction_ridge;
    ResidualFit fit;
    if (problem_.settings.residual_correction == "affine") {
      fit = fit_residual_correction(corrected_model_->base(), batch, ridge, ws.correction, ws.residual_fit);
      corrected_model_->set_correction(ws.correction);
    } else {
      fit = fit_increment_gain(corrected_model_->base(), batch, ridge, ws.increment_gain, ws.residual_fit);
      ws.correction.setZero(corrected_model_->correction().rows(), corrected_model_->correction().cols());
      corrected_model_->set_correction(ws.correction, ws.increment_gain);
    }
    rec.residual_unexplained =
        fit.residual_before > 0 ? fit.residual_after / fit.residual_before : 0.0;
    fit_seconds = seconds_since(t_fit);
  }
  detail::linearize_batch(problem_, linearizer_, batch, theta, ws, rec);
  rec.linearization_seconds += fit_seconds;
  auto t0 = Clock::now();
  detail::build_quadratic(problem_, linearizer_, batch, ws);
  detail::add_damping(problem_, batch, theta, ws);
  rec.qp_build_seconds = seconds_since(t0);

  // H is factored once; every radius tried below reuses the factor.
  const bool low_rank = ws.quadratic.low_rank;
  rec.low_rank_qp = low_rank;
  t0 = Clock::now();
  if (low_rank)
    ws.low_rank_qp.setup(ws.quadratic.rows, ws.damping, ws.quadratic.g, problem_.settings.threads);
  else
    ws.qp.setup(ws.qp_hessian, ws.quadratic.g, problem_.settings.threads);
  double rebuild_seconds = 0;
  if (!low_rank && ws.quadratic.single_precision && !ws.qp.factored() &&
      ws.qp_hessian.allFinite() && ws.quadratic.g.allFinite()) {
    // The float32 products' roundoff outweighed the damping and left H indefinite (a tiny
    // learner.step_regularization): this update's H is rebuilt from the same lifted matrices
    // in double, as with hessian_precision "double".
    const auto t_rebuild = Clock::now();
    detail::build_quadratic(problem_, linearizer_, batch, ws, /*allow_single=*/false);
    detail::add_damping(problem_, batch, theta, ws);
    rebuild_seconds = seconds_since(t_rebuild);
    rec.qp_build_seconds += rebuild_seconds;
    rec.hessian_rebuilt_in_double = true;
    ws.qp.setup(ws.qp_hessian, ws.quadratic.g, problem_.settings.threads);
  }
  const double setup_seconds = seconds_since(t0) - rebuild_seconds;
  rec.qp_solve_seconds += setup_seconds;
  rec.measured_cost = ws.quadratic.c0;
  // The check's own value at θ̂ = 0. It equals q(0) when the measured start is the task's; with
  // a scattered start it differs by the O(|x̂0|²) terms that the linear start correction drops,
  // and the realized decrease must be measured from it, not from q(0): at small radii that
  // offset would otherwise swamp the decrease and reject every step.
  double hybrid_start = ws.quadratic.c0;
  if (trs.model_check) {
    t0 = Clock::now();
    hybrid_start = detail::hybrid_cost(problem_, batch, theta, ws, nullptr);
    rec.hybrid_start_cost = hybrid_start;
    rec.check_seconds += seconds_since(t0);
  }

  trust_region_.begin_update();
  for (int attempt = 0;; ++attempt) {
    Attempt& a = rec.attempts.emplace_back();
    a.radius = trust_region_.attempt_radius();
    t0 = Clock::now();
    ws.lb.setConstant(-a.radius);
    ws.ub.setConstant(a.radius);
    if (low_rank)
      ws.low_rank_qp.solve(ws.lb, ws.ub, ws.quadratic.blocks, problem_.settings.qp, ws.qp_result);
    else
      ws.qp.solve(ws.lb, ws.ub, ws.quadratic.blocks, problem_.settings.qp, ws.qp_result);
    const QpResult& qr = ws.qp_result;
    const double solve_seconds = seconds_since(t0);
    rec.qp_solve_seconds += solve_seconds;
    if (qp_observer_ && low_rank && attempt == 0) {
      // The observer sees the dense Hessian D + AᵀA (formed only for it).
      const Index k = ws.quadratic.g.size();
      ws.qp_hessian.setZero(k, k);
      syrk_lower_add(ws.quadratic.rows, 1.0, ws.qp_hessian, problem_.settings.threads);
      ws.qp_hessian.triangularView<Eigen::StrictlyUpper>() = ws.qp_hessian.transpose();
      ws.qp_hessian.diagonal() += ws.damping;
    }
    if (qp_observer_)
      qp_observer_(QpSnapshot{ws.qp_hessian, ws.quadratic.g, ws.quadratic.blocks, ws.lb, ws.ub, qr,
                              setup_seconds, solve_seconds, attempt});
    a.qp_status = qr.status;
    a.qp_iterations = qr.iterations;
    a.qp_active_rows = qr.active_rows;
    a.qp_active_bounds = qr.active_bounds;
    a.outcome = AttemptOutcome::QpUnsolved;
    if (qr.status == QpStatus::Solved) {
      a.predicted_cost = ws.quadratic.value(qr.z, ws.Hz, ws.Az);
      const double predicted_decrease = rec.measured_cost - a.predicted_cost;
      if (!(predicted_decrease > 0)) {
        a.outcome = AttemptOutcome::NoPredictedDecrease;
      } else if (!trs.model_check) {
        a.outcome = AttemptOutcome::Accepted;
      } else {
        t0 = Clock::now();
        double violation = 0;
        ws.theta_trial.noalias() = theta + qr.z;
        a.hybrid_cost = detail::hybrid_cost(problem_, batch, ws.theta_trial, ws, &violation);
        rec.check_seconds += seconds_since(t0);
        a.ratio = (hybrid_start - a.hybrid_cost) / predicted_decrease;
        if (!(a.ratio >= trs.accept_ratio))
          a.outcome = AttemptOutcome::RatioBelowAccept;
        else if (!(violation <= trs.constraint_tolerance))
          a.outcome = AttemptOutcome::HybridViolatesConstraints;
        else
          a.outcome = AttemptOutcome::Accepted;
      }
    }
    if (a.outcome == AttemptOutcome::Accepted) {
      rec.outcome = UpdateOutcome::Accepted;
      rec.step_norm_inf = qr.z.lpNorm<Eigen::Infinity>();
      // Without the check there is no ratio to grow on.
      trust_region_.accept(trs.model_check ? a.ratio : std::numeric_limits<double>::quiet_NaN(),
                           rec.step_norm_inf);
      theta += qr.z;
      break;
    }
    if (!trust_region_.retry_after(a.outcome, attempt)) {
      rec.outcome = UpdateOutcome::Rejected;
      trust_region_.reject();
      break;
    }
  }
  rec.radius_next = trust_region_.radius();
  rec.total_seconds = seconds_since(t_start);
}

}  // namespace hygipo
