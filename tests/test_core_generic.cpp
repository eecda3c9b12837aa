// The generic core on the double integrator: HyGIPO learns under model mismatch, and numerical
// trouble inside the loop (diverging rollouts, unsolved QPs) is handled, never a crash.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <functional>
#include <utility>

#include "double_integrator.hpp"
#include "hygipo/blas.hpp"
#include "hygipo/experiment.hpp"
#include "hygipo/rng.hpp"
#include "symmetric_passes.hpp"

namespace {
using namespace hygipo;
using test_systems::DoubleIntegrator;
using test_systems::DoubleIntegratorModel;

struct Scenario {
  std::shared_ptr<const DoubleIntegratorModel> nominal =
      std::make_shared<DoubleIntegratorModel>(DoubleIntegrator{});
  std::shared_ptr<const DoubleIntegratorModel> real_model =
      std::make_shared<DoubleIntegratorModel>(DoubleIntegrator{1.3, 0.3, 0.05});
  std::shared_ptr<const MlpPolicy> policy = test_systems::double_integrator_policy();
  TaskSpec task = test_systems::double_integrator_task();
  std::shared_ptr<const BoxReferenceSampler> refs = std::make_shared<BoxReferenceSampler>(
      (Vector(4) << -1, -1, 0, 0).finished(), (Vector(4) << 1, 1, 0, 0).finished());
  LearnerSettings learner;
  TrialSettings trial;
  Scenario() {
    trial.updates = 15;
    trial.test_references = 20;
    learner.trust_region.initial_radius = 0.05;
    learner.trust_region.max_radius = 0.2;
  }
};

UpdateProblem problem(const Scenario& s, std::vector<Vector> regularization_refs = {}) {
  return UpdateProblem{s.nominal, s.policy, s.task, s.learner, std::move(regularization_refs)};
}

TrialState initial_state(const Scenario& s, std::uint64_t seed) {
  return initial_trial_state(0, seed, *s.policy, *s.refs, s.trial.test_references,
                             s.learner.trust_region);
}

const auto ignore_checkpoint = [](const TrialState&, const std::vector<Trajectory>&) {};

TEST(GenericCore, DoubleIntegratorLearnsUnderMismatch) {
  Scenario s;
  auto real = std::make_shared<ModelRealSystem>(s.real_model);
  TrialRunner runner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial);
  TrialState st = initial_state(s, 3);
  int checkpoints = 0;
  runner.run(st, [&](const TrialState&, const std::vector<Trajectory>& tests) {
    ++checkpoints;
    EXPECT_EQ(tests.size(), st.test_references.size());  // the scored rollouts come along
  });
  ASSERT_EQ(st.history.size(), 16u);
  EXPECT_EQ(checkpoints, 16);
  EXPECT_EQ(st.history.back().samples, 60);
  const double first = st.history.front().terminal_mean, last = st.history.back().terminal_mean;
  EXPECT_LT(last, 0.3 * first) << "from " << first << " to " << last;
  EXPECT_LT(st.history.back().test_cost, 0.5 * st.history.front().test_cost);
}

/// A real system that changes the trajectories of chosen rollout calls [from, from + count).
class PerturbedSystem final : public RealSystem {
 public:
  using Perturbation = std::function<void(Trajectory&)>;
  /// `refs_of_call`, when given, collects the reference of every call in order.
  PerturbedSystem(std::shared_ptr<const NominalModel> m, int from, int count, Perturbation perturb,
                  std::vector<Vector>* refs_of_call = nullptr)
      : inner_(std::move(m)), from_(from), count_(count), perturb_(std::move(perturb)),
        refs_of_call_(refs_of_call) {}
  Trajectory rollout(const Policy& p, const Vector& th, const Vector& x0, const Vector& ref,
                     int N) const override {
    Trajectory t = inner_.rollout(p, th, x0, ref, N);
    const int call = calls_++;
    if (refs_of_call_) refs_of_call_->push_back(ref);
    if (call >= from_ && call < from_ + count_) perturb_(t);
    return t;
  }
  bool concurrent_rollouts() const override { return false; }

 private:
  ModelRealSystem inner_;
  int from_, count_;
  Perturbation perturb_;
  std::vector<Vector>* refs_of_call_;
  mutable std::atomic<int> calls_{0};
};

/// Diverged: the second half of the states is NaN.
void diverge(Trajectory& t) {
  const Index half = (t.states.cols() - 1) / 2;
  t.states.rightCols(half).setConstant(std::numeric_limits<double>::quiet_NaN());
}

TEST(GenericCore, DivergingRolloutsAreRejectedAndLogged) {
  Scenario s;
  s.trial.updates = 6;
  s.trial.test_references = 4;
  // Evaluation 0 uses calls 0–3, batch 1 calls 4–7, test 8–11, batch 2 calls 12–15: make two
  // rollouts of batch 2 and the whole batch 3 (calls 20–23) diverge.
  auto real = std::make_shared<PerturbedSystem>(s.real_model, 13, 2, diverge);
  TrialRunner runner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial);
  TrialState st = initial_state(s, 1);
  ASSERT_NO_THROW(runner.run(st, ignore_checkpoint));
  ASSERT_EQ(st.history.size(), 7u);
  EXPECT_EQ(st.history[2].batch_diverged, 2);
  // Batch 2 diverged after the accepted step 1: that step is undone; batch 3 diverged whole
  // with no step left to undo.
  ASSERT_EQ(st.history[1].update_summary.outcome, UpdateOutcome::Accepted);
  EXPECT_EQ(st.history[2].update_summary.outcome, UpdateOutcome::StepUndone);
  EXPECT_LT(st.history[2].update_summary.radius_next, st.history[1].update_summary.radius_next);
  EXPECT_TRUE(st.theta.allFinite());
  EXPECT_EQ(st.termination, TrialTermination::Completed);
}

