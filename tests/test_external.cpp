// The external real-system protocol: training through `hygipo serve` equals training
// in-process; a process that crashes, hangs, answers garbage, the wrong id or an error costs
// only the affected rollouts (logged, not used), the run completes and its checkpoint resumes.
#include <gtest/gtest.h>
#include <signal.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "hygipo/external_system.hpp"
#include "hygipo/mlp_policy.hpp"

namespace {
namespace fs = std::filesystem;

std::string slurp(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

struct TrainResult {
  int rc;
  std::string err;
};

class ExternalTest : public ::testing::Test {
 protected:
  fs::path dir = fs::temp_directory_path() / ("hygipo_ext_" + std::to_string(::getpid()));
  const std::string bin = HYGIPO_BINARY;
  const std::string config = std::string(HYGIPO_SOURCE_DIR) + "/configs/paper_sim.json";
  void SetUp() override { fs::create_directories(dir); }
  void TearDown() override { fs::remove_all(dir); }

  /// hygipo train, small protocol (1 trial, 2 updates, 4 test waypoints = requests 1–4, 9–12,
  /// 17–20; batch rollouts = 5–8, 13–16), optionally through a (faulty) external process.
  TrainResult train(const std::string& out, const std::string& command_json, const std::string& extra = "") {
    std::string cmd = bin + " train --config " + config + " --out " + (dir / out).string() +
                      " --trials 1 --updates 2 --set experiment.test_waypoints=4 --quiet --no-plots"
                      " --threads 2 " + extra;
    if (!command_json.empty())
      cmd += " --set real.system='\"external\"' --set 'real.command=" + command_json + "'";
    const fs::path errf = dir / (out + ".err");
    const int rc = std::system((cmd + " 2> " + errf.string()).c_str());
    return {WEXITSTATUS(rc), slurp(errf)};
  }
  std::string serve_json() const {
    return "[\"" + bin + "\",\"serve\",\"--config\",\"" + config + "\"]";
  }
  std::string faulty_json(const std::string& mode, const std::string& ids) const {
    return "[\"/usr/bin/python3\",\"" + std::string(HYGIPO_SOURCE_DIR) + "/tests/fault_server.py\",\"" +
           mode + "\",\"" + ids + "\",\"--\",\"" + bin + "\",\"serve\",\"--config\",\"" + config + "\"]";
  }
};

TEST_F(ExternalTest, TrainingThroughServeEqualsInProcess) {
  ASSERT_EQ(train("a", "").rc, 0);
  ASSERT_EQ(train("b", serve_json()).rc, 0);
  EXPECT_EQ(slurp(dir / "a/trial_0/final_policy.json"), slurp(dir / "b/trial_0/final_policy.json"));
  EXPECT_EQ(slurp(dir / "a/trial_0/test_trajectories.csv"),
            slurp(dir / "b/trial_0/test_trajectories.csv"));
}

class FaultyProcess : public ExternalTest, public ::testing::WithParamInterface<std::string> {};

TEST_P(FaultyProcess, CostsOnlyTheAffectedRolloutsAndTheRunCompletes) {
  const std::string mode = GetParam();
  const TrainResult r = train("f", faulty_json(mode, "6,10"), "--set real.timeout_seconds=5");
  EXPECT_EQ(r.rc, 0) << r.err;
  EXPECT_NE(r.err.find("not used"), std::string::npos) << r.err;
  const std::string metrics = slurp(dir / "f/trial_0/metrics.csv");
  std::istringstream lines(metrics);
  std::string header, row0, row1;
  std::getline(lines, header);
  std::getline(lines, row0);
  std::getline(lines, row1);
  EXPECT_NE(header.find("batch_failed"), std::string::npos);
  // Update 1 (request 6) lost one rollout: counted in batch_failed, its reason recorded.
  auto cells = [](const std::string& line) {
    std::vector<std::string> out;
    std::stringstream ls(line);
    std::string c;
    while (std::getline(ls, c, ',')) out.push_back(c);
    if (!line.empty() && line.back() == ',') out.push_back("");
    return out;
  };
  const std::vector<std::string> names = cells(header), values = cells(row1);
  ASSERT_EQ(names.size(), values.size()) << row1;
  auto value = [&](const std::string& name) {
    for (size_t i = 0; i < names.size(); ++i)
      if (names[i] == name) return values[i];
    return std::string("(no column ") + name + ")";
  };
  EXPECT_EQ(value("batch_failed"), "1") << row1;
  EXPECT_FALSE(value("delivery_failure").empty()) << row1;
  EXPECT_TRUE(fs::exists(dir / "f/trial_0/final_policy.json"));
  EXPECT_TRUE(fs::exists(dir / "f/summary.json"));
}

INSTANTIATE_TEST_SUITE_P(Modes, FaultyProcess,
                         ::testing::Values("crash", "hang", "garbage", "wrong_id", "error"));

TEST_F(ExternalTest, PersistentFailureStopsCleanlyAndResumes) {
  const TrainResult r = train("s", faulty_json("always_crash", ""),
                      "--set experiment.max_consecutive_failures=2");
  EXPECT_EQ(r.rc, 0) << r.err;
  EXPECT_NE(r.err.find("stopped after 2 consecutive"), std::string::npos) << r.err;
  EXPECT_TRUE(fs::exists(dir / "s/trial_0/checkpoint.json"));
  const int rc = std::system((bin + " train --resume " + (dir / "s").string() +
                              " --quiet --no-plots 2> " + (dir / "resume.err").string())
                                 .c_str());
  EXPECT_EQ(WEXITSTATUS(rc), 0) << slurp(dir / "resume.err");
}

// The served system clamps commands at its config's controller.command_limit; the learner's
// model f_A at the learner's. With different limits every command between them would enter the
// learner with a wrong ∂f/∂u (issue 10 #18): the request carries the learner's limit and
// `serve` refuses to fly; the trial stops with the reason in the log.
TEST_F(ExternalTest, ServedSystemThatClampsElsewhereRefusesToFly) {
  const fs::path served = dir / "served_limit_1.json";
  std::ofstream(served) << R"({"controller": {"command_limit": 1.0}})";
  const std::string command = "[\"" + bin + "\",\"serve\",\"--config\",\"" + served.string() + "\"]";
  const TrainResult r = train("l", command, "--set experiment.max_consecutive_failures=1");
  EXPECT_NE(r.err.find("controller.command_limit 2.0 differs from this system's 1.0"),
            std::string::npos) << r.err;
  EXPECT_NE(r.err.find("stopped after 1 consecutive"), std::string::npos) << r.err;
  // The same limit on both sides flies.
  std::ofstream(served, std::ios::trunc) << R"({"controller": {"command_limit": 2.0}})";
  const TrainResult ok = train("l2", command);
  EXPECT_EQ(ok.rc, 0) << ok.err;
  EXPECT_EQ(ok.err.find("not used"), std::string::npos) << ok.err;
}

TEST_F(ExternalTest, MissingCommandIsAConfigError) {
  const TrainResult r = train("m", "", "--set real.system='\"external\"'");
  EXPECT_EQ(r.rc, 2);
  EXPECT_NE(r.err.find("real.command"), std::string::npos) << r.err;
}

}  // namespace

namespace {
// A child that dies before reading its request: the write hits a closed pipe. The learner gets
// a failed rollout (not a SIGPIPE death), and the process's SIGPIPE disposition is untouched —
// the library changes no process-wide signal state.
TEST(ExternalProcess, DeadChildIsAFailedRolloutAndSignalsStayUntouched) {
  const auto policy = std::make_shared<hygipo::MlpPolicy>(std::vector<int>{21, 4, 3}, 18, 18,
                                                          std::vector<int>{0, 1, 2});
  hygipo::ExternalSystem real({"sh", "-c", "exec 0<&-; sleep 0.2"}, 5.0,
                              [](const hygipo::Vector&) { return nlohmann::json::object(); }, 18, 3);
  hygipo::Rng rng(1, 0);
  const hygipo::Vector theta = policy->initial_parameters(rng);
  const hygipo::Trajectory tr =
      real.rollout(*policy, theta, hygipo::Vector::Zero(18), hygipo::Vector::Zero(18), 5);
  EXPECT_FALSE(tr.failure.empty());
  struct sigaction current {};
  ASSERT_EQ(sigaction(SIGPIPE, nullptr, &current), 0);
  EXPECT_EQ(current.sa_handler, SIG_DFL);
}
}  // namespace
