// The generic core on the double integrator: HyGIPO learns under model mismatch, and numerical
// trouble inside the loop (diverging rollouts, unsolved QPs) is handled, never a crash.
#include <gtest/gtest.h>

#include <atomic>

#include "double_integrator.hpp"
#include "hygipo/experiment.hpp"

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

TEST(GenericCore, DoubleIntegratorLearnsUnderMismatch) {
  Scenario s;
  auto real = std::make_shared<ModelRealSystem>(s.real_model);
  TrialRunner runner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial);
  TrialState st = initial_trial_state(0, 3, *s.policy, *s.refs, s.trial.test_references);
  int checkpoints = 0;
  runner.run(st, [&](const TrialState&) { ++checkpoints; });
  ASSERT_EQ(st.history.size(), 16u);
  EXPECT_EQ(checkpoints, 16);
  EXPECT_EQ(st.history.back().samples, 60);
  const double first = st.history.front().terminal_mean, last = st.history.back().terminal_mean;
  EXPECT_LT(last, 0.3 * first) << "from " << first << " to " << last;
  EXPECT_LT(st.history.back().test_cost, 0.5 * st.history.front().test_cost);
}

/// A real system that diverges (returns NaN states) on chosen rollout calls.
class FlakySystem final : public RealSystem {
 public:
  FlakySystem(std::shared_ptr<const NominalModel> m, int fail_from, int fail_count)
      : inner_(std::move(m)), fail_from_(fail_from), fail_count_(fail_count) {}
  Trajectory rollout(const Policy& p, const Vector& th, const Vector& x0, const Vector& ref,
                     int N) const override {
    Trajectory t = inner_.rollout(p, th, x0, ref, N);
    const int call = calls_++;
    if (call >= fail_from_ && call < fail_from_ + fail_count_)
      t.states.rightCols(N / 2).setConstant(std::numeric_limits<double>::quiet_NaN());
    return t;
  }
  bool concurrent_rollouts() const override { return false; }

 private:
  ModelRealSystem inner_;
  int fail_from_, fail_count_;
  mutable std::atomic<int> calls_{0};
};

TEST(GenericCore, DivergingRolloutsAreRejectedAndLogged) {
  Scenario s;
  s.trial.updates = 6;
  s.trial.test_references = 4;
  // Evaluation 0 uses calls 0–3, batch 1 calls 4–7, test 8–11, batch 2 calls 12–15: make two
  // rollouts of batch 2 and the whole batch 3 (calls 20–23) diverge.
  auto real = std::make_shared<FlakySystem>(s.real_model, 13, 2);
  TrialRunner runner(s.nominal, s.policy, real, s.task, s.refs, s.learner, s.trial);
  TrialState st = initial_trial_state(0, 1, *s.policy, *s.refs, s.trial.test_references);
  ASSERT_NO_THROW(runner.run(st, [](const TrialState&) {}));
  ASSERT_EQ(st.history.size(), 7u);
  EXPECT_EQ(st.history[2].batch_diverged, 2);
  EXPECT_NE(st.history[2].update_record.event.find("diverged"), std::string::npos);
  EXPECT_TRUE(st.theta.allFinite());
  EXPECT_TRUE(st.stop_reason.empty());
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
  TrialState st = initial_trial_state(0, 1, *s.policy, *s.refs, s.trial.test_references);
  const Vector theta0 = st.theta;
  ASSERT_NO_THROW(runner.run(st, [](const TrialState&) {}));
  EXPECT_EQ(st.history.size(), 4u);  // stopped after 3 consecutive failures
  EXPECT_FALSE(st.stop_reason.empty());
  EXPECT_EQ(st.theta, theta0);       // no unsolved step was applied
  EXPECT_LT(st.learner.radius, s.learner.trust_region.initial_radius);
  EXPECT_NE(st.history[1].update_record.qp_status, "solved");
}

}  // namespace