TEST(GenericCore, RealizedCheckUndoesAPunishedStepAndRelearnsFromTheOldBatch) {
  for (const bool fixed_references : {true, false}) {
    SCOPED_TRACE(fixed_references ? "fixed references" : "sampled references");
    Scenario s;
    s.trial.updates = 4;
    s.trial.test_references = 4;
    const Vector ref_a = (Vector(4) << 0.5, -0.5, 0, 0).finished();
    const Vector ref_b = (Vector(4) << -0.5, 0.5, 0, 0).finished();
    if (fixed_references) {
      s.trial.training_references = {ref_a, ref_b};
      s.trial.rollouts_per_reference = 2;
    }
    s.learner.trust_region.realized_increase_tolerance = 0.5;
    const int checked = fixed_references ? 2 : 1;  // positions 0, 2 (one per reference) or 0
    s.learner.trust_region.realized_check_rollouts = checked;
    // Calls: evaluation 0 (0–3), batch 1 (4–7), test 1 (8–11), then update 2's check rollouts
    // (12, …), the first ones flown with the stepped θ: moved off by 5 — finite but costlier
    // than any other rollout, a step the real system punishes.
    std::vector<Vector> refs_of_call;
    auto real = std::make_shared<PerturbedSystem>(
        s.real_model, 12, checked, [](Trajectory& t) { t.states.topRows(2).array() += 5.0; },
        &refs_of_call);
    TrialRunner runner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial);
    TrialState st = initial_state(s, 1);
    std::vector<Vector> thetas;  // after evaluation 0, update 1, …
    runner.run(st, [&](const TrialState& t, const std::vector<Trajectory>&) { thetas.push_back(t.theta); });
    ASSERT_EQ(st.history.size(), 5u);
    const IterationMetrics &m1 = st.history[1], &m2 = st.history[2], &m4 = st.history[4];
    ASSERT_EQ(m1.update_summary.outcome, UpdateOutcome::Accepted);
    EXPECT_EQ(m1.realized_check, RealizedCheck::NotMade);
    EXPECT_EQ(m1.samples, 4);
    // The check re-flew the previous batch's references at the evenly spaced positions.
    ASSERT_GE(refs_of_call.size(), 12u + checked);
    for (int j = 0; j < checked; ++j) EXPECT_EQ(refs_of_call[12 + j], refs_of_call[4 + j * 4 / checked]);
    if (fixed_references) EXPECT_EQ(refs_of_call[13], ref_b);
    // Punished: undone, δ shrunk, and the update recomputed from batch 1 without new flights.
    EXPECT_EQ(m2.realized_check, RealizedCheck::Increased);
    EXPECT_EQ(m2.check_rollouts, checked);
    EXPECT_EQ(m2.samples, 4 + checked);
    EXPECT_GT(m2.check_cost, 1.5 * m2.check_baseline_cost);
    EXPECT_EQ(m2.learning_cost, m1.learning_cost);  // the same batch, learned from again
    ASSERT_FALSE(m2.update_summary.attempts.empty());
    EXPECT_NEAR(m2.update_summary.attempts.front().radius,
                s.learner.trust_region.shrink_factor *
                    std::min(m1.update_summary.radius_next, m1.update_summary.step_norm_inf),
                1e-15);
    EXPECT_EQ(refs_of_call.size() - 12u - checked, 4u * 3 + (m2.update_summary.accepted() ? 4u + checked : 4u))
        << "after the undo: test 2, then update 3's check (if update 2 stepped) or batch, test 3, …";
    // The last update takes no unchecked step: θ stays what the real system confirmed.
    EXPECT_EQ(m4.update_summary.outcome, UpdateOutcome::FinalCheck);
    EXPECT_TRUE(m4.update_summary.attempts.empty());
    if (m4.realized_check == RealizedCheck::Passed) EXPECT_TRUE(thetas[4] == thetas[3]);
    if (m4.realized_check == RealizedCheck::Increased) EXPECT_FALSE(thetas[4] == thetas[3]);
    EXPECT_TRUE(st.previous_theta.size() == 0);
    EXPECT_EQ(st.termination, TrialTermination::Completed);
  }
}

TEST(GenericCore, RealizedCheckWithSampledReferencesNeedsNewOnes) {
  Scenario s;
  s.learner.trust_region.realized_increase_tolerance = 0.1;
  s.learner.trust_region.realized_check_rollouts = s.trial.batch_size;
  auto real = std::make_shared<ModelRealSystem>(s.real_model);
  EXPECT_THROW(TrialRunner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial), InputError);
  s.learner.trust_region.realized_check_rollouts = s.trial.batch_size - 1;
  EXPECT_NO_THROW(TrialRunner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial));
}

/// A real system that punishes some parameter vectors: rollouts of θ whose entry sum falls in
/// every third band of width 1e-4 are moved off by 3 (finite, costlier). Deterministic in θ, so
/// that a resumed run meets the same punishments as an uninterrupted one.
class PunishingSystem final : public RealSystem {
 public:
  explicit PunishingSystem(std::shared_ptr<const NominalModel> m) : inner_(std::move(m)) {}
  Trajectory rollout(const Policy& p, const Vector& th, const Vector& x0, const Vector& ref,
                     int N) const override {
    Trajectory t = inner_.rollout(p, th, x0, ref, N);
    if (std::fmod(std::abs(th.sum()) * 1e4, 3.0) < 1.0) t.states.topRows(2).array() += 3.0;
    return t;
  }

 private:
  ModelRealSystem inner_;
};

/// A trial run straight through, and the same trial stopped after `at` updates and resumed
/// from that state by a new runner: {straight, resumed}.
std::pair<TrialState, TrialState> run_and_resume(const Scenario& s, std::shared_ptr<const RealSystem> real,
                                                 std::uint64_t seed, int at) {
  TrialState straight = initial_state(s, seed);
  TrialState resumed;
  TrialRunner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial)
      .run(straight, [&](const TrialState& t, const std::vector<Trajectory>&) {
        if (t.completed_updates == at) resumed = t;
      });
  EXPECT_EQ(resumed.completed_updates, at);
  TrialRunner(s.nominal, s.policy, std::move(real), s.task, s.refs, s.learner, s.trial)
      .run(resumed, ignore_checkpoint);
  return {std::move(straight), std::move(resumed)};
}

