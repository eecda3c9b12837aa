// The learning loop of one trial (benchmark spec §6): rollouts on the real system, HyGIPO
// updates, test evaluations, numerical-trouble handling and a checkpointable state. Generic:
// everything application-specific comes in through the interfaces.
#pragma once

#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "hygipo/learner.hpp"

namespace hygipo {

struct TrialSettings {
  int updates = 25;            ///< updates per trial (with a sample budget: at most)
  /// Real rollouts a trial may spend on learning (batches and realized checks; undelivered
  /// ones do not count); 0: none, the trial runs `updates` updates. With a budget the trial's
  /// last update is the first after which one more batch and the check of its step (without
  /// the check: two more batches) would not fit, or update `updates`, whichever comes first —
  /// so a check that costs fewer rollouts than a batch does not end the trial early.
  int sample_budget = 0;
  int batch_size = 4;          ///< real rollouts per update
  int test_references = 50;    ///< test rollouts per evaluation
  /// Consecutive updates whose step was rejected (diverged rollouts or unsolved QP) after which
  /// the trial stops with a message; the checkpoint stays valid.
  int max_consecutive_failures = 6;
  int threads = 1;
  /// Fixed training references (hardware protocol): when non-empty, every batch rolls out each
  /// of them `rollouts_per_reference` times (batch_size must equal the product) instead of
  /// sampling references.
  std::vector<Vector> training_references;
  int rollouts_per_reference = 1;
  /// Throws SettingError naming the field.
  void validate() const;
};

/// The realized check's rule between trial and trust-region settings: realized_check_rollouts
/// ≤ batch_size, and < batch_size with sampled training references (every batch then has new
/// references). Throws SettingError keyed "realized_check_rollouts" (in trust_region); no-op
/// when the check is off.
void validate_realized_check(const TrialSettings& trial, const TrustRegionSettings& trust_region);

/// Metrics of one evaluation point (spec §6): after `update` updates and `samples` real rollouts
/// delivered for learning.
struct IterationMetrics {
  int update = 0;
  int samples = 0;
  double learning_cost = 0;         ///< mean J of the batch rolled out with the pre-update θ (NaN at 0)
  double test_cost = 0;             ///< mean J over the test rollouts
  double terminal_mean = 0, terminal_std = 0;  ///< terminal distance over the test references
  int test_diverged = 0;            ///< test rollouts that diverged (excluded from the means)
  int test_undelivered = 0;         ///< test rollouts the real system did not deliver (excluded)
  int batch_diverged = 0;           ///< batch rollouts that diverged
  int batch_failed = 0;             ///< batch rollouts the real system could not deliver
  std::string delivery_failure;     ///< the first undelivered (batch, else test) rollout's reason
  RealizedCheck realized_check = RealizedCheck::NotMade;  ///< check of the previous update's step
  int check_rollouts = 0;           ///< rollouts flown for that check (counted in samples)
  double check_cost = std::numeric_limits<double>::quiet_NaN();  ///< their mean J at the stepped θ
  /// Mean J of the same batch positions' rollouts before the step (NaN when none compared).
  double check_baseline_cost = std::numeric_limits<double>::quiet_NaN();
  UpdateSummary update_summary;     ///< outcome None at update 0
  double rollout_seconds = 0;       ///< wall time of the batch rollouts
  double test_seconds = 0;
};

/// A batch as the realized check keeps it: every position's reference and the usable rollouts.
struct MeasuredBatch {
  std::vector<Vector> references;  ///< reference of each batch position
  std::vector<int> positions;      ///< batch position of each usable rollout (ascending)
  std::vector<Trajectory> rollouts;  ///< the usable (delivered, finite) rollouts
  bool empty() const { return references.empty(); }
  /// The usable rollout at batch position p, or nullptr.
  const Trajectory* at(int p) const;
};

/// Everything needed to continue a trial bitwise.
struct TrialState {
  int trial = 0;
  std::uint64_t seed = 0;
  int completed_updates = 0;
  TrialTermination termination = TrialTermination::Running;
  Vector theta;
  /// θ before the last accepted step while that step is not yet confirmed by the real system
  /// (for undoing it); empty otherwise.
  Vector previous_theta;
  /// With the realized check on: the last batch flown at the last confirmed θ (previous_theta
  /// while a step is pending, else theta), against which a pending step is checked and from
  /// which the update is recomputed when the check fails. Empty with the check off.
  MeasuredBatch baseline;
  Rng training_rng;
  std::vector<Vector> test_references;
  int consecutive_failures = 0;
  double trust_radius = 0;        ///< the TrustRegion's δ for the next update
  std::vector<IterationMetrics> history;
  /// The function-space damping's pairs from earlier batches (LearnerSettings::
  /// output_anchor_batches; empty when off): every usable batch a step was computed from.
  OutputAnchors anchors;

