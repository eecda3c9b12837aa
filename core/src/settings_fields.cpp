#include "hygipo/settings_fields.hpp"
#include <limits>

namespace hygipo {

bool Range::contains(double x) const {
  if (std::isnan(x)) return false;
  if (std::isinf(x) && !allow_inf) return false;
  const bool above = lo_open ? x > lo : x >= lo;
  const bool below = hi_open ? x < hi : x <= hi;
  return above && below;
}

std::string Range::text() const {
  return std::string(lo_open ? "(" : "[") + fields::detail::number_text(lo) + ", " +
         fields::detail::number_text(hi) + (hi_open ? ")" : "]");
}

namespace {
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kBig = 1e12;
constexpr Range kPositive{0.0, kBig, true, false};
constexpr Range kNonNegative{0.0, kBig};
constexpr Range kUnitOpen{0.0, 1.0, true, true};
constexpr Range kUnitClosed{0.0, 1.0};
}  // namespace

const SettingTable<TrustRegionSettings>& trust_region_fields() {
  using S = TrustRegionSettings;
  static const SettingTable<S> t = {
      {"initial_radius", "", "δ at the first update (∞-norm bound on θ̂)",
       +[](S& s) -> double& { return s.initial_radius; }, kPositive},
      {"min_radius", "", "δ never shrinks below this; no attempt is tried below it",
       +[](S& s) -> double& { return s.min_radius; }, kPositive},
      {"max_radius", "", "δ never grows beyond this", +[](S& s) -> double& { return s.max_radius; }, kPositive},
      {"shrink_factor", "", "δ ← δ·shrink on a failed attempt or a punished step",
       +[](S& s) -> double& { return s.shrink_factor; }, kUnitOpen},
      {"grow_factor", "", "δ ← δ·grow after a very successful boundary step",
       +[](S& s) -> double& { return s.grow_factor; }, Range{1.0, 1e3}},
      {"accept_ratio", "", "accept a step when ρ ≥ this", +[](S& s) -> double& { return s.accept_ratio; },
       Range{-kBig, kBig}},
      {"grow_ratio", "", "grow δ when ρ ≥ this and the step is on the boundary",
       +[](S& s) -> double& { return s.grow_ratio; }, Range{-kBig, kBig}},
      {"max_reoptimizations", "", "tighten-and-resolve attempts per update after the first",
       +[](S& s) -> int& { return s.max_reoptimizations; }, Range{0, 1000}},
      {"model_check", "", "check each step on the hybrid rollout (false: accept every QP step)",
       +[](S& s) -> bool& { return s.model_check; }},
      {"constraint_tolerance", "", "hybrid state-bound violation (units of the bound) that fails the check",
       +[](S& s) -> double& { return s.constraint_tolerance; }, Range{0.0, kInf, false, false, true}},
      {"realized_increase_tolerance", "",
       "realized check: undo a step when re-flown references cost more than this fraction above their cost before it (inf: off)",
       +[](S& s) -> double& { return s.realized_increase_tolerance; }, Range{0.0, kInf, false, false, true}},
      {"realized_check_rollouts", "",
       "references of the last batch re-flown with the stepped θ for the realized check",
       +[](S& s) -> int& { return s.realized_check_rollouts; }, Range{1, 1e6}},
  };
  return t;
}

const SettingTable<QpSettings>& qp_fields() {
  using S = QpSettings;
  static const SettingTable<S> t = {
      {"max_iterations", "", "dual active-set iterations per solve",
       +[](S& s) -> int& { return s.max_iterations; }, Range{1, 1e8}},
      {"max_block_rounds", "", "rounds of the block phase before the exact phase",
       +[](S& s) -> int& { return s.max_block_rounds; }, Range{0, 1e5}},
      {"pdas_max_iter", "", "PDAS iterations per box pass (fewer when an active set repeats)",
       +[](S& s) -> int& { return s.pdas_max_iter; }, Range{1, 1e5}},
      {"box_newton_after", "", "PDAS iterations of a box pass without rows before projected Newton",
       +[](S& s) -> int& { return s.box_newton_after; }, Range{1, 1e5}},
      {"box_newton_max_iter", "", "iterations of the box pass's projected Newton search",
       +[](S& s) -> int& { return s.box_newton_max_iter; }, Range{1, 1e5}},
      {"low_rank_max_newton", "", "dual Newton iterations per working-row round of the low-rank form",
       +[](S& s) -> int& { return s.low_rank_max_newton; }, Range{1, 1e5}},
      {"low_rank_newton_precision", "", "precision of the low-rank form's Newton matrix (its Gram updates and factorization; the gradient and the solution are double either way): single (float32, about 2× faster, double after a float32 one fails) or double",
       +[](S& s) -> std::string& { return s.low_rank_newton_precision; }, Range{},
       {"single", "double"}},
      {"inverse_after", "", "form H⁻¹ for the box pass's range-space solves once the box-pass steps have cost this many times its formation more than they would with it (0: at once, inf: never)",
       +[](S& s) -> double& { return s.inverse_after; }, Range{0.0, std::numeric_limits<double>::infinity(), false, false, true}},
      {"pdas_dual_scale", "", "c = scale / mean(diag H) in the box pass's activity test",
       +[](S& s) -> double& { return s.pdas_dual_scale; }, Range{0.0, 1e15, true, false}},
      {"box_pass_fraction", "", "run the block phase first when more of the unconstrained minimiser is outside the box",
       +[](S& s) -> double& { return s.box_pass_fraction; }, kUnitClosed},
      {"row_violation_tol", "", "a row is violated when outside [lo − tol, hi + tol]",
       +[](S& s) -> double& { return s.row_violation_tol; }, kUnitClosed},
      {"box_violation_tol", "", "a bound is violated when passed by more than this",
       +[](S& s) -> double& { return s.box_violation_tol; }, kUnitClosed},
      {"dual_tol", "", "free a fixed variable whose gradient points inside by more than tol·max(1, |g|∞)",
       +[](S& s) -> double& { return s.dual_tol; }, kUnitClosed},
      {"dependence_tol", "", "a new constraint is linearly dependent below this fraction",
       +[](S& s) -> double& { return s.dependence_tol; }, kUnitOpen},
      {"box_pass_pivot_tol", "", "a box-pass KKT system is singular when its smallest Cholesky pivot is below this fraction of its largest",
       +[](S& s) -> double& { return s.box_pass_pivot_tol; }, kUnitOpen},
      {"factor_pivot_tol", "", "bordering H_FF fails when the new pivot² is below this fraction of H_ii",
       +[](S& s) -> double& { return s.factor_pivot_tol; }, kUnitOpen},
  };
  return t;
}

const SettingTable<LearnerSettings>& learner_fields() {
  using S = LearnerSettings;
  static const SettingTable<S> t = {
      {"step_regularization", "", "ε of the damping ½·ε·mean(diag H)·|θ̂|²",
       +[](S& s) -> double& { return s.step_regularization; }, kPositive},
      {"start_correction", "", "move each measured rollout to the task's start with the lifted start term",
       +[](S& s) -> bool& { return s.start_correction; }},
      {"output_regularization", "", "μ of the function-space damping (0: off)",
       +[](S& s) -> double& { return s.output_regularization; }, kNonNegative},
      {"qp_form", "", "how the QP's Hessian is held: dense, low_rank (its rows), or auto (the form with less estimated work; low_rank when rows ≲ parameters/2)",
       +[](S& s) -> std::string& { return s.qp_form; }, Range{}, {"auto", "dense", "low_rank"}},
      {"hessian_precision", "", "precision of the dense form's Hessian products (the cost part and the function-space metric G): double, or single (float32, about 2× faster, H within ~1e-6 relative)",
       +[](S& s) -> std::string& { return s.hessian_precision; }, Range{}, {"double", "single"}},
      {"output_anchor_batches", "", "function-space damping also at the measured states of up to this many earlier batches, each with its own reference (0: this batch only)",
       +[](S& s) -> int& { return s.output_anchor_batches; }, Range{0, 1000000}},
      {"residual_correction", "", "correct f_A before each update by a fit of the batch's one-step residuals: affine in (state, input), increment_scale (f_A's increment scaled per state), or none",
       +[](S& s) -> std::string& { return s.residual_correction; }, Range{}, {"none", "affine", "increment_scale"}},
      {"residual_correction_ridge", "", "ridge of that fit: relative to each standardized regressor's variance (affine), gain shrinkage 1/(1 + ridge) (increment_scale)",
       +[](S& s) -> double& { return s.residual_correction_ridge; }, kPositive},
  };
  return t;
}

}  // namespace hygipo
