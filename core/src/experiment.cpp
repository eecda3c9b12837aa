#include "hygipo/experiment.hpp"

#include <chrono>
#include <cmath>
#include <iomanip>
#include <limits>
#include <sstream>

namespace hygipo {

namespace {
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}
}  // namespace

void TrialSettings::validate() const {
  if (updates < 0) throw InputError("experiment.updates must be >= 0");
  if (batch_size < 1) throw InputError("experiment.batch_size must be >= 1");
  if (test_references < 1) throw InputError("experiment.test_waypoints must be >= 1");
  if (max_consecutive_failures < 1)
    throw InputError("experiment.max_consecutive_failures must be >= 1");
  if (threads < 1) throw InputError("threads must be >= 1");
  if (rollouts_per_reference < 1) throw InputError("experiment.rollouts_per_waypoint must be >= 1");
  if (!training_references.empty() &&
      batch_size != static_cast<int>(training_references.size()) * rollouts_per_reference)
    throw InputError("experiment.batch_size must equal the number of task.training_waypoints times "
                     "experiment.rollouts_per_waypoint");
}

TrialState initial_trial_state(int trial, std::uint64_t seed, const Policy& policy,
                               const ReferenceSampler& test_sampler, int test_references) {
  TrialState s;
  s.trial = trial;
  s.seed = seed;
  Rng init_rng(seed, 0);
  s.theta = policy.initial_parameters(init_rng);
  s.training_rng = Rng(seed, 1);
  Rng test_rng(seed, 2);
  for (int i = 0; i < test_references; ++i) s.test_references.push_back(test_sampler.sample(test_rng));
  return s;
}

TrialRunner::TrialRunner(std::shared_ptr<const NominalModel> model,
                         std::shared_ptr<const Policy> policy,
                         std::shared_ptr<const RealSystem> real, TaskSpec task,
                         std::shared_ptr<const ReferenceSampler> training_sampler,
                         LearnerSettings learner, TrialSettings trial)
    : model_(model),
      policy_(policy),
      real_(std::move(real)),
      task_(task),
      training_sampler_(std::move(training_sampler)),
      trial_(trial),
      learner_(model, policy, task, [&] {
        learner.threads = trial.threads;
        return learner;
      }()) {
  trial_.validate();
  if (training_sampler_) learner_.set_regularization_references(training_sampler_->spread());
}

namespace {
/// SplitMix64 finalizer: decorrelates consecutive integers.
std::uint64_t mix(std::uint64_t z) {
  z += 0x9e3779b97f4a7c15ULL;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}
}  // namespace

std::uint64_t TrialRunner::rollout_seed_base(std::uint64_t trial_seed, int update, int kind) {
  return mix(mix(mix(trial_seed) ^ static_cast<std::uint64_t>(update)) ^
             static_cast<std::uint64_t>(kind));
}

std::vector<Trajectory> TrialRunner::rollouts(const Vector& theta, const std::vector<Vector>& refs,
                                              std::uint64_t seed_base) const {
  std::vector<Trajectory> out(refs.size());
  const int threads = real_->concurrent_rollouts() ? trial_.threads : 1;
#pragma omp parallel for num_threads(threads) schedule(dynamic)
  for (int i = 0; i < static_cast<int>(refs.size()); ++i)
    out[i] = real_->rollout_seeded(*policy_, theta, task_.initial_state, refs[i], task_.horizon,
                                   mix(seed_base ^ static_cast<std::uint64_t>(i)));
  return out;
}