TEST(GenericCore, RealizedCheckRunResumesBitwise) {
  Scenario s;
  s.trial.updates = 10;
  s.trial.test_references = 4;
  s.learner.trust_region.realized_increase_tolerance = 0.2;
  s.learner.trust_region.realized_check_rollouts = 2;
  auto real = std::make_shared<PunishingSystem>(s.real_model);
  auto [straight, at_five] = run_and_resume(s, real, 5, 5);
  ASSERT_EQ(at_five.completed_updates, straight.completed_updates);
  EXPECT_TRUE(at_five.theta == straight.theta);
  ASSERT_EQ(at_five.history.size(), straight.history.size());
  int increased = 0, passed = 0;
  for (std::size_t i = 0; i < straight.history.size(); ++i) {
    EXPECT_EQ(at_five.history[i].terminal_mean, straight.history[i].terminal_mean) << i;
    EXPECT_EQ(at_five.history[i].samples, straight.history[i].samples) << i;
    EXPECT_EQ(at_five.history[i].realized_check, straight.history[i].realized_check) << i;
    increased += straight.history[i].realized_check == RealizedCheck::Increased;
    passed += straight.history[i].realized_check == RealizedCheck::Passed;
  }
  EXPECT_GT(passed, 0);  // both paths of the check ran
  EXPECT_GT(increased, 0);
}

TEST(GenericCore, SampleBudgetEndsTheTrialWhenTheNextBatchWouldNotFit) {
  Scenario s;
  s.trial.test_references = 4;
  auto real = std::make_shared<ModelRealSystem>(s.real_model);
  // Without the check a budget that is a multiple of the batch is the update count: 20 samples
  // and 5 updates give the same run bit for bit.
  s.trial.updates = 5;
  TrialState by_updates = initial_state(s, 2);
  TrialRunner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial).run(by_updates, ignore_checkpoint);
  s.trial.updates = 1000;
  s.trial.sample_budget = 20;
  TrialState by_budget = initial_state(s, 2);
  TrialRunner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial).run(by_budget, ignore_checkpoint);
  ASSERT_EQ(by_budget.history.size(), 6u);
  EXPECT_TRUE(by_budget.theta == by_updates.theta);
  EXPECT_EQ(by_budget.history.back().samples, 20);
  EXPECT_EQ(by_budget.termination, TrialTermination::Completed);
  // 22 leaves 2: not a batch.
  s.trial.sample_budget = 22;
  TrialState st = initial_state(s, 2);
  TrialRunner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial).run(st, ignore_checkpoint);
  EXPECT_EQ(st.history.back().samples, 20);
  // A budget below one batch is refused, naming the field.
  s.trial.sample_budget = 3;
  try {
    TrialRunner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial);
    ADD_FAILURE() << "a budget below the batch size was accepted";
  } catch (const SettingError& e) {
    EXPECT_EQ(e.key(), "sample_budget");
  }
}

TEST(GenericCore, SampleBudgetWithTheRealizedCheckSpendsWhatFailedChecksSaved) {
  Scenario s;
  s.trial.updates = 1000;
  s.trial.sample_budget = 40;
  s.trial.test_references = 4;
  s.learner.trust_region.realized_increase_tolerance = 0.2;
  s.learner.trust_region.realized_check_rollouts = 2;
  auto real = std::make_shared<PunishingSystem>(s.real_model);
  auto [straight, at_five] = run_and_resume(s, real, 5, 5);
  int failed_checks = 0;
  for (const auto& m : straight.history) failed_checks += m.realized_check == RealizedCheck::Increased;
  ASSERT_GT(failed_checks, 0);
  const int spent = straight.history.back().samples;
  EXPECT_LE(spent, 40);
  EXPECT_GT(spent + 4 + 2, 40) << "room was left for another checked batch";
  EXPECT_GT(straight.history.size(), 11u) << "a failed check costs 2 rollouts, not a batch of 4";
  EXPECT_EQ(straight.history.back().update_summary.outcome, UpdateOutcome::FinalCheck);
  EXPECT_TRUE(straight.previous_theta.size() == 0) << "the final policy is one the real system flew";
  EXPECT_EQ(straight.termination, TrialTermination::Completed);
  // Resumed mid-way, the budget ends the trial at the same update, bit for bit.
  ASSERT_EQ(at_five.history.size(), straight.history.size());
  EXPECT_TRUE(at_five.theta == straight.theta);
  // Too small a budget for one checked step is refused.
  s.trial.sample_budget = 5;
  EXPECT_THROW(TrialRunner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial), SettingError);
}

/// A real system on which every θ but the first one flown costs more (the states moved off by
/// 3): every step is refuted by the realized check.
class OnlyTheStartIsGood final : public RealSystem {
 public:
  explicit OnlyTheStartIsGood(std::shared_ptr<const NominalModel> m) : inner_(std::move(m)) {}
  Trajectory rollout(const Policy& p, const Vector& th, const Vector& x0, const Vector& ref,
                     int N) const override {
    if (start_.size() == 0) start_ = th;
    Trajectory t = inner_.rollout(p, th, x0, ref, N);
    if (!(th == start_)) t.states.topRows(2).array() += 3.0;
    return t;
  }
  bool concurrent_rollouts() const override { return false; }

 private:
  ModelRealSystem inner_;
  mutable Vector start_;
};

TEST(GenericCore, AStepRefutedAtTheMinimumRadiusIsNotFlownAgain) {
  Scenario s;
  s.trial.updates = 6;
  s.trial.test_references = 4;
  s.learner.trust_region.realized_increase_tolerance = 0.1;
  s.learner.trust_region.realized_check_rollouts = 2;
  s.learner.trust_region.min_radius = s.learner.trust_region.initial_radius;  // δ cannot shrink
  auto real = std::make_shared<OnlyTheStartIsGood>(s.real_model);
  TrialRunner runner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial);
  TrialState st = initial_state(s, 4);
  const Vector theta0 = st.theta;
  runner.run(st, ignore_checkpoint);
  ASSERT_EQ(st.history.size(), 7u);
  const auto& h = st.history;
  // Update 1 steps from the first batch; update 2's check refutes it. Recomputing from that
  // batch at the same δ would give the same step: instead it is dropped, and update 3 flies a
  // new batch (new references) at the restored θ and steps from it; update 4 refutes that step.
  ASSERT_EQ(h[1].update_summary.outcome, UpdateOutcome::Accepted);
  EXPECT_EQ(h[2].realized_check, RealizedCheck::Increased);
  EXPECT_EQ(h[2].update_summary.outcome, UpdateOutcome::BaselineRefuted);
  EXPECT_TRUE(h[2].update_summary.attempts.empty());
  EXPECT_EQ(h[2].samples, 4 + 2);
  EXPECT_EQ(h[3].realized_check, RealizedCheck::NotMade);
  EXPECT_EQ(h[3].samples, 4 + 2 + 4);
  EXPECT_NE(h[3].learning_cost, h[1].learning_cost) << "a new batch, not the refuted one's";
  EXPECT_EQ(h[3].update_summary.outcome, UpdateOutcome::Accepted);
  EXPECT_EQ(h[4].update_summary.outcome, UpdateOutcome::BaselineRefuted);
  EXPECT_FALSE(h[2].update_summary.counts_as_failure());
  EXPECT_TRUE(st.theta == theta0);
  EXPECT_EQ(st.termination, TrialTermination::Completed);
}

