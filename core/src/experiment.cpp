#include "hygipo/experiment.hpp"

#include "parallel.hpp"

#include <chrono>
#include <cmath>
#include <limits>

namespace hygipo {

namespace {
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

/// SplitMix64 finalizer: decorrelates consecutive integers.
std::uint64_t mix(std::uint64_t z) {
  z += 0x9e3779b97f4a7c15ULL;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

UpdateProblem make_problem(std::shared_ptr<const NominalModel> model,
                           std::shared_ptr<const Policy> policy, const TaskSpec& task,
                           LearnerSettings settings, const TrialSettings& trial,
                           const ReferenceSampler* training_sampler) {
  settings.threads = trial.threads;
  UpdateProblem p{std::move(model), std::move(policy), task, settings, {}};
  if (training_sampler) p.regularization_references = training_sampler->spread();
  return p;
}
}  // namespace

void TrialSettings::validate() const {
  if (updates < 0) throw SettingError("updates", "must be >= 0");
  if (sample_budget < 0) throw SettingError("sample_budget", "must be >= 0 (0: no budget)");
  if (sample_budget > 0 && sample_budget < batch_size)
    throw SettingError("sample_budget", "must be 0 (no budget) or at least batch_size");
  if (batch_size < 1) throw SettingError("batch_size", "must be >= 1");
  if (test_references < 1) throw SettingError("test_references", "must be >= 1");
  if (max_consecutive_failures < 1) throw SettingError("max_consecutive_failures", "must be >= 1");
  if (threads < 1) throw SettingError("threads", "must be >= 1");
  if (rollouts_per_reference < 1) throw SettingError("rollouts_per_reference", "must be >= 1");
  if (!training_references.empty() &&
      batch_size != static_cast<int>(training_references.size()) * rollouts_per_reference)
    throw SettingError("batch_size",
                       "must equal the number of training references times rollouts_per_reference");
}

std::string TrialState::stop_message() const {
  if (termination != TrialTermination::ConsecutiveFailures) return "";
  std::string last = history.empty() ? "none" : std::string(to_string(history.back().update_summary.outcome));
  return "stopped after " + std::to_string(consecutive_failures) +
         " consecutive failed updates (last outcome: " + last +
         "); the checkpoint holds the last good policy";
}

TrialState initial_trial_state(int trial, std::uint64_t seed, const Policy& policy,
                               const ReferenceSampler& test_sampler, int test_references,
                               const TrustRegionSettings& trust_region) {
  TrialState s;
  s.trial = trial;
  s.seed = seed;
  Rng init_rng(seed, 0);
  s.theta = policy.initial_parameters(init_rng);
  s.training_rng = Rng(seed, 1);
  Rng test_rng(seed, 2);
  for (int i = 0; i < test_references; ++i) s.test_references.push_back(test_sampler.sample(test_rng));
  s.trust_radius = trust_region.initial_radius;
  return s;
}

TrialRunner::TrialRunner(std::shared_ptr<const NominalModel> model,
                         std::shared_ptr<const Policy> policy,
                         std::shared_ptr<const RealSystem> real, TaskSpec task,
                         std::shared_ptr<const ReferenceSampler> training_sampler,
                         LearnerSettings learner, TrialSettings trial)
    : policy_(policy),
      real_(std::move(real)),
      task_(task),
      training_sampler_(std::move(training_sampler)),
      trial_((trial.validate(), std::move(trial))),
      check_(learner.trust_region),
      learner_(make_problem(std::move(model), std::move(policy), task, std::move(learner), trial_,
                            training_sampler_.get()),
               trial_.batch_size) {
  validate_realized_check(trial_, check_);
}

void TrialRunner::set_threads(int threads) {
  learner_.set_threads(threads);
  trial_.threads = threads;
}

void validate_realized_check(const TrialSettings& trial, const TrustRegionSettings& trust_region) {
  if (!trust_region.realized_check_on()) return;
  const int r = trust_region.realized_check_rollouts, b = trial.batch_size;
  if (r > b)
    throw SettingError("realized_check_rollouts", "(" + std::to_string(r) + ") must not exceed the batch size (" +
                                                      std::to_string(b) + ")");
  if (trial.training_references.empty() && r >= b)
    throw SettingError("realized_check_rollouts",
                       "(" + std::to_string(r) + ") must be below the batch size (" + std::to_string(b) +
                           ") when training references are sampled, so that every batch has new ones");
  if (trial.sample_budget > 0 && trial.sample_budget < b + r)
    throw SettingError("realized_check_rollouts",
                       "(" + std::to_string(r) + ") plus the batch size (" + std::to_string(b) +
                           ") must not exceed experiment.sample_budget (" + std::to_string(trial.sample_budget) +
                           "): a step could never be checked");
}

const Trajectory* MeasuredBatch::at(int p) const {
  for (std::size_t i = 0; i < positions.size(); ++i)
    if (positions[i] == p) return &rollouts[i];
  return nullptr;
}

std::uint64_t TrialRunner::rollout_seed_base(std::uint64_t trial_seed, int update, int kind) {
  return mix(mix(mix(trial_seed) ^ static_cast<std::uint64_t>(update)) ^
             static_cast<std::uint64_t>(kind));
}

std::vector<Trajectory> TrialRunner::rollouts(const Vector& theta, const std::vector<Vector>& refs,
                                              std::uint64_t seed_base) const {
  std::vector<Trajectory> out(refs.size());
  const int threads = real_->concurrent_rollouts() ? trial_.threads : 1;
  detail::parallel_for(
      threads, static_cast<int>(refs.size()),
      [&](int i) {
        out[i] = real_->rollout_seeded(*policy_, theta, task_.initial_state, refs[i], task_.horizon,
                                       mix(seed_base ^ static_cast<std::uint64_t>(i)));
      },
      /*dynamic_schedule=*/true);
  return out;
}

std::vector<Trajectory> TrialRunner::evaluate(const Vector& theta,
                                              const std::vector<Vector>& references,
                                              IterationMetrics& m, std::uint64_t seed_base) const {
  const auto t0 = Clock::now();
  std::vector<Trajectory> trajs = rollouts(theta, references, seed_base);
  double cost = 0, dist = 0, dist2 = 0;
  int good = 0;
  m.test_diverged = 0;
  m.test_undelivered = 0;
  for (const auto& tr : trajs) {
    if (!tr.failure.empty()) {
      // Not delivered: says nothing about θ, so neither a divergence nor part of the means.
      ++m.test_undelivered;
      if (m.delivery_failure.empty()) m.delivery_failure = tr.failure;
      continue;
    }
    if (!tr.is_finite()) {
      ++m.test_diverged;
      continue;
    }
    const double d = task_.terminal_error(tr);
    cost += task_.cost(tr);
    dist += d;
    dist2 += d * d;
    ++good;
  }
  const double nan = std::numeric_limits<double>::quiet_NaN();
  m.test_cost = good ? cost / good : nan;
  m.terminal_mean = good ? dist / good : nan;
  m.terminal_std = good ? std::sqrt(std::max(0.0, dist2 / good - m.terminal_mean * m.terminal_mean)) : nan;
  m.test_seconds = seconds_since(t0);
  return trajs;
}

std::vector<Trajectory> TrialRunner::training_batch(TrialState& s, IterationMetrics& m) {
  std::vector<Vector> refs;
  if (trial_.training_references.empty()) {
    for (int i = 0; i < trial_.batch_size; ++i)
      refs.push_back(training_sampler_->sample(s.training_rng));
  } else {
    for (const Vector& r : trial_.training_references)
      for (int k = 0; k < trial_.rollouts_per_reference; ++k) refs.push_back(r);
  }
  const auto t0 = Clock::now();
  std::vector<Trajectory> batch = rollouts(s.theta, refs, rollout_seed_base(s.seed, m.update, 0));
  m.rollout_seconds = seconds_since(t0);
  std::vector<Trajectory> usable;
  double cost = 0;
  for (auto& tr : batch) {
    if (!tr.failure.empty()) {
      ++m.batch_failed;  // not delivered: dropped, and not a sign of a bad step
      if (m.delivery_failure.empty()) m.delivery_failure = tr.failure;
    } else if (tr.is_finite()) {
      cost += task_.cost(tr);
      usable.push_back(std::move(tr));
    } else {
      ++m.batch_diverged;
    }
  }
  m.learning_cost = usable.empty() ? std::numeric_limits<double>::infinity()
                                   : cost / static_cast<double>(usable.size());
  return usable;
}

void TrialRunner::step_from(const std::vector<Trajectory>& batch, TrialState& s, UpdateSummary& u) {
  const Vector before = s.theta;
  learner_.update(batch, s.anchors, s.theta, u);
  if (u.accepted()) s.previous_theta = before;
}

void TrialRunner::remember_anchors(const std::vector<Trajectory>& batch, TrialState& s) const {
  const LearnerSettings& l = learner_.problem().settings;
  if (l.output_regularization > 0 && l.output_anchor_batches > 0)
    s.anchors.add_batch(batch, task_.horizon, l.output_anchor_batches);
}

void TrialRunner::plain_update(TrialState& s, IterationMetrics& m) {
  TrustRegion& trust_region = learner_.trust_region();
  const std::vector<Trajectory> usable = training_batch(s, m);
  // Samples are rollouts the real system delivered (diverged ones included: they were flown).
  m.samples = s.history.back().samples + trial_.batch_size - m.batch_failed;
  UpdateSummary& u = m.update_summary;
  const bool stepped = s.previous_theta.size() > 0;
  if (stepped && m.batch_diverged > 0) {
    // The last step produced diverging rollouts: undo it and tighten the trust region.
    s.theta = s.previous_theta;
    s.previous_theta.resize(0);
    trust_region.undo_step();
    u.outcome = UpdateOutcome::StepUndone;
  } else if (usable.empty() && m.batch_diverged == 0) {
    u.outcome = UpdateOutcome::NoUsableBatch;
  } else if (usable.empty()) {
    trust_region.undo_step();
    u.outcome = UpdateOutcome::AllDiverged;
  } else {
    step_from(usable, s, u);
    remember_anchors(usable, s);
  }
}

std::vector<int> TrialRunner::check_positions() const {
  // Evenly spaced, so that with fixed references repeated in blocks every reference is checked.
  std::vector<int> p;
  const int r = check_.realized_check_rollouts, b = trial_.batch_size;
  for (int j = 0; j < r; ++j) p.push_back(j * b / r);
  return p;
}

std::vector<Trajectory> TrialRunner::fly_positions(const Vector& theta, const std::vector<Vector>& refs,
                                                   const std::vector<int>& positions,
                                                   std::uint64_t seed_base, IterationMetrics& m) const {
  std::vector<Trajectory> out(positions.size());
  const int threads = real_->concurrent_rollouts() ? trial_.threads : 1;
  detail::parallel_for(
      threads, static_cast<int>(positions.size()),
      [&](int i) {
        const int p = positions[i];
        out[i] = real_->rollout_seeded(*policy_, theta, task_.initial_state, refs[p], task_.horizon,
                                       mix(seed_base ^ static_cast<std::uint64_t>(p)));
      },
      /*dynamic_schedule=*/true);
  for (const Trajectory& tr : out) {
    if (!tr.failure.empty()) {
      ++m.batch_failed;
      if (m.delivery_failure.empty()) m.delivery_failure = tr.failure;
    } else if (!tr.is_finite()) {
      ++m.batch_diverged;
    }
  }
  return out;
}

bool TrialRunner::last_update(const TrialState& s, int update) const {
  if (update >= trial_.updates) return true;
  if (trial_.sample_budget <= 0) return false;
  // After this update, the next one must still fit: a batch and the check of its step, or
  // (without the check) a batch, and this one's own batch before it.
  const int b = trial_.batch_size;
  const int after_next = check_.realized_check_on() ? b + check_.realized_check_rollouts : 2 * b;
  return s.history.back().samples + after_next > trial_.sample_budget;
}

void TrialRunner::checked_update(TrialState& s, IterationMetrics& m, bool last) {
  // Every batch is flown at a θ the real system has confirmed, or first confirms the pending
  // step on `check_positions()` of the baseline; the last update takes no unchecked step.
  TrustRegion& trust_region = learner_.trust_region();
  UpdateSummary& u = m.update_summary;
  const int b = trial_.batch_size;
  const std::uint64_t seed_base = rollout_seed_base(s.seed, m.update, 0);
  const auto t0 = Clock::now();
  int flown = 0;
  auto finish = [&] {
    m.samples = s.history.back().samples + flown - m.batch_failed;
    m.rollout_seconds = seconds_since(t0);
  };
  auto undo_and_recompute = [&](RealizedCheck why) {
    m.realized_check = why;
    s.theta = s.previous_theta;
    s.previous_theta.resize(0);
    const UpdateSummary& refuted = s.history.back().update_summary;
    trust_region.undo_step(refuted.step_norm_inf);
    double cost = 0;
    for (const Trajectory& tr : s.baseline.rollouts) cost += task_.cost(tr);
    m.learning_cost = cost / static_cast<double>(s.baseline.rollouts.size());
    finish();
    if (last) {
      u.outcome = UpdateOutcome::FinalCheck;
    } else if (trust_region.radius() >= refuted.final_attempt().radius) {
      // δ is at its minimum: the baseline's data would give the refuted step again. Drop them;
      // the next update flies a new batch at the restored θ.
      s.baseline = MeasuredBatch{};
      u.outcome = UpdateOutcome::BaselineRefuted;
    } else {
      // The baseline was flown at the restored θ: learn from it again, at the smaller δ.
      step_from(s.baseline.rollouts, s, u);
    }
  };

  MeasuredBatch batch;
  batch.references.resize(b);
  std::vector<Trajectory> at_position(b);
  std::vector<bool> done(b, false);
  const bool pending = s.previous_theta.size() > 0 && !s.baseline.empty();
  if (pending) {
    const std::vector<int> positions = check_positions();
    const std::vector<Trajectory> check = fly_positions(s.theta, s.baseline.references, positions, seed_base, m);
    flown += static_cast<int>(positions.size());
    m.check_rollouts = static_cast<int>(positions.size());
    double after = 0, before = 0, after_all = 0;
    int compared = 0, usable = 0;
    for (std::size_t i = 0; i < positions.size(); ++i) {
      const int p = positions[i];
      batch.references[p] = s.baseline.references[p];
      at_position[p] = check[i];
      done[p] = true;
      if (!check[i].failure.empty() || !check[i].is_finite()) continue;
      after_all += task_.cost(check[i]);
      ++usable;
      if (const Trajectory* old = s.baseline.at(p)) {
        after += task_.cost(check[i]);
        before += task_.cost(*old);
        ++compared;
      }
    }
    if (usable > 0) m.check_cost = after_all / usable;
    if (compared > 0) m.check_baseline_cost = before / compared;
    if (m.batch_diverged > 0) return undo_and_recompute(RealizedCheck::Diverged);
    if (compared > 0 && trust_region.realized_increase(before / compared, after / compared))
      return undo_and_recompute(RealizedCheck::Increased);
    m.realized_check = RealizedCheck::Passed;
    if (last) {
      s.previous_theta.resize(0);
      m.learning_cost = m.check_cost;
      u.outcome = UpdateOutcome::FinalCheck;
      return finish();
    }
  } else if (last) {
    // θ is confirmed and a step now could not be: nothing to fly.
    m.learning_cost = std::numeric_limits<double>::quiet_NaN();
    u.outcome = UpdateOutcome::FinalCheck;
    return finish();
  }

  std::vector<int> rest;
  for (int p = 0; p < b; ++p) {
    if (done[p]) continue;
    rest.push_back(p);
    batch.references[p] = trial_.training_references.empty()
                              ? training_sampler_->sample(s.training_rng)
                              : trial_.training_references[p / trial_.rollouts_per_reference];
  }
  const std::vector<Trajectory> flown_rest = fly_positions(s.theta, batch.references, rest, seed_base, m);
  flown += static_cast<int>(rest.size());
  for (std::size_t i = 0; i < rest.size(); ++i) at_position[rest[i]] = flown_rest[i];
  if (pending && m.batch_diverged > 0) return undo_and_recompute(RealizedCheck::Diverged);
  s.previous_theta.resize(0);  // θ is confirmed: this batch becomes the baseline

  double cost = 0;
  for (int p = 0; p < b; ++p) {
    Trajectory& tr = at_position[p];
    if (!tr.failure.empty() || !tr.is_finite()) continue;
    cost += task_.cost(tr);
    batch.positions.push_back(p);
    batch.rollouts.push_back(std::move(tr));
  }
  finish();
  if (batch.rollouts.empty()) {
    m.learning_cost = std::numeric_limits<double>::infinity();
    if (m.batch_diverged > 0) {
      trust_region.undo_step();
      u.outcome = UpdateOutcome::AllDiverged;
    } else {
      u.outcome = UpdateOutcome::NoUsableBatch;
    }
    return;
  }
  m.learning_cost = cost / static_cast<double>(batch.rollouts.size());
  s.baseline = std::move(batch);
  step_from(s.baseline.rollouts, s, u);
  remember_anchors(s.baseline.rollouts, s);
}

void TrialRunner::run(TrialState& s, const CheckpointFn& on_checkpoint) {
  TrustRegion& trust_region = learner_.trust_region();
  if (s.history.empty()) {
    IterationMetrics m;
    m.learning_cost = std::numeric_limits<double>::quiet_NaN();
    const std::vector<Trajectory> tests =
        evaluate(s.theta, s.test_references, m, rollout_seed_base(s.seed, 0, 1));
    s.history.push_back(m);
    if (s.completed_updates >= trial_.updates) s.termination = TrialTermination::Completed;
    on_checkpoint(s, tests);
  }
  trust_region.restore(s.trust_radius);
  while (!s.finished() && s.completed_updates < trial_.updates) {
    IterationMetrics m;
    m.update = s.completed_updates + 1;
    const bool last = last_update(s, m.update);
    if (check_.realized_check_on())
      checked_update(s, m, last);
    else
      plain_update(s, m);
    UpdateSummary& u = m.update_summary;
    u.radius_next = trust_region.radius();
    s.consecutive_failures = u.counts_as_failure() ? s.consecutive_failures + 1 : 0;
    const std::vector<Trajectory> tests =
        evaluate(s.theta, s.test_references, m, rollout_seed_base(s.seed, m.update, 1));
    s.completed_updates += 1;
    s.trust_radius = trust_region.radius();
    s.history.push_back(std::move(m));
    if (s.consecutive_failures >= trial_.max_consecutive_failures)
      s.termination = TrialTermination::ConsecutiveFailures;
    else if (last)
      s.termination = TrialTermination::Completed;
    on_checkpoint(s, tests);
  }
}

}  // namespace hygipo