void TrialRunner::evaluate(const Vector& theta, const std::vector<Vector>& references,
                           IterationMetrics& m, std::vector<Trajectory>* trajectories,
                           std::uint64_t seed_base) const {
  const auto t0 = Clock::now();
  std::vector<Trajectory> trajs = rollouts(theta, references, seed_base);
  double cost = 0, dist = 0, dist2 = 0;
  int good = 0;
  m.test_diverged = 0;
  for (const auto& tr : trajs) {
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
  if (trajectories) *trajectories = std::move(trajs);
}

void TrialRunner::run(TrialState& s, const std::function<void(const TrialState&)>& on_checkpoint) {
  if (s.history.empty()) {
    IterationMetrics m;
    m.learning_cost = std::numeric_limits<double>::quiet_NaN();
    evaluate(s.theta, s.test_references, m, nullptr, rollout_seed_base(s.seed, 0, 1));
    s.learner.radius = learner_.radius();
    s.history.push_back(m);
    on_checkpoint(s);
  }
  learner_.restore(s.learner);
  while (!s.finished && s.completed_updates < trial_.updates) {
    IterationMetrics m;
    m.update = s.completed_updates + 1;
    m.samples = s.history.back().samples + trial_.batch_size;
    std::vector<Vector> refs;
    if (trial_.training_references.empty()) {
      for (int i = 0; i < trial_.batch_size; ++i)
        refs.push_back(training_sampler_->sample(s.training_rng));
    } else {
      for (const Vector& r : trial_.training_references)
        for (int k = 0; k < trial_.rollouts_per_reference; ++k) refs.push_back(r);
    }
    auto t0 = Clock::now();
    std::vector<Trajectory> batch = rollouts(s.theta, refs, rollout_seed_base(s.seed, m.update, 0)),
                            usable;
    m.rollout_seconds = seconds_since(t0);
    double cost = 0;
    std::string failures;
    for (auto& tr : batch) {
      if (!tr.failure.empty()) {
        ++m.batch_failed;  // not delivered: dropped, and not a sign of a bad step
        if (failures.empty()) failures = tr.failure;
      } else if (tr.is_finite()) {
        cost += task_.cost(tr);
        usable.push_back(std::move(tr));
      } else {
        ++m.batch_diverged;
      }
    }
    const std::string failure_note =
        m.batch_failed > 0 ? std::to_string(m.batch_failed) + " rollout(s) not delivered by the real "
                             "system (first: " + failures + "); "
                           : "";
    m.learning_cost = usable.empty() ? std::numeric_limits<double>::infinity()
                                     : cost / static_cast<double>(usable.size());
    bool failed = false;
    if (m.batch_diverged > 0 && s.previous_theta.size() > 0) {
      // The last step produced diverging rollouts: undo it and tighten the trust region.
      s.theta = s.previous_theta;
      s.previous_theta.resize(0);
      learner_.shrink_radius();
      m.update_record.event = std::to_string(m.batch_diverged) +
                              " batch rollout(s) diverged: last step undone, radius shrunk";
      m.update_record.radius_next = learner_.radius();
      failed = true;
    } else if (const double factor = learner_.settings().trust_region.rollback_factor;
               factor > 0 && s.previous_theta.size() > 0 && m.batch_diverged == 0 &&
               !usable.empty() && m.learning_cost > factor * s.history.back().learning_cost) {
      // The real system contradicts the model's verdict on the last step: undo it.
      std::ostringstream note;
      note << "measured cost rose " << std::setprecision(3)
           << m.learning_cost / s.history.back().learning_cost
           << "-fold: last step undone, radius shrunk; ";
      s.theta = s.previous_theta;
      s.previous_theta.resize(0);
      learner_.shrink_radius_below(s.history.back().update_record.step_norm_inf);
      m.update_record.event = note.str();
      m.update_record.radius_next = learner_.radius();
    } else if (usable.empty() && m.batch_diverged == 0) {
      m.update_record.event = "no usable batch rollout: no update";
      m.update_record.radius_next = learner_.radius();
      failed = true;
    } else if (usable.empty()) {
      learner_.shrink_radius();
      m.update_record.event = "every batch rollout diverged: no update";
      m.update_record.radius_next = learner_.radius();
      failed = true;
    } else {
      const Vector before = s.theta;
      m.update_record = learner_.update(usable, s.theta);
      if (m.batch_diverged > 0)
        m.update_record.event += std::to_string(m.batch_diverged) + " diverged rollout(s) dropped; ";
      // Numerical trouble (an unsolved QP) counts toward stopping; a step the trust-region
      // check declined is ordinary and does not.
      failed = m.update_record.qp_status != "solved";
      if (m.update_record.accepted) s.previous_theta = before;
    }
    m.update_record.event = failure_note + m.update_record.event;
    s.consecutive_failures = failed ? s.consecutive_failures + 1 : 0;
    evaluate(s.theta, s.test_references, m, nullptr, rollout_seed_base(s.seed, m.update, 1));
    s.completed_updates += 1;
    s.learner = learner_.state();
    s.history.push_back(m);
    if (s.consecutive_failures >= trial_.max_consecutive_failures) {
      s.finished = true;
      s.stop_reason = "stopped after " + std::to_string(s.consecutive_failures) +
                      " consecutive rejected updates (last: " + m.update_record.event +
                      "); the checkpoint holds the last good policy";
    }
    if (s.completed_updates >= trial_.updates) s.finished = true;
    on_checkpoint(s);
  }
  s.finished = true;
}

}  // namespace hygipo
