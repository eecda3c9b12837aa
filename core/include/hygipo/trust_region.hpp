// The trust radius δ of the update QP (|θ̂|∞ ≤ δ) and the rule that changes it
// (docs/algorithm.md, "Trust region"). TrustRegion is the only writer of δ: the learner asks it
// for the radius to try, reports every attempt's outcome, and the trial runner reports a step
// that the real system punished. Every change is one of the typed calls below.
#pragma once

#include <cmath>
#include <limits>

#include "hygipo/summary.hpp"

namespace hygipo {

struct TrustRegionSettings {
  double initial_radius = 0.02;  ///< δ at the first update (∞-norm bound on θ̂)
  double min_radius = 1e-4;      ///< δ never shrinks below this; no attempt is tried below it
  double max_radius = 0.05;      ///< δ never grows beyond this
  double shrink_factor = 0.5;    ///< δ ← δ·shrink on a failed attempt or a punished step
  double grow_factor = 1.5;      ///< δ ← δ·grow after a very successful boundary step
  double accept_ratio = 0.25;    ///< accept the step when ρ ≥ this
  double grow_ratio = 0.75;      ///< grow δ when ρ ≥ this and |θ̂|∞ ≥ boundary_fraction·δ
  int max_reoptimizations = 6;   ///< tighten-and-resolve attempts per update after the first
  bool model_check = true;       ///< run the hybrid f_A check (false: accept every QP step)
  /// Hybrid-predicted state-bound violation (in units of the bound's magnitude) that counts as
  /// a failed check.
  double constraint_tolerance = 0.1;
  /// Realized check (docs/algorithm.md): after an accepted step, the next batch first re-flies
  /// `realized_check_rollouts` of the previous batch's references with the stepped θ; the step
  /// is undone (θ restored, δ shrunk, the update recomputed from the previous batch) when they
  /// cost more than this fraction above what they cost before the step. ∞: off.
  double realized_increase_tolerance = std::numeric_limits<double>::infinity();
  /// Rollouts re-flown for the realized check (evenly spaced positions of the batch; below the
  /// batch size when training references are sampled, so that every batch has new ones).
  int realized_check_rollouts = 1;
  bool realized_check_on() const { return std::isfinite(realized_increase_tolerance); }
  /// Throws InputError naming the violated rule (key paths relative to this struct).
  void validate() const;
};

/// A step is "on the boundary" of the trust region when |θ̂|∞ ≥ this fraction of δ.
inline constexpr double kTrustRegionBoundaryFraction = 0.99;

class TrustRegion {
 public:
  explicit TrustRegion(const TrustRegionSettings& settings);

  /// δ for the next update.
  double radius() const { return radius_; }
  /// Continues from a checkpointed δ (must lie in [min_radius, max_radius]).
  void restore(double radius);

  /// The realized check: true when rollouts flown with the stepped θ cost `after` against
  /// `before` for the same references at the previous θ, an increase beyond the tolerance. The
  /// caller then undoes the step (undo_step).
  bool realized_increase(double before, double after) const {
    return after > before + settings_.realized_increase_tolerance * std::abs(before);
  }
  /// Starts an update's search: the first attempt uses δ.
  void begin_update();
  /// The radius of the current attempt.
  double attempt_radius() const { return attempt_radius_; }
  /// Records that attempt number `attempt` (0-based) failed for `why`. Returns true when a
  /// further attempt follows at the tightened radius attempt_radius()·shrink; false when the
  /// search ends (attempt limit, next radius below min_radius, or a failure that a smaller
  /// radius cannot cure: no predicted decrease).
  bool retry_after(AttemptOutcome why, int attempt);
  /// The current attempt's step passed the check with ratio ρ and length |θ̂|∞: δ becomes the
  /// attempt's radius, grown by grow_factor when ρ ≥ grow_ratio on the boundary.
  void accept(double ratio, double step_norm);
  /// The search ended without an accepted step: δ ← max(min_radius, attempt radius · shrink).
  void reject();
  /// The real system punished the last accepted step (its rollouts diverged, or the realized
  /// check failed) and the trial undid it: δ ← max(min_radius, min(δ, |θ̂|∞) · shrink), where
  /// |θ̂|∞ = `step_norm` is the undone step's length (∞: unknown). Shrinking from the step, not
  /// from δ, matters when the step was inside the region: the retry must differ from it.
  void undo_step(double step_norm = std::numeric_limits<double>::infinity());

 private:
  void set_radius(double r);
  TrustRegionSettings settings_;
  double radius_;
  double attempt_radius_;
};

}  // namespace hygipo
