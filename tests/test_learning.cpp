// End to end on the quadcopter benchmark: a short seeded run lowers the test terminal distance;
// an interrupted and resumed CLI run equals an uninterrupted one bitwise.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "hygipo/quadcopter/benchmark.hpp"

namespace {
using namespace hygipo;
namespace fs = std::filesystem;

TEST(QuadLearning, ShortSeededRunLowersTestDistance) {
  quad::BenchmarkConfig cfg;
  cfg.trial.updates = 6;
  cfg.trial.test_references = 10;
  cfg.trial.threads = 2;
  const quad::Benchmark b = quad::make_benchmark(cfg);
  TrialRunner runner(b.nominal, b.policy, b.real, b.task, b.waypoints, cfg.learner, cfg.trial);
  TrialState st = initial_trial_state(0, 0, *b.policy, *b.waypoints, cfg.trial.test_references,
                                      cfg.learner.trust_region);
  runner.run(st, [](const TrialState&, const std::vector<Trajectory>&) {});
  const double first = st.history.front().terminal_mean, last = st.history.back().terminal_mean;
  EXPECT_LT(last, 0.4 * first) << first << " -> " << last;
  EXPECT_LT(last, 0.25);
  for (const auto& m : st.history) EXPECT_EQ(m.test_diverged, 0);
}

// TrialRunner::set_threads between updates (what concurrent trials do when a worker runs out
// of trials) changes no result: 1, 2, 1, … threads give the run of 1 thread throughout.
TEST(QuadLearning, ChangingTheThreadCountBetweenUpdatesChangesNoResult) {
  quad::BenchmarkConfig cfg;
  cfg.trial.updates = 4;
  cfg.trial.test_references = 4;
  cfg.trial.threads = 1;
  cfg.learner.threads = 1;
  const quad::Benchmark b = quad::make_benchmark(cfg);
  auto run_with = [&](bool alternate) {
    TrialRunner runner(b.nominal, b.policy, b.real, b.task, b.waypoints, cfg.learner, cfg.trial);
    TrialState st = initial_trial_state(0, 2, *b.policy, *b.waypoints, cfg.trial.test_references,
                                        cfg.learner.trust_region);
    runner.run(st, [&](const TrialState& s, const std::vector<Trajectory>&) {
      if (alternate) runner.set_threads(s.completed_updates % 2 == 0 ? 2 : 1);
    });
    return st;
  };
  const TrialState fixed = run_with(false), alternating = run_with(true);
  ASSERT_EQ(fixed.history.size(), alternating.history.size());
  EXPECT_EQ(fixed.theta, alternating.theta);
  for (size_t i = 0; i < fixed.history.size(); ++i) {
    EXPECT_EQ(fixed.history[i].terminal_mean, alternating.history[i].terminal_mean) << i;
    EXPECT_EQ(fixed.history[i].test_cost, alternating.history[i].test_cost) << i;
  }
}

std::string slurp(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

/// metrics.csv without the wall-time columns (which legitimately differ between runs).
std::string metrics_without_timings(const fs::path& p) {
  std::istringstream in(slurp(p));
  std::string line, out;
  std::vector<bool> keep;
  bool header = true;
  while (std::getline(in, line)) {
    std::vector<std::string> cells;
    std::stringstream ls(line);
    std::string c;
    while (std::getline(ls, c, ',')) cells.push_back(c);
    if (header) {
      for (const auto& h : cells) keep.push_back(h.find("seconds") == std::string::npos);
      header = false;
    }
    for (size_t i = 0; i < cells.size() && i < keep.size(); ++i)
      if (keep[i]) out += cells[i] + ",";
    out += "\n";
  }
  return out;
}

/// The files of trial `t` that a run's results consist of are the same in runs `a` and `b`:
/// final_policy.json and test_trajectories.csv bytewise, metrics.csv but for its timings.
void expect_same_trial_files(const fs::path& a, const fs::path& b, const std::string& t) {
  EXPECT_EQ(slurp(a / t / "final_policy.json"), slurp(b / t / "final_policy.json")) << t;
  EXPECT_EQ(metrics_without_timings(a / t / "metrics.csv"), metrics_without_timings(b / t / "metrics.csv")) << t;
  EXPECT_EQ(slurp(a / t / "test_trajectories.csv"), slurp(b / t / "test_trajectories.csv")) << t;
}

int run(const std::string& args) {
  const std::string cmd = std::string(HYGIPO_BINARY) + " " + args + " > /dev/null 2>&1";
  const int rc = std::system(cmd.c_str());
  return WEXITSTATUS(rc);
}

/// A fresh directory `<tmp>/hygipo_<name>_<pid>` for one test's runs, removed again at the end.
struct ScratchDir {
  fs::path base;
  explicit ScratchDir(const std::string& name)
      : base(fs::temp_directory_path() / ("hygipo_" + name + "_" + std::to_string(::getpid()))) {
    fs::remove_all(base);
    fs::create_directories(base);
  }
  ~ScratchDir() { fs::remove_all(base); }
  /// Writes `json` to base/cfg.json and returns "--config <that file>".
  std::string config(const std::string& json) const {
    std::ofstream(base / "cfg.json") << json;
    return "--config " + (base / "cfg.json").string();
  }
};

// learner.hessian_precision "single": the float32 cost Hessian (and function-space metric G)
// changes the QP's solution by no more than a strongly convex QP's perturbation bound allows.
// For min ½zᵀHz + gᵀz over a fixed convex set, with solutions z_d (H_d) and z_s (H_s) and
// H_s ⪰ μI, the optimality conditions give μ|z_s − z_d|² ≤ (z_d − z_s)ᵀ(H_s − H_d)z_d, so
// |z_s − z_d| ≤ |(H_s − H_d) z_d| / μ. Here μ ≥ λ_d − |H_s − H_d|_F, with λ_d = ε·mean(diag H_cost)
// the double run's Levenberg–Marquardt damping (the cost part and G are positive semidefinite).
// The first update of the paper benchmark's fixture (863 bounds active), the same batch for both,
// without and with the function-space damping (μ_out = 1, as configs/paper_hardware.json).
TEST(QuadLearning, SingleHessianStepIsWithinThePerturbationBound) {
  for (const double output_regularization : {0.0, 1.0}) {
    SCOPED_TRACE("output_regularization " + std::to_string(output_regularization));
    quad::BenchmarkConfig cfg;
    cfg.learner.threads = 2;
    cfg.learner.output_regularization = output_regularization;
    const quad::Benchmark b = quad::make_benchmark(cfg);
    Rng rng(0, 0), wrng(0, 1);
    const Vector theta0 = b.policy->initial_parameters(rng);
    std::vector<Trajectory> batch;
    for (int i = 0; i < 4; ++i)
      batch.push_back(b.real->rollout(*b.policy, theta0, b.task.initial_state,
                                      b.waypoints->sample(wrng), b.task.horizon));
    struct FirstQp {
      Matrix H;
      Vector g, z;
    } qp[2];
    UpdateSummary summary[2];
    for (int k = 0; k < 2; ++k) {
      LearnerSettings settings = cfg.learner;
      settings.hessian_precision = k == 0 ? "double" : "single";
      Learner learner(UpdateProblem{b.nominal, b.policy, b.task, settings, {}}, 4);
      learner.set_qp_observer([&, k](const QpSnapshot& snap) {
        if (snap.attempt != 0) return;
        qp[k].H = snap.hessian;
        qp[k].g = snap.gradient;
        qp[k].z = snap.result.z;
        ASSERT_EQ(snap.result.status, QpStatus::Solved);
      });
      Vector theta = theta0;
      summary[k] = learner.update(batch, theta);
    }
    ASSERT_EQ(qp[0].H.rows(), b.policy->num_params());
    ASSERT_EQ(qp[1].H.rows(), b.policy->num_params());
    // The gradient stays double: M_θᵀ(√w ⊙ r) instead of (√w ⊙ M_θ)ᵀr, the same to roundoff.
    EXPECT_LE((qp[1].g - qp[0].g).norm(), 1e-13 * qp[0].g.norm());
    // mean(diag H_damped) = (1 + μ_out + ε)·mean(diag H_cost), since G enters scaled to H_cost's
    // mean diagonal.
    const double eps = cfg.learner.step_regularization;
    const auto k = static_cast<double>(qp[0].H.rows());
    const double damping = eps / (1.0 + output_regularization + eps) * qp[0].H.trace() / k;
    const Matrix E = qp[1].H - qp[0].H;
    const double mu = damping - E.norm();
    ASSERT_GT(mu, 0.0);
    const double bound = (E * qp[0].z).norm() / mu;
    const double change = (qp[1].z - qp[0].z).norm();
    std::printf("single vs double Hessian (output_regularization %g): |dH|_F/|H|_F %.3e, |dz| %.3e, "
                "bound %.3e, |z| %.3e\n",
                output_regularization, E.norm() / qp[0].H.norm(), change, bound, qp[0].z.norm());
    EXPECT_GT(change, 0.0);  // the float32 path did run
    EXPECT_LE(change, bound * (1 + 1e-6) + 1e-12 * qp[0].z.norm());
    // …and the bound itself is small: float32 roundoff, not a different problem.
    EXPECT_LT(E.norm(), 1e-5 * qp[0].H.norm());
    EXPECT_LT(change, 1e-4 * qp[0].z.norm()) << "step changed by " << change << " of " << qp[0].z.norm();
    EXPECT_EQ(summary[1].outcome, summary[0].outcome);
  }
}

// With a damping far below the float32 roundoff of H (ε = 1e-8, and fewer cost rows than
// parameters, so H's null space is only the damping), the float32 H is not positive definite.
// The learner then rebuilds that update's H in double: the update equals the double run's
// bitwise, and says so.
TEST(QuadLearning, IndefiniteSingleHessianIsRebuiltInDouble) {
  quad::BenchmarkConfig cfg;
  cfg.task.horizon = 60;  // 720 cost rows on 1859 parameters
  cfg.learner.threads = 2;
  cfg.learner.qp_form = "dense";
  cfg.learner.step_regularization = 1e-8;
  const quad::Benchmark b = quad::make_benchmark(cfg);
  Rng rng(3, 0), wrng(3, 1);
  const Vector theta0 = b.policy->initial_parameters(rng);
  std::vector<Trajectory> batch;
  for (int i = 0; i < 4; ++i)
    batch.push_back(b.real->rollout(*b.policy, theta0, b.task.initial_state, b.waypoints->sample(wrng),
                                    b.task.horizon));
  Vector theta[2] = {theta0, theta0};
  UpdateSummary summary[2];
  for (int k = 0; k < 2; ++k) {
    LearnerSettings settings = cfg.learner;
    settings.hessian_precision = k == 0 ? "double" : "single";
    Learner learner(UpdateProblem{b.nominal, b.policy, b.task, settings, {}}, 4);
    summary[k] = learner.update(batch, theta[k]);
  }
  EXPECT_FALSE(summary[0].hessian_rebuilt_in_double);
  EXPECT_TRUE(summary[1].hessian_rebuilt_in_double);
  ASSERT_FALSE(summary[1].attempts.empty());
  EXPECT_EQ(summary[1].attempts.front().qp_status, QpStatus::Solved);
  EXPECT_EQ(summary[1].outcome, summary[0].outcome);
  EXPECT_EQ(theta[1], theta[0]);
  EXPECT_NE(theta[0], theta0);
}

TEST(QuadLearning, ResumeEqualsUninterruptedRun) {
  const ScratchDir scratch("resume");
  const fs::path& base = scratch.base;
  // A small run that still exercises every piece of learner state (θ, previous θ, radius, RNG,
  // output anchors: a window of 2 batches, so that one is dropped in the third update; the
  // residual correction, refitted from each batch, with its metric stored in the checkpoint).
  const std::string common = scratch.config(R"({"experiment": {"trials": 2, "updates": 3, "test_waypoints": 4},
      "learner": {"output_regularization": 1.0, "output_anchor_batches": 2,
                  "residual_correction": "increment_scale"}})") +
                             " --threads 2 --no-plots --quiet --seed 5";
  ASSERT_EQ(run("train " + common + " --out " + (base / "full").string()), 0);
  ASSERT_EQ(run("train " + common + " --out " + (base / "cut").string() + " --stop-after-updates 2"), 3);
  ASSERT_FALSE(fs::exists(base / "cut" / "summary.json"));
  ASSERT_EQ(run("train --resume " + (base / "cut").string() + " --no-plots --quiet --stop-after-updates 2"), 3);
  ASSERT_EQ(run("train --resume " + (base / "cut").string() + " --no-plots --quiet"), 0);
  for (const char* t : {"trial_0", "trial_1"}) expect_same_trial_files(base / "full", base / "cut", t);
  const std::string s = slurp(base / "cut" / "summary.json");
  EXPECT_NE(s.find("final_terminal_distance"), std::string::npos);
}

// A kill between a trial's last checkpoint rename and its metrics.csv write leaves metrics.csv
// a row short (issue 10 #15): --resume rebuilds it from the checkpoint's history.
TEST(QuadLearning, ResumeRebuildsMetricsCsvFromTheCheckpoint) {
  const ScratchDir scratch("metrics");
  const fs::path& base = scratch.base;
  const std::string common =
      scratch.config(R"({"experiment": {"trials": 2, "updates": 2, "test_waypoints": 2, "batch_size": 4}})") +
      " --threads 1 --no-plots --quiet --seed 3";
  ASSERT_EQ(run("train " + common + " --out " + (base / "full").string()), 0);
  // Stops after trial 0's last update, which is recorded as finished in its checkpoint.
  ASSERT_EQ(run("train " + common + " --out " + (base / "cut").string() + " --stop-after-updates 2"), 3);
  const fs::path metrics = base / "cut" / "trial_0" / "metrics.csv";
  const std::string complete = slurp(metrics);
  {  // as the kill would have left it: the last row missing
    std::ofstream(metrics, std::ios::trunc) << complete.substr(0, complete.rfind('\n', complete.size() - 2) + 1);
  }
  ASSERT_NE(slurp(metrics), complete);
  ASSERT_EQ(run("train --resume " + (base / "cut").string() + " --no-plots --quiet"), 0);
  for (const char* t : {"trial_0", "trial_1"})
    EXPECT_EQ(metrics_without_timings(base / "full" / t / "metrics.csv"),
              metrics_without_timings(base / "cut" / t / "metrics.csv")) << t;
  EXPECT_EQ(slurp(metrics), complete);  // timings too: they come from the checkpoint
  // Deleted outright, in a finished run: resuming it rebuilds the file and changes nothing else.
  const std::string last = slurp(base / "cut" / "trial_1" / "metrics.csv");
  fs::remove(base / "cut" / "trial_1" / "metrics.csv");
  ASSERT_EQ(run("train --resume " + (base / "cut").string() + " --no-plots --quiet"), 0);
  EXPECT_EQ(slurp(base / "cut" / "trial_1" / "metrics.csv"), last);
}

// The update's reductions have a fixed order (dsyrk over fixed column panels, single-threaded
// OpenBLAS; per-rollout work in per-rollout storage): --threads 1 and --threads 2 give the
// same files bitwise (issue 10 #17; they used to differ in the last bits from the first update).
TEST(QuadLearning, ThreadCountDoesNotChangeResults) {
  const ScratchDir scratch("threads");
  const fs::path& base = scratch.base;
  const std::string common =
      scratch.config(R"({"experiment": {"trials": 1, "updates": 2, "test_waypoints": 4}})") + " --no-plots --quiet --seed 1";
  ASSERT_EQ(run("train " + common + " --threads 1 --out " + (base / "t1").string()), 0);
  ASSERT_EQ(run("train " + common + " --threads 2 --out " + (base / "t2").string()), 0);
  expect_same_trial_files(base / "t1", base / "t2", "trial_0");
}

// Trials run concurrently (the default for the built-in f_R with --threads 2) write the files of
// a run that takes them one after another, bitwise.
TEST(QuadLearning, ConcurrentTrialsWriteTheSequentialRunsFiles) {
  const ScratchDir scratch("concurrent");
  const fs::path& base = scratch.base;
  const std::string common =
      scratch.config(R"({"experiment": {"trials": 3, "updates": 2, "test_waypoints": 4}})") +
      " --threads 2 --no-plots --quiet --seed 11";
  ASSERT_EQ(run("train " + common + " --concurrent-trials 1 --out " + (base / "one").string()), 0);
  ASSERT_EQ(run("train " + common + " --concurrent-trials 2 --out " + (base / "two").string()), 0);
  for (const char* t : {"trial_0", "trial_1", "trial_2"}) expect_same_trial_files(base / "one", base / "two", t);
}

// A trial that fails while another runs (here: a corrupt checkpoint met on --resume) ends the
// run with an error; the other trial stops at a checkpoint, so nothing it computed is lost and
// the run, once repaired, resumes to the uninterrupted run's files.
TEST(QuadLearning, AConcurrentTrialsFailureStopsTheRunAtACheckpoint) {
  const ScratchDir scratch("concurrent_fail");
  const fs::path& base = scratch.base;
  const std::string common =
      scratch.config(R"({"experiment": {"trials": 2, "updates": 3, "test_waypoints": 4}})") +
      " --threads 2 --no-plots --quiet --seed 4";
  ASSERT_EQ(run("train " + common + " --out " + (base / "full").string()), 0);
  ASSERT_EQ(run("train " + common + " --out " + (base / "cut").string() + " --stop-after-updates 1"), 3);
  // --stop-after-updates stops one trial at a time: asking for two at once is bad input.
  EXPECT_EQ(run("train " + common + " --out " + (base / "refused").string() +
                " --stop-after-updates 1 --concurrent-trials 2"), 2);
  EXPECT_FALSE(fs::exists(base / "refused"));
  const fs::path bad = base / "cut" / "trial_1" / "checkpoint.json";
  fs::create_directories(bad.parent_path());
  std::ofstream(bad) << "{not json";
  const std::string resume = "train --resume " + (base / "cut").string() + " --no-plots --quiet";
  const int rc = run(resume + " --concurrent-trials 2");
  EXPECT_NE(rc, 0);
  EXPECT_NE(rc, 3);
  EXPECT_FALSE(fs::exists(base / "cut" / "summary.json"));
  const std::string trial0 = slurp(base / "cut" / "trial_0" / "checkpoint.json");
  EXPECT_NE(trial0.find("\"completed_updates\""), std::string::npos);
  fs::remove(bad);
  ASSERT_EQ(run(resume), 0);
  for (const char* t : {"trial_0", "trial_1"}) expect_same_trial_files(base / "full", base / "cut", t);
}

// The hardware protocol's random effects (noise, start scatter) are drawn from seeds derived
// from the trial seed, the update and the rollout index: an interrupted run resumes bitwise.
TEST(QuadLearning, HardwareProtocolResumesBitwise) {
  const ScratchDir scratch("hw_resume");
  const fs::path& base = scratch.base;
  const std::string common =
      "--config " + std::string(HYGIPO_SOURCE_DIR) + "/configs/paper_hardware.json --threads 2 "
      "--no-plots --quiet --trials 1 --updates 3 --set experiment.test_waypoints=2 "
      "--set experiment.batch_size=4 --set experiment.rollouts_per_waypoint=2 "
      "--set trust_region.realized_check_rollouts=4 "
      "--set 'task.training_waypoints=[[0.3,0.8,1.3],[0.8,0.3,0.8]]'";
  ASSERT_EQ(run("train " + common + " --out " + (base / "full").string()), 0);
  ASSERT_EQ(run("train " + common + " --out " + (base / "cut").string() + " --stop-after-updates 2"), 3);
  ASSERT_EQ(run("train --resume " + (base / "cut").string() + " --no-plots --quiet"), 0);
  expect_same_trial_files(base / "full", base / "cut", "trial_0");
}

}  // namespace
