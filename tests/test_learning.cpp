// End to end on the quadcopter benchmark: a short seeded run lowers the test terminal distance;
// an interrupted and resumed CLI run equals an uninterrupted one bitwise.
#include <gtest/gtest.h>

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

TEST(QuadLearning, ResumeEqualsUninterruptedRun) {
  const ScratchDir scratch("resume");
  const fs::path& base = scratch.base;
  // A small run that still exercises every piece of learner state (θ, previous θ, radius, RNG).
  const std::string common = scratch.config(R"({"experiment": {"trials": 2, "updates": 3, "test_waypoints": 4}})") +
                             " --threads 2 --no-plots --quiet --seed 5";
  ASSERT_EQ(run("train " + common + " --out " + (base / "full").string()), 0);
  ASSERT_EQ(run("train " + common + " --out " + (base / "cut").string() + " --stop-after-updates 2"), 3);
  ASSERT_FALSE(fs::exists(base / "cut" / "summary.json"));
  ASSERT_EQ(run("train --resume " + (base / "cut").string() + " --no-plots --quiet --stop-after-updates 2"), 3);
  ASSERT_EQ(run("train --resume " + (base / "cut").string() + " --no-plots --quiet"), 0);
  for (const char* t : {"trial_0", "trial_1"}) {
    EXPECT_EQ(slurp(base / "full" / t / "final_policy.json"), slurp(base / "cut" / t / "final_policy.json"));
    EXPECT_EQ(metrics_without_timings(base / "full" / t / "metrics.csv"),
              metrics_without_timings(base / "cut" / t / "metrics.csv"));
    EXPECT_EQ(slurp(base / "full" / t / "test_trajectories.csv"),
              slurp(base / "cut" / t / "test_trajectories.csv"));
  }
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
  EXPECT_EQ(slurp(base / "t1/trial_0/final_policy.json"), slurp(base / "t2/trial_0/final_policy.json"));
  EXPECT_EQ(metrics_without_timings(base / "t1/trial_0/metrics.csv"),
            metrics_without_timings(base / "t2/trial_0/metrics.csv"));
  EXPECT_EQ(slurp(base / "t1/trial_0/test_trajectories.csv"), slurp(base / "t2/trial_0/test_trajectories.csv"));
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
      "--set 'task.training_waypoints=[[0.3,0.8,1.3],[0.8,0.3,0.8]]'";
  ASSERT_EQ(run("train " + common + " --out " + (base / "full").string()), 0);
  ASSERT_EQ(run("train " + common + " --out " + (base / "cut").string() + " --stop-after-updates 2"), 3);
  ASSERT_EQ(run("train --resume " + (base / "cut").string() + " --no-plots --quiet"), 0);
  EXPECT_EQ(slurp(base / "full/trial_0/final_policy.json"), slurp(base / "cut/trial_0/final_policy.json"));
  EXPECT_EQ(metrics_without_timings(base / "full/trial_0/metrics.csv"),
            metrics_without_timings(base / "cut/trial_0/metrics.csv"));
  EXPECT_EQ(slurp(base / "full/trial_0/test_trajectories.csv"),
            slurp(base / "cut/trial_0/test_trajectories.csv"));
}

}  // namespace
