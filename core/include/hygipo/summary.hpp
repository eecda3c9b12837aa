// Typed results of the learner and the trial runner (Ceres' Solver::Summary): enums for what
// happened, one Attempt per trust radius tried, and stable names for every enum value (the
// names are what CSV and checkpoints store).
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "hygipo/qp.hpp"

namespace hygipo {

/// How one attempt (one trust radius) of an update ended.
enum class AttemptOutcome {
  Accepted,                  ///< the step passed the check (or the check is off)
  QpUnsolved,                ///< the QP solver did not return a solution
  NoPredictedDecrease,       ///< the quadratic model promises no decrease: nothing to gain
  RatioBelowAccept,          ///< ρ below accept_ratio: the nonlinear check disagrees
  HybridViolatesConstraints  ///< the hybrid rollout breaks the state bounds
};

/// How an update (one batch) ended.
enum class UpdateOutcome {
  None,           ///< no update (the evaluation before the first one)
  Accepted,       ///< a step was applied to θ
  Rejected,       ///< every attempt failed: θ unchanged, δ shrunk
  StepUndone,     ///< the batch after the last step had diverged rollouts: step undone, δ shrunk
  FinalCheck,     ///< the last update with the realized check on: the previous step was checked
                  ///< on the real system and no new, unchecked step was taken
  AllDiverged,    ///< every batch rollout diverged and there was no step to undo: δ shrunk
  NoUsableBatch,  ///< the real system delivered no rollout: nothing to learn from
  /// The realized check refuted the last step and δ could not shrink below that step's radius,
  /// so the old batch would give the same step again: step undone, the old batch dropped, no
  /// step; the next update flies a new batch at θ (docs/algorithm.md, "Realized check")
  BaselineRefuted
};

/// The realized check of the step taken in the previous update
/// (trust_region.realized_increase_tolerance finite, docs/algorithm.md): some of the previous
/// batch's references re-flown with the stepped θ.
enum class RealizedCheck {
  NotMade,    ///< off, or no step was pending
  Passed,     ///< the re-flown rollouts did not cost more than the tolerance allows: step kept
  Increased,  ///< they cost more: step undone, δ shrunk, the update recomputed from the old batch
  Diverged    ///< a rollout with the stepped θ diverged: step undone likewise
};

/// Why a trial is no longer running.
enum class TrialTermination {
  Running,              ///< updates remain
  Completed,            ///< all updates done
  ConsecutiveFailures   ///< stopped after max_consecutive_failures failed updates in a row
};

/// Every name of the enum, in order, joined by ", " (for documentation tables).
const std::string& attempt_outcome_names();
const std::string& update_outcome_names();
const std::string& qp_status_names();
const std::string& realized_check_names();
std::string_view to_string(AttemptOutcome v);
std::string_view to_string(UpdateOutcome v);
std::string_view to_string(RealizedCheck v);
std::string_view to_string(TrialTermination v);
/// Inverse of to_string; nullopt for an unknown name.
std::optional<AttemptOutcome> attempt_outcome_from(std::string_view name);
std::optional<UpdateOutcome> update_outcome_from(std::string_view name);
std::optional<RealizedCheck> realized_check_from(std::string_view name);
std::optional<TrialTermination> trial_termination_from(std::string_view name);
std::optional<QpStatus> qp_status_from(std::string_view name);

/// One trust radius tried within an update.
struct Attempt {
  double radius = 0;                 ///< δ of this attempt
  QpStatus qp_status = QpStatus::Failed;
  int qp_iterations = 0;
  int qp_active_rows = 0;            ///< state/input rows active at the QP solution
  int qp_active_bounds = 0;          ///< entries of θ̂ at the trust-region bound
  double predicted_cost = 0;         ///< q(θ̂): the quadratic model at the step
  double hybrid_cost = 0;            ///< J(X_hyb(θ̂)): the nonlinear check of the step
  double ratio = 0;                  ///< ρ = (J_hyb(0) − J_hyb(θ̂)) / (q(0) − q(θ̂))
  AttemptOutcome outcome = AttemptOutcome::QpUnsolved;
};

/// What one update did (empty attempts when no QP was solved).
struct UpdateSummary {
  UpdateOutcome outcome = UpdateOutcome::None;
  /// Attempts in the order tried; capacity reserved by the learner so that filling it does not
  /// allocate in steady state.
  std::vector<Attempt> attempts;
  double radius_next = 0;        ///< δ for the next update
  double step_norm_inf = 0;      ///< |θ̂|∞ of the applied step (0 when none)
  double measured_cost = 0;      ///< q(0): mean cost of the batch (with the start correction)
  /// J(X_hyb(0)): the check at θ̂ = 0 (equals q(0) up to O(|x̂0|²) terms of the start offset).
  double hybrid_start_cost = 0;
  double linearization_seconds = 0, lifted_seconds = 0, qp_build_seconds = 0,
         qp_solve_seconds = 0, check_seconds = 0, total_seconds = 0;
  /// The QP was solved in its low-rank form (learner.qp_form); not stored in checkpoints.
  bool low_rank_qp = false;
  /// hessian_precision "single": the float32 H was not positive definite, so this update's H
  /// was rebuilt in double (reported in the progress line; not stored in checkpoints).
  bool hessian_rebuilt_in_double = false;
  /// With learner.residual_correction: the share of the batch's centred one-step residuals
  /// that the fitted correction leaves unexplained (1: it explains nothing); 0 when off.
  double residual_unexplained = 0;

  bool accepted() const { return outcome == UpdateOutcome::Accepted; }
  /// The accepted attempt, or the last one tried (a zero Attempt when none was).
  const Attempt& final_attempt() const;
  int total_qp_iterations() const;
  /// Numerical trouble that counts toward stopping a trial: the final attempt's QP failed, or
  /// no step could be taken because the batch was unusable.
  bool counts_as_failure() const;
  /// Resets to an empty summary, keeping the attempts' capacity.
  void clear();
};

}  // namespace hygipo