TEST(GenericCore, UnsolvedQpsShrinkTheRadiusThenStopCleanly) {
  Scenario s;
  s.trial.updates = 10;
  s.trial.test_references = 4;
  s.trial.max_consecutive_failures = 3;
  s.learner.qp.max_block_rounds = 0;  // no block phase …
  s.learner.qp.max_iterations = 1;    // … and one dual active-set iteration: never solved
  s.learner.trust_region.max_reoptimizations = 1;
  auto real = std::make_shared<ModelRealSystem>(s.real_model);
  TrialRunner runner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial);
  TrialState st = initial_state(s, 1);
  const Vector theta0 = st.theta;
  ASSERT_NO_THROW(runner.run(st, ignore_checkpoint));
  EXPECT_EQ(st.history.size(), 4u);  // stopped after 3 consecutive failures
  EXPECT_EQ(st.termination, TrialTermination::ConsecutiveFailures);
  EXPECT_FALSE(st.stop_message().empty());
  EXPECT_EQ(st.theta, theta0);       // no unsolved step was applied
  EXPECT_LT(st.trust_radius, s.learner.trust_region.initial_radius);
  const UpdateSummary& u = st.history[1].update_summary;
  EXPECT_EQ(u.outcome, UpdateOutcome::Rejected);
  ASSERT_EQ(u.attempts.size(), 2u);  // first radius and one tightened re-solve
  EXPECT_EQ(u.attempts[0].outcome, AttemptOutcome::QpUnsolved);
  EXPECT_EQ(u.attempts[0].qp_status, QpStatus::MaxIterations);
  EXPECT_DOUBLE_EQ(u.attempts[1].radius, u.attempts[0].radius * s.learner.trust_region.shrink_factor);
}

/// A batch of real rollouts whose starts miss the task's start by `scatter`·(fixed offsets).
std::vector<Trajectory> scattered_batch(const Scenario& s, const Vector& theta, double scatter) {
  ModelRealSystem real(s.real_model);
  Rng rng(11, 0);
  std::vector<Trajectory> batch;
  for (int b = 0; b < 4; ++b) {
    Vector x0 = s.task.initial_state, offset(4);
    for (int i = 0; i < 4; ++i) offset[i] = rng.uniform(-1, 1);
    x0 += scatter * offset;
    batch.push_back(real.rollout(*s.policy, theta, x0, s.refs->sample(rng), s.task.horizon));
  }
  return batch;
}

// Start handling of the update: without the start correction the quadratic model and the
// model check both start from the measured starts, so q(0), the check at θ̂ = 0 and the mean
// measured cost coincide. With it, q(0) is the batch moved to the task's start to first order
// and the check at θ̂ = 0 differs from it by the dropped second-order terms (halving the
// scatter quarters the gap), which is why the realized decrease is measured from the check's
// own start value.
TEST(GenericCore, StartCorrectionMovesTheBatchToTheTaskStart) {
  Scenario s;
  Rng rng(4, 0);
  const Vector theta0 = s.policy->initial_parameters(rng) * 2.0;
  s.learner.start_correction = false;
  {
    Learner learner(problem(s), 4);
    const auto batch = scattered_batch(s, theta0, 0.2);
    double mean = 0;
    for (const auto& tr : batch) mean += s.task.cost(tr) / 4.0;
    Vector theta = theta0;
    const UpdateSummary rec = learner.update(batch, theta);
    EXPECT_NEAR(rec.measured_cost, mean, 1e-9 * mean);
    EXPECT_NEAR(rec.hybrid_start_cost, mean, 1e-9 * mean);
  }
  s.learner.start_correction = true;
  double gap[2];
  for (int k = 0; k < 2; ++k) {
    Learner learner(problem(s), 4);
    const auto batch = scattered_batch(s, theta0, 0.02 / (1 << k));
    Vector theta = theta0;
    const UpdateSummary rec = learner.update(batch, theta);
    gap[k] = std::abs(rec.hybrid_start_cost - rec.measured_cost);
  }
  EXPECT_GT(gap[1], 1e-8);
  EXPECT_GT(gap[0] / gap[1], 3.0);
  EXPECT_LT(gap[0] / gap[1], 5.0);
}

TEST(GenericCore, BoxSpreadIsTheCentreAndTheCorners) {
  const BoxReferenceSampler box((Vector(4) << -1, 0, 2, 5).finished(),
                                (Vector(4) << 1, 0, 4, 5).finished());
  const std::vector<Vector> pts = box.spread();
  ASSERT_EQ(pts.size(), 5u);  // centre + 2² corners over the two free components
  EXPECT_EQ(pts[0], (Vector(4) << 0, 0, 3, 5).finished());
  for (std::size_t i = 1; i < pts.size(); ++i) {
    EXPECT_EQ(std::abs(pts[i][0]), 1.0);
    EXPECT_EQ(pts[i][1], 0.0);
    EXPECT_TRUE(pts[i][2] == 2.0 || pts[i][2] == 4.0);
    EXPECT_EQ(pts[i][3], 5.0);
  }
  for (std::size_t i = 1; i < pts.size(); ++i)
    for (std::size_t j = 1; j < i; ++j) EXPECT_NE(pts[i], pts[j]);
}

/// Mean |h(x, r; θ1) − h(x, r; θ0)| over measured states x of `batch` and references `refs`,
/// divided by |θ1 − θ0|: how much a step moved the policy's outputs per unit of step.
double output_change_per_step(const Policy& policy, const std::vector<Trajectory>& batch,
                              const std::vector<Vector>& refs, const Vector& th0,
                              const Vector& th1) {
  auto data = policy.make_data();
  Vector u0(policy.output_dim()), u1(policy.output_dim());
  double sum = 0;
  int count = 0;
  for (const auto& tr : batch)
    for (Index t = 0; t < tr.inputs.cols(); t += 4)
      for (const auto& r : refs) {
        policy.evaluate(tr.states.col(t), r, th0, *data, u0);
        policy.evaluate(tr.states.col(t), r, th1, *data, u1);
        sum += (u1 - u0).norm();
        ++count;
      }
  return sum / count / (th1 - th0).norm();
}