  bool finished() const { return termination != TrialTermination::Running; }
  /// One line for a person: why the trial stopped early (empty when it did not).
  std::string stop_message() const;
};

/// Derivation of the random streams from the trial seed s: θ init from Rng(s, 0), training
/// references from Rng(s, 1), test references from Rng(s, 2) (drawn once per trial).
TrialState initial_trial_state(int trial, std::uint64_t seed, const Policy& policy,
                               const ReferenceSampler& test_sampler, int test_references,
                               const TrustRegionSettings& trust_region);

class TrialRunner {
 public:
  TrialRunner(std::shared_ptr<const NominalModel> model, std::shared_ptr<const Policy> policy,
              std::shared_ptr<const RealSystem> real, TaskSpec task,
              std::shared_ptr<const ReferenceSampler> training_sampler, LearnerSettings learner,
              TrialSettings trial);

  /// Evaluates the initial θ if the history is empty, then runs updates until `updates` are
  /// done, the sample budget is spent, or the trial stops. After every evaluation point,
  /// `on_checkpoint(state, tests)` runs with the test rollouts that were just scored (in the
  /// order of state.test_references).
  using CheckpointFn = std::function<void(const TrialState&, const std::vector<Trajectory>&)>;
  void run(TrialState& state, const CheckpointFn& on_checkpoint);

  /// Test evaluation of θ: fills test cost, terminal distance statistics and divergence count,
  /// and returns the scored rollouts. `seed_base` seeds the real system's random effects
  /// (rollout i gets a seed mixed from seed_base and i); deterministic systems ignore it.
  std::vector<Trajectory> evaluate(const Vector& theta, const std::vector<Vector>& references,
                                   IterationMetrics& m, std::uint64_t seed_base = 0) const;
  std::vector<Trajectory> rollouts(const Vector& theta, const std::vector<Vector>& refs,
                                   std::uint64_t seed_base = 0) const;

  /// The threads of the next updates and rollouts (≥ 1; changes no result).
  void set_threads(int threads);

  /// Forwards to the learner: called after every QP solve of this runner's updates.
  void set_qp_observer(QpObserver observer) { learner_.set_qp_observer(std::move(observer)); }

  /// Seed bases of a trial's rollouts: training batch of update u (kind 0) and test evaluation
  /// after u updates (kind 1). Derived from the trial seed only, so resumed runs draw the same.
  static std::uint64_t rollout_seed_base(std::uint64_t trial_seed, int update, int kind);

 private:
  /// The batch of update `update`: rollouts of θ, split into usable ones and counts.
  std::vector<Trajectory> training_batch(TrialState& s, IterationMetrics& m);
  /// One update without the realized check (the paper's loop).
  void plain_update(TrialState& s, IterationMetrics& m);
  /// One update with the realized check (docs/algorithm.md, "Realized check"); the `last`
  /// update only checks the pending step and takes no new one.
  void checked_update(TrialState& s, IterationMetrics& m, bool last);
  /// Whether update `update` (about to run; s.history ends with the one before) is the last.
  bool last_update(const TrialState& s, int update) const;
  /// Learner step from `batch` measured at s.theta; on acceptance s.previous_theta = old θ.
  void step_from(const std::vector<Trajectory>& batch, TrialState& s, UpdateSummary& u);
  /// After a step from a newly measured batch: its pairs join s.anchors (when anchors are on).
  void remember_anchors(const std::vector<Trajectory>& batch, TrialState& s) const;
  /// Flies θ at the given batch positions, booking failures and divergences in m.
  std::vector<Trajectory> fly_positions(const Vector& theta, const std::vector<Vector>& refs,
                                        const std::vector<int>& positions, std::uint64_t seed_base,
                                        IterationMetrics& m) const;
  std::vector<int> check_positions() const;
  std::shared_ptr<const Policy> policy_;
  std::shared_ptr<const RealSystem> real_;
  TaskSpec task_;
  std::shared_ptr<const ReferenceSampler> training_sampler_;
  TrialSettings trial_;
  TrustRegionSettings check_;  ///< the learner's trust-region settings (the realized check's fields)
  Learner learner_;
};

}  // namespace hygipo