// Function-space damping: with a large μ the step still lowers the predicted cost but moves
// the policy's outputs at the regularization points far less per unit of step (it prefers
// directions the outputs do not see), and μ = 0 is the plain update.
TEST(GenericCore, OutputRegularizationKeepsThePolicyOutputsInPlace) {
  Scenario s;
  Rng rng(8, 0);
  const Vector theta0 = s.policy->initial_parameters(rng) * 2.0;
  const auto batch = scattered_batch(s, theta0, 0.0);
  const std::vector<Vector> refs = s.refs->spread();
  double change[2];
  for (int k = 0; k < 2; ++k) {
    s.learner.output_regularization = k == 0 ? 0.0 : 100.0;
    Learner learner(problem(s, refs), 4);
    Vector theta = theta0;
    const UpdateSummary rec = learner.update(batch, theta);
    ASSERT_EQ(rec.final_attempt().qp_status, QpStatus::Solved);
    EXPECT_LT(rec.final_attempt().predicted_cost, rec.measured_cost);
    ASSERT_GT((theta - theta0).norm(), 0.0);
    change[k] = output_change_per_step(*s.policy, batch, refs, theta0, theta);
  }
  EXPECT_LT(change[1], 0.3 * change[0]) << change[0] << " vs " << change[1];
}

// Output anchors: the function-space damping also at the states of an earlier batch (flown to
// other references, each state with its own reference) keeps the outputs there in place far
// better than the damping over this batch alone, the step still lowers the predicted cost,
// and the dense and low-rank forms agree with anchors too.
TEST(GenericCore, OutputAnchorsKeepTheOutputsWhereEarlierBatchesFlew) {
  Scenario s;
  Rng rng(8, 0), anchor_rng(9, 0);
  const Vector theta0 = s.policy->initial_parameters(rng) * 2.0;
  const auto batch = scattered_batch(s, theta0, 0.0);
  ModelRealSystem real(s.real_model);
  std::vector<Trajectory> earlier;
  for (int b = 0; b < 4; ++b)
    earlier.push_back(real.rollout(*s.policy, theta0, s.task.initial_state, s.refs->sample(anchor_rng),
                                   s.task.horizon));
  OutputAnchors anchors;
  anchors.add_batch(earlier, s.task.horizon, 1);
  ASSERT_EQ(anchors.size(), 4u * 10u);  // every N/10-th state of 4 rollouts
  // Output change per unit step at the anchors' own (state, reference) pairs.
  auto anchor_change = [&](const Vector& theta) {
    auto data = s.policy->make_data();
    Vector u0(s.policy->output_dim()), u1(s.policy->output_dim());
    double sum = 0;
    for (std::size_t a = 0; a < anchors.size(); ++a) {
      s.policy->evaluate(anchors.states[a], anchors.references[a], theta0, *data, u0);
      s.policy->evaluate(anchors.states[a], anchors.references[a], theta, *data, u1);
      sum += (u1 - u0).norm();
    }
    return sum / static_cast<double>(anchors.size()) / (theta - theta0).norm();
  };
  s.learner.output_regularization = 30.0;
  const OutputAnchors none;
  double change[2];
  Vector with_anchors;
  for (int k = 0; k < 2; ++k) {
    Learner learner(problem(s), 4);
    Vector theta = theta0;
    UpdateSummary rec;
    learner.update(batch, k == 0 ? none : anchors, theta, rec);
    ASSERT_EQ(rec.final_attempt().qp_status, QpStatus::Solved);
    EXPECT_LT(rec.final_attempt().predicted_cost, rec.measured_cost);
    ASSERT_GT((theta - theta0).norm(), 0.0);
    change[k] = anchor_change(theta);
    if (k == 1) with_anchors = theta;
  }
  EXPECT_LT(change[1], 0.5 * change[0]) << change[0] << " vs " << change[1];
  s.learner.qp_form = "low_rank";
  Learner low_rank(problem(s), 4);
  Vector theta = theta0;
  UpdateSummary rec;
  low_rank.update(batch, anchors, theta, rec);
  EXPECT_TRUE(rec.low_rank_qp);
  EXPECT_LT((theta - with_anchors).lpNorm<Eigen::Infinity>(), 1e-7 * (with_anchors - theta0).lpNorm<Eigen::Infinity>());
}

// The anchors' window: the pairs of the last `max_batches` batches, oldest first.
TEST(GenericCore, OutputAnchorsKeepTheLastBatches) {
  Scenario s;
  Rng rng(3, 0);
  const Vector theta0 = s.policy->initial_parameters(rng);
  ModelRealSystem real(s.real_model);
  std::vector<std::vector<Trajectory>> batches(3);
  for (int b = 0; b < 3; ++b)
    for (int r = 0; r <= b; ++r)  // batch b has b + 1 rollouts
      batches[b].push_back(real.rollout(*s.policy, theta0, s.task.initial_state, s.refs->sample(rng), s.task.horizon));
  OutputAnchors a;
  for (const auto& b : batches) a.add_batch(b, s.task.horizon, 2);
  EXPECT_EQ(a.batch_pairs, (std::vector<int>{20, 30}));
  ASSERT_EQ(a.size(), 50u);
  EXPECT_EQ(a.references.size(), 50u);
  EXPECT_EQ(a.states.front(), batches[1][0].states.col(0));
  EXPECT_EQ(a.references.front(), batches[1][0].reference);
  EXPECT_EQ(a.states.back(), batches[2][2].states.col(s.task.horizon - s.task.horizon / 10));
  a.add_batch(batches[0], s.task.horizon, 0);
  EXPECT_EQ(a.size(), 0u);
  EXPECT_TRUE(a.batch_pairs.empty());
}

// The low-rank form (learner.qp_form "low_rank": H = D + AᵀA kept as its rows) is the same
// update as the dense form: the same attempts, predicted costs and step, with the state rows
// and with the function-space damping rows appended to A.
TEST(GenericCore, LowRankFormGivesTheDenseUpdate) {
  Scenario s;
  Rng rng(8, 0);
  const Vector theta0 = s.policy->initial_parameters(rng) * 2.0;
  const auto batch = scattered_batch(s, theta0, 0.0);
  const std::vector<Vector> refs = s.refs->spread();
  for (const double mu : {0.0, 1.0}) {
    s.learner.output_regularization = mu;
    Vector theta[2];
    UpdateSummary rec[2];
    for (int k = 0; k < 2; ++k) {
      s.learner.qp_form = k == 0 ? "dense" : "low_rank";
      Learner learner(problem(s, refs), 4);
      theta[k] = theta0;
      rec[k] = learner.update(batch, theta[k]);
    }
    SCOPED_TRACE("mu " + std::to_string(mu));
    ASSERT_EQ(rec[0].attempts.size(), rec[1].attempts.size());
    for (size_t a = 0; a < rec[0].attempts.size(); ++a) {
      EXPECT_EQ(rec[1].attempts[a].qp_status, rec[0].attempts[a].qp_status);
      EXPECT_NEAR(rec[1].attempts[a].predicted_cost, rec[0].attempts[a].predicted_cost,
                  1e-9 * std::abs(rec[0].attempts[a].predicted_cost));
      EXPECT_EQ(rec[1].attempts[a].qp_active_bounds, rec[0].attempts[a].qp_active_bounds);
    }
    EXPECT_EQ(rec[1].outcome, rec[0].outcome);
    EXPECT_FALSE(rec[0].low_rank_qp);
    EXPECT_TRUE(rec[1].low_rank_qp);
    const double step = (theta[0] - theta0).lpNorm<Eigen::Infinity>();
    ASSERT_GT(step, 0.0);
    EXPECT_LT((theta[1] - theta[0]).lpNorm<Eigen::Infinity>(), 1e-7 * step);
  }
  // "auto" takes the form of smaller estimated work: in multiply-adds, dense = w_H·m·k²/2 +
  // k³/6 and low-rank = w_N·(m²·k/2 + 20·m³/6), w = ½ for float32 pieces. Both float32: the
  // crossover solves 1.5r + 1 = 1.5r² + 10r³ (r = m/k), r ≈ 0.52; double Hessian with float32
  // Newton matrix: 3r + 1 = 1.5r² + 10r³, r ≈ 0.61.
  LearnerSettings forms;
  forms.hessian_precision = "single";
  EXPECT_TRUE(use_low_rank_form(forms, 500, 1000));
  EXPECT_FALSE(use_low_rank_form(forms, 540, 1000));
  EXPECT_FALSE(use_low_rank_form(forms, 1000, 1000));
  forms.hessian_precision = "double";
  EXPECT_TRUE(use_low_rank_form(forms, 600, 1000));
  EXPECT_FALSE(use_low_rank_form(forms, 620, 1000));
  EXPECT_DOUBLE_EQ(dense_form_cost(forms, 600, 1000), 600.0 * 1e6 / 2 + 1e9 / 6);
  EXPECT_DOUBLE_EQ(low_rank_form_cost(forms, 600, 1000),
                   0.5 * (3.6e5 * 1000 / 2 + 20 * 2.16e8 / 6));
  forms.qp_form = "low_rank";
  EXPECT_TRUE(use_low_rank_form(forms, 10000, 400));
  forms.qp_form = "dense";
  EXPECT_FALSE(use_low_rank_form(forms, 1, 400));
}

// The trust region's rule, call by call: it is the only writer of δ.
TEST(TrustRegion, TypedCallsFollowTheRule) {
  TrustRegionSettings t;
  t.initial_radius = 0.02;
  t.min_radius = 0.004;
  t.max_radius = 0.05;
  t.shrink_factor = 0.5;
  t.grow_factor = 1.5;
  t.max_reoptimizations = 6;
  TrustRegion tr(t);
  EXPECT_EQ(tr.radius(), 0.02);
  tr.begin_update();
  EXPECT_TRUE(tr.retry_after(AttemptOutcome::RatioBelowAccept, 0));
  EXPECT_EQ(tr.attempt_radius(), 0.01);
  EXPECT_TRUE(tr.retry_after(AttemptOutcome::QpUnsolved, 1));
  EXPECT_EQ(tr.attempt_radius(), 0.005);
  // 0.005 · 0.5 < min_radius: the search ends, and the rejection clamps at min_radius.
  EXPECT_FALSE(tr.retry_after(AttemptOutcome::RatioBelowAccept, 2));
  tr.reject();
  EXPECT_EQ(tr.radius(), 0.004);
  // A boundary step with ρ ≥ grow_ratio grows δ (capped at max_radius) …
  tr.restore(0.04);
  tr.begin_update();
  tr.accept(0.9, 0.04);
  EXPECT_EQ(tr.radius(), 0.05);
  // … an interior one or a mediocre ratio keeps the attempt's radius.
  tr.begin_update();
  tr.accept(0.9, 0.01);
  EXPECT_EQ(tr.radius(), 0.05);
  tr.begin_update();
  tr.accept(0.5, 0.05);
  EXPECT_EQ(tr.radius(), 0.05);
  // No predicted decrease is not cured by a smaller radius: no retry.
  tr.begin_update();
  EXPECT_FALSE(tr.retry_after(AttemptOutcome::NoPredictedDecrease, 0));
  // A punished step halves δ.
  tr.undo_step();
  EXPECT_EQ(tr.radius(), 0.025);
  // … or, when the punished step was shorter than δ, halves the step's length.
  tr.undo_step(0.016);
  EXPECT_EQ(tr.radius(), 0.008);
  tr.undo_step(0.04);
  EXPECT_EQ(tr.radius(), 0.004);  // min(δ, |θ̂|) · shrink, clamped at min_radius
  EXPECT_THROW(tr.restore(1.0), InputError);
}

TEST(TrustRegion, SettingErrorsNameTheField) {
  LearnerSettings s;
  s.trust_region.shrink_factor = 1.0;
  try {
    s.validate();
    FAIL() << "shrink_factor = 1 must be refused";
  } catch (const SettingError& e) {
    EXPECT_EQ(e.key(), "trust_region.shrink_factor");
  }
}

// The build compiles without floating-point contraction (CMakeLists.txt, HYGIPO_FP_FLAGS), so
// that a*b + c rounds twice wherever it is written and results do not depend on inlining. With
// a = 1 + 2⁻³⁰, b = 1 − 2⁻³⁰, c = −1: ab = 1 − 2⁻⁶⁰ rounds to 1, so a*b + c is 0, while a fused
// multiply-add gives −2⁻⁶⁰ exactly (the second expectation shows the test can tell them apart).
namespace {
double product_plus(double a, double b, double c) { return a * b + c; }
}  // namespace
TEST(Build, FloatingPointExpressionsAreNotContracted) {
  volatile double a = 1 + std::ldexp(1.0, -30), b = 1 - std::ldexp(1.0, -30), c = -1;
  EXPECT_EQ(product_plus(a, b, c), 0.0);
  EXPECT_EQ(std::fma(double{a}, double{b}, double{c}), -std::ldexp(1.0, -60));
}

// syrk_lower_add: the lower triangle of C + alpha·AᵀA, bitwise the same for every thread count
// (fixed panels, issue 10 #17), on sizes that are and are not multiples of the panel width.
// The blocked Cholesky of the low-rank form's Newton systems: L Lᵀ = A, the strict upper
// triangle untouched, the same bits for every thread count, and an indefinite matrix refused.
TEST(Blas, BlockedCholeskyIsExactAndTheSameForEveryThreadCount) {
  use_single_threaded_blas();
  // 5 · panel + 3: six panels, so that the next step's factorization overlaps the updates.
  for (const int n : {7, kSyrkPanel, 2 * kSyrkPanel + 41, 5 * kSyrkPanel + 3}) {
    Rng rng(static_cast<std::uint64_t>(n), 1);
    Matrix V(n + 5, n);
    for (Index i = 0; i < V.size(); ++i) V.data()[i] = rng.uniform(-1.0, 1.0);
    const Matrix A = V.transpose() * V + Matrix::Identity(n, n);
    Matrix padded = Matrix::Constant(n + 3, n, 42.0);  // lda > n: a block of a buffer
    padded.topRows(n) = A;
    for (Index j = 1; j < n; ++j)
      for (Index i = 0; i < j; ++i) padded(i, j) = -7.0;
    Matrix one = padded;
    ASSERT_TRUE(cholesky_lower_in_place(one.data(), n, one.outerStride(), 1));
    const Matrix L = one.topRows(n).triangularView<Eigen::Lower>();
    EXPECT_LT((L * L.transpose() - A).lpNorm<Eigen::Infinity>(), 1e-10 * A.lpNorm<Eigen::Infinity>());
    for (Index j = 1; j < n; ++j)
      for (Index i = 0; i < j; ++i) ASSERT_EQ(one(i, j), -7.0);
    for (Index j = 0; j < n; ++j) ASSERT_EQ(one(n, j), 42.0);
    for (const int threads : {2, 3}) {
      Matrix many = padded;
      ASSERT_TRUE(cholesky_lower_in_place(many.data(), n, many.outerStride(), threads));
      EXPECT_EQ(std::memcmp(one.data(), many.data(), sizeof(double) * one.size()), 0)
          << "n = " << n << ", threads = " << threads;
    }
    // Refused whether the failing pivot is in the last panel or the first (the others' work is
    // then skipped).
    for (const Index bad : {Index{n - 1}, Index{0}}) {
      Matrix indefinite = A;
      indefinite(bad, bad) = -1.0;
      EXPECT_FALSE(cholesky_lower_in_place(indefinite.data(), n, indefinite.outerStride(), 2));
    }
  }
}

// The float32 factorization (the low-rank QP's Newton matrix): L Lᵀ within float32 roundoff of
// A, the same bits for every thread count, and indefinite matrices refused.
TEST(Blas, SingleBlockedCholeskyIsWithinItsRoundoffAndTheSameForEveryThreadCount) {
  use_single_threaded_blas();
  for (const int n : {7, 2 * kSyrkPanel + 41, 5 * kSyrkPanel + 3}) {
    Rng rng(static_cast<std::uint64_t>(n), 2);
    Matrix V(n + 5, n);
    for (Index i = 0; i < V.size(); ++i) V.data()[i] = rng.uniform(-1.0, 1.0);
    const Matrix A = V.transpose() * V + Matrix::Identity(n, n);
    Eigen::MatrixXf padded = Eigen::MatrixXf::Constant(n + 3, n, 42.0f);
    padded.topRows(n) = A.cast<float>();
    Eigen::MatrixXf one = padded;
    ASSERT_TRUE(cholesky_lower_in_place(one.data(), n, one.outerStride(), 1));
    const Matrix L = one.topRows(n).cast<double>().triangularView<Eigen::Lower>();
    // Backward error of a Cholesky factorization: |LLᵀ − A| ≤ c·n·u·|A| with u = 2⁻²⁴.
    const double bound = 4.0 * n * std::ldexp(1.0, -24) * A.lpNorm<Eigen::Infinity>();
    EXPECT_LT((L * L.transpose() - A).lpNorm<Eigen::Infinity>(), bound) << "n = " << n;
    EXPECT_GT((L * L.transpose() - A).lpNorm<Eigen::Infinity>(), 0.0);  // it is float32
    for (Index j = 0; j < n; ++j) ASSERT_EQ(one(n, j), 42.0f);
    for (const int threads : {2, 3}) {
      Eigen::MatrixXf many = padded;
      ASSERT_TRUE(cholesky_lower_in_place(many.data(), n, many.outerStride(), threads));
      EXPECT_EQ(std::memcmp(one.data(), many.data(), sizeof(float) * one.size()), 0)
          << "n = " << n << ", threads = " << threads;
    }
    Eigen::MatrixXf indefinite = A.cast<float>();
    indefinite(n / 2, n / 2) = -1.0f;
    EXPECT_FALSE(cholesky_lower_in_place(indefinite.data(), n, indefinite.outerStride(), 2));
  }
}

// The dense update's elementwise passes over k × k matrices: the threaded, chunked lower
// triangle and the tiled mirror give bitwise the plain Eigen loops' results, on sizes that are
// and are not multiples of the chunk, for 1 and 2 threads; the lower pass leaves the strict
// upper triangle alone.
TEST(SymmetricPasses, LowerAssignAndMirrorMatchThePlainLoops) {
  for (const int n : {1, 63, 64, 200}) {
    Rng rng(static_cast<std::uint64_t>(n), 4);
    Matrix a(n, n), b(n, n);
    for (Index i = 0; i < a.size(); ++i) a.data()[i] = rng.uniform(-1.0, 1.0);
    for (Index i = 0; i < b.size(); ++i) b.data()[i] = rng.uniform(-1.0, 1.0);
    const double w = 0.37;
    Matrix expected = Matrix::Constant(n, n, 5.0);
    expected.triangularView<Eigen::Lower>() = a + w * b;
    expected.triangularView<Eigen::StrictlyUpper>() = expected.transpose();
    for (const int threads : {1, 2}) {
      Matrix got = Matrix::Constant(n, n, 5.0);
      detail::assign_lower(got, threads, [&](Index i, Index j) { return a(i, j) + w * b(i, j); });
      for (Index j = 1; j < n; ++j)
        for (Index i = 0; i < j; ++i) ASSERT_EQ(got(i, j), 5.0) << "n = " << n;
      detail::mirror_lower_to_upper(got, threads);
      EXPECT_EQ(std::memcmp(got.data(), expected.data(), sizeof(double) * got.size()), 0)
          << "n = " << n << ", threads = " << threads;
    }
  }
}

TEST(Blas, CholeskyInverseIsTheSymmetricInverse) {
  use_single_threaded_blas();
  for (const int n : {1, 9, 300}) {
    Rng rng(static_cast<std::uint64_t>(n), 2);
    Matrix V(n + 4, n);
    for (Index i = 0; i < V.size(); ++i) V.data()[i] = rng.uniform(-1.0, 1.0);
    const Matrix A = V.transpose() * V + 0.1 * Matrix::Identity(n, n);
    Matrix work = Matrix::Constant(n + 2, n, 42.0);  // lda > n: a block of a buffer
    work.topRows(n) = A;
    ASSERT_TRUE(cholesky_lower_in_place(work.data(), n, work.outerStride(), 1));
    ASSERT_TRUE(cholesky_inverse_in_place(work.data(), n, work.outerStride()));
    const Matrix inverse = work.topRows(n);
    EXPECT_EQ((inverse - inverse.transpose()).lpNorm<Eigen::Infinity>(), 0.0);  // both triangles
    const double condition = A.norm() * inverse.norm();
    EXPECT_LT((A * inverse - Matrix::Identity(n, n)).lpNorm<Eigen::Infinity>(), 1e-13 * condition);
    for (Index j = 0; j < n; ++j) ASSERT_EQ(work(n, j), 42.0);
  }
  Matrix singular = Matrix::Identity(3, 3);
  singular(1, 1) = 0.0;  // a factor with a zero pivot
  EXPECT_FALSE(cholesky_inverse_in_place(singular.data(), 3, 3));
}

TEST(Blas, SyrkLowerAddIsTheSameForEveryThreadCount) {
  use_single_threaded_blas();
  for (const int k : {5, kSyrkPanel, 2 * kSyrkPanel + 37}) {
    Rng rng(static_cast<std::uint64_t>(k), 0);
    Matrix A(301, k), C0(k, k);
    for (Index i = 0; i < A.size(); ++i) A.data()[i] = rng.uniform(-1.0, 1.0);
    for (Index i = 0; i < C0.size(); ++i) C0.data()[i] = rng.uniform(-1.0, 1.0);
    Matrix one = C0;
    syrk_lower_add(A, 0.7, one, 1);
    const Matrix expected = C0 + 0.7 * A.transpose() * A;
    for (Index j = 0; j < k; ++j)
      for (Index i = j; i < k; ++i) ASSERT_NEAR(one(i, j), expected(i, j), 1e-11) << i << "," << j;
    for (Index j = 1; j < k; ++j)  // the strict upper triangle is not touched
      for (Index i = 0; i < j; ++i) ASSERT_EQ(one(i, j), C0(i, j));
    for (const int threads : {2, 3, 8}) {
      Matrix many = C0;
      syrk_lower_add(A, 0.7, many, threads);
      EXPECT_EQ(std::memcmp(one.data(), many.data(), sizeof(double) * one.size()), 0)
          << "k = " << k << ", threads = " << threads;
    }
  }
}

// The float32 syrk_lower_add: within its roundoff bound of the double one, |ΔC_ij| ≤
// 4·√rows·2⁻²⁴·√(C_ii C_jj) (a float32 dot product of `rows` terms, with margin), on columns
// whose scales span six decades as sensitivities to different layers do; bitwise the same for
// every thread count.
TEST(Blas, SingleSyrkLowerAddIsWithinItsRoundoffBound) {
  use_single_threaded_blas();
  const Index rows = 1200;
  for (const int k : {5, 2 * kSyrkPanel + 37}) {
    Rng rng(static_cast<std::uint64_t>(k), 3);
    Matrix A(rows, k);
    for (Index j = 0; j < k; ++j) {
      const double scale = std::pow(10.0, rng.uniform(-3.0, 3.0));
      for (Index i = 0; i < rows; ++i) A(i, j) = scale * rng.uniform(-1.0, 1.0);
    }
    Matrix exact = Matrix::Zero(k, k);
    syrk_lower_add(A, 0.5, exact, 1);
    const Eigen::MatrixXf Af = A.cast<float>();
    Eigen::MatrixXf one = Eigen::MatrixXf::Zero(k, k);
    syrk_lower_add(Af.data(), rows, k, Af.outerStride(), 0.5f, one.data(), one.outerStride(), 1);
    const double tol = 4.0 * std::sqrt(static_cast<double>(rows)) * std::ldexp(1.0, -24);
    double worst = 0;
    for (Index j = 0; j < k; ++j)
      for (Index i = j; i < k; ++i)
        worst = std::max(worst, std::abs(one(i, j) - exact(i, j)) / std::sqrt(exact(i, i) * exact(j, j)));
    EXPECT_LT(worst, tol) << "k = " << k;
    EXPECT_GT(worst, 0.0);  // it is float32
    for (const int threads : {2, 3}) {
      Eigen::MatrixXf many = Eigen::MatrixXf::Zero(k, k);
      syrk_lower_add(Af.data(), rows, k, Af.outerStride(), 0.5f, many.data(), many.outerStride(), threads);
      EXPECT_EQ(std::memcmp(one.data(), many.data(), sizeof(float) * one.size()), 0)
          << "k = " << k << ", threads = " << threads;
    }
  }
}

}  // namespace
