// The external real-system protocol: training through `hygipo serve` equals training
// in-process; a process that crashes, hangs, answers garbage, the wrong id or an error costs
// only the affected rollouts (logged, not used), the run completes and its checkpoint resumes;
// a process that fails after every allowed restart stops the run (exit 1); start-up timeout,
// working directory, shutdown, several processes and the model-assumption checks of serve.
#include <gtest/gtest.h>
#include <signal.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "hygipo/external_system.hpp"
#include "hygipo/mlp_policy.hpp"

#include <set>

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
  TrainResult train(const std::string& out, const std::string& command_json, const std::string& extra = "",
                    int trials = 1) {
    std::string cmd = bin + " train --config " + config + " --out " + (dir / out).string() +
                      " --trials " + std::to_string(trials) +
                      " --updates 2 --set experiment.test_waypoints=4 --quiet --no-plots"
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
  std::string faulty_json(const std::string& mode, const std::string& ids,
                          const std::string& options = "") const {
    return "[\"/usr/bin/python3\",\"" + std::string(HYGIPO_SOURCE_DIR) + "/tests/fault_server.py\",\"" +
           mode + "\",\"" + ids + "\"," + options + "\"--\",\"" + bin + "\",\"serve\",\"--config\",\"" +
           config + "\"]";
  }
  /// faulty_json with --log FILE: the fault server's events (requests with seed and pid, shutdown).
  std::string logged_json(const std::string& mode, const fs::path& log) const {
    return faulty_json(mode, "", "\"--log\",\"" + log.string() + "\",");
  }
  static std::vector<nlohmann::json> events(const fs::path& log) {
    std::vector<nlohmann::json> out;
    std::ifstream in(log);
    for (std::string line; std::getline(in, line);) out.push_back(nlohmann::json::parse(line));
    return out;
  }
  static std::string metrics_without_timing(const fs::path& csv) {
    std::istringstream lines(slurp(csv));
    std::vector<std::vector<std::string>> rows;
    for (std::string line; std::getline(lines, line);) {
      std::vector<std::string> cells;
      std::stringstream ls(line);
      for (std::string c; std::getline(ls, c, ',');) cells.push_back(c);
      rows.push_back(cells);
    }
    std::string out;
    for (const auto& row : rows) {
      for (size_t i = 0; i < row.size(); ++i)
        if (rows[0][i].find("seconds") == std::string::npos) out += row[i] + ",";
      out += "\n";
    }
    return out;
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
  const TrainResult r = train("f", faulty_json(mode, "6,10"),
                              "--set real.timeout_seconds=5 --set real.shutdown_seconds=1");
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
  // An undelivered batch rollout is not a sample: 4 requested, 3 delivered.
  EXPECT_EQ(value("samples"), "3") << row1;
  // Request 10 is a test rollout of update 1's evaluation: undelivered, not diverged.
  EXPECT_EQ(value("test_undelivered"), "1") << row1;
  EXPECT_EQ(value("test_diverged"), "0") << row1;
  EXPECT_TRUE(fs::exists(dir / "f/trial_0/final_policy.json"));
  EXPECT_TRUE(fs::exists(dir / "f/summary.json"));
}

INSTANTIATE_TEST_SUITE_P(Modes, FaultyProcess,
                         ::testing::Values("crash", "hang", "garbage", "wrong_id", "error"));

// A process that answers every request with an error keeps running (it speaks the protocol):
// the updates find no usable batch and the trial stops after max_consecutive_failures with a
// valid checkpoint. Its final evaluation has no usable test rollout: the run must not report
// "nan ± nan" as a result, it exits 4 naming why.
TEST_F(ExternalTest, PersistentFailureStopsCleanlyAndResumes) {
  const TrainResult r = train("s", faulty_json("always_error", ""),
                      "--set experiment.max_consecutive_failures=2");
  EXPECT_EQ(r.rc, 4) << r.err;
  EXPECT_NE(r.err.find("stopped after 2 consecutive"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("no usable test rollout: 0 diverged, 4 not delivered"), std::string::npos) << r.err;
  EXPECT_EQ(r.err.find("nan ±"), std::string::npos) << r.err;
  EXPECT_TRUE(fs::exists(dir / "s/trial_0/checkpoint.json"));
  const nlohmann::json summary = nlohmann::json::parse(slurp(dir / "s/summary.json"));
  ASSERT_EQ(summary["no_result"].size(), 1u) << summary.dump();
  const int rc = std::system((bin + " train --resume " + (dir / "s").string() +
                              " --quiet --no-plots 2> " + (dir / "resume.err").string())
                                 .c_str());
  EXPECT_EQ(WEXITSTATUS(rc), 4) << slurp(dir / "resume.err");
}

// A process that crashes on every request is restarted real.max_restarts times, then the run
// stops with exit 1 and the resume command (the last checkpoint stays valid).
TEST_F(ExternalTest, ProcessFailingAfterEveryRestartStopsTheRun) {
  const TrainResult r = train("c", faulty_json("always_crash", ""), "--set real.max_restarts=2");
  EXPECT_EQ(r.rc, 1) << r.err;
  EXPECT_NE(r.err.find("3 failures in a row"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("real.max_restarts = 2"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("process exited with code 3"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("hygipo train --resume"), std::string::npos) << r.err;
  EXPECT_EQ(r.err.find("internal error"), std::string::npos) << r.err;
}

// A library that prints at import ("Failed to import warp") puts a non-JSON line before every
// reply: the log quotes the line, says to keep stdout for the protocol, and the run stops after
// real.max_restarts restarts instead of finishing with "nan ± nan" and exit 0.
TEST_F(ExternalTest, NonJsonOutputIsQuotedAndStopsTheRun) {
  const TrainResult r = train("g", faulty_json("banner", ""));
  EXPECT_EQ(r.rc, 1) << r.err;
  EXPECT_NE(r.err.find("reply is not a JSON object: \"Failed to import warp"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("stdout must carry protocol lines only"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("4 failures in a row"), std::string::npos) << r.err;  // default 3 restarts
  EXPECT_EQ(r.err.find("nan ±"), std::string::npos) << r.err;
}

// Request seeds are unsigned 64-bit integers, about half of them ≥ 2^63; a Python process reads
// them exactly (json.loads) and serve flies them (same result as in-process, first test above).
// After the run the process gets the shutdown request and exits by itself.
TEST_F(ExternalTest, SeedsAreUnsigned64BitAndTheProcessIsShutDown) {
  const fs::path log = dir / "events.jsonl";
  const TrainResult r = train("u", logged_json("none", log));
  ASSERT_EQ(r.rc, 0) << r.err;
  const std::vector<nlohmann::json> ev = events(log);
  int requests = 0, high = 0;
  for (const auto& e : ev) {
    if (e["event"] != "request") continue;
    ++requests;
    ASSERT_TRUE(e["seed"].is_number_unsigned()) << e.dump();
    if (e["seed"].get<std::uint64_t>() >= (std::uint64_t(1) << 63)) ++high;
  }
  EXPECT_EQ(requests, 20);
  EXPECT_GT(high, 0);
  EXPECT_LT(high, requests);
  ASSERT_GE(ev.size(), 2u);
  EXPECT_EQ(ev[ev.size() - 2]["event"], "shutdown");
  EXPECT_EQ(ev.back()["event"], "exit");
}

// real.processes = 2 with --threads 2: two processes serve the rollouts in parallel, and the run
// is identical to one process (each result depends on its request's seed only).
TEST_F(ExternalTest, SeveralProcessesGiveTheSameRunAsOne) {
  const fs::path log = dir / "events.jsonl";
  ASSERT_EQ(train("one", serve_json()).rc, 0);
  const TrainResult r = train("two", logged_json("none", log), "--set real.processes=2");
  ASSERT_EQ(r.rc, 0) << r.err;
  std::set<long long> pids;
  for (const auto& e : events(log))
    if (e["event"] == "request") pids.insert(e["pid"].get<long long>());
  EXPECT_EQ(pids.size(), 2u);
  EXPECT_EQ(slurp(dir / "one/trial_0/final_policy.json"), slurp(dir / "two/trial_0/final_policy.json"));
  EXPECT_EQ(slurp(dir / "one/trial_0/test_trajectories.csv"), slurp(dir / "two/trial_0/test_trajectories.csv"));
  EXPECT_EQ(metrics_without_timing(dir / "one/trial_0/metrics.csv"),
            metrics_without_timing(dir / "two/trial_0/metrics.csv"));
}

// The learner sends the controller its model f_A assumes and its command period; serve flies
// only with the same (another controller would make every learner gradient wrong).
TEST_F(ExternalTest, ServedSystemWithAnotherControllerRefusesToFly) {
  const fs::path served = dir / "served_kv.json";
  std::ofstream(served) << R"({"controller": {"kv": [1.0, 1.0, 1.0]}})";
  std::string command = "[\"" + bin + "\",\"serve\",\"--config\",\"" + served.string() + "\"]";
  TrainResult r = train("k", command, "--set experiment.max_consecutive_failures=1");
  EXPECT_NE(r.err.find("the learner's controller.kv"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("differs from this system's [1.0,1.0,1.0]"), std::string::npos) << r.err;
  std::ofstream(served, std::ios::trunc) << R"({"simulation": {"command_substeps": 2}})";
  r = train("p", command, "--set experiment.max_consecutive_failures=1");
  EXPECT_NE(r.err.find("command period"), std::string::npos) << r.err;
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

// One process flies one rollout at a time, so two trials cannot share it: asking for them is
// bad input that names the flag and writes nothing; with two processes the same request runs.
TEST_F(ExternalTest, ConcurrentTrialsNeedARealSystemThatFliesConcurrently) {
  const TrainResult refused = train("refused", serve_json(), "--concurrent-trials 2", 2);
  EXPECT_EQ(refused.rc, 2) << refused.err;
  EXPECT_NE(refused.err.find("--concurrent-trials 2"), std::string::npos) << refused.err;
  EXPECT_NE(refused.err.find("one rollout at a time"), std::string::npos) << refused.err;
  EXPECT_FALSE(fs::exists(dir / "refused"));
  const TrainResult two = train("two", serve_json(), "--concurrent-trials 2 --set real.processes=2", 2);
  EXPECT_EQ(two.rc, 0) << two.err;
  EXPECT_TRUE(fs::exists(dir / "two" / "trial_1" / "metrics.csv"));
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

namespace {
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

/// tests/fault_server.py without a server: it answers every request with zeros.
std::vector<std::string> fake(std::vector<std::string> args) {
  args.insert(args.begin(), {"/usr/bin/python3", std::string(HYGIPO_SOURCE_DIR) + "/tests/fault_server.py"});
  return args;
}
hygipo::Trajectory fly(const hygipo::ExternalSystem& real) {
  const auto policy = std::make_shared<hygipo::MlpPolicy>(std::vector<int>{21, 4, 3}, 18, 18,
                                                          std::vector<int>{0, 1, 2});
  hygipo::Rng rng(1, 0);
  return real.rollout(*policy, policy->initial_parameters(rng), hygipo::Vector::Zero(18),
                      hygipo::Vector::Zero(18), 5);
}
nlohmann::json empty_policy(const hygipo::Vector&) { return nlohmann::json::object(); }

struct TempDir {
  fs::path path = fs::temp_directory_path() / ("hygipo_proc_" + std::to_string(::getpid()));
  TempDir() { fs::create_directories(path); }
  ~TempDir() { fs::remove_all(path); }
};

// The first reply after a start may take timeout_seconds + startup_timeout_seconds.
TEST(ExternalProcess, StartUpTimeoutCoversASlowStart) {
  hygipo::ExternalProcessOptions o;
  o.startup_timeout_seconds = 10;
  const hygipo::ExternalSystem patient(fake({"slow_start", "", "--delay", "1.5"}), 0.5, empty_policy, 18, 3,
                                       nlohmann::json::object(), o);
  EXPECT_EQ(fly(patient).failure, "");
  o.startup_timeout_seconds = 0;
  o.max_restarts = 5;
  const hygipo::ExternalSystem impatient(fake({"slow_start", "", "--delay", "1.5"}), 0.5, empty_policy, 18,
                                         3, nlohmann::json::object(), o);
  const std::string why = fly(impatient).failure;
  EXPECT_NE(why.find("no reply within the timeout"), std::string::npos) << why;
  EXPECT_NE(why.find("real.startup_timeout_seconds"), std::string::npos) << why;
}

TEST(ExternalProcess, StartsInTheWorkingDirectory) {
  TempDir tmp;
  hygipo::ExternalProcessOptions o;
  o.working_directory = tmp.path.string();
  {
    const hygipo::ExternalSystem real(fake({"none", "", "--log", "events.jsonl"}), 5, empty_policy, 18, 3,
                                      nlohmann::json::object(), o);
    EXPECT_EQ(fly(real).failure, "");
  }
  std::ifstream in(tmp.path / "events.jsonl");  // relative --log: written in the working directory
  std::string first;
  ASSERT_TRUE(std::getline(in, first));
  EXPECT_EQ(fs::path(nlohmann::json::parse(first)["cwd"].get<std::string>()), fs::canonical(tmp.path));
  o.working_directory = (tmp.path / "missing").string();
  EXPECT_THROW(hygipo::ExternalSystem(fake({"none", ""}), 5, empty_policy, 18, 3, nlohmann::json::object(), o),
               hygipo::InputError);
}

// A process that ignores the shutdown request, EOF and SIGTERM is killed after
// 2 × shutdown_seconds; one that honours the request exits by itself (logged "exit").
TEST(ExternalProcess, ShutdownIsBoundedEvenForAProcessThatIgnoresIt) {
  TempDir tmp;
  const fs::path log = tmp.path / "events.jsonl";
  hygipo::ExternalProcessOptions o;
  o.shutdown_seconds = 0.5;
  long long pid = 0;
  Clock::time_point t0;
  {
    const hygipo::ExternalSystem real(fake({"ignore_shutdown", "", "--log", log.string()}), 5, empty_policy,
                                      18, 3, nlohmann::json::object(), o);
    EXPECT_EQ(fly(real).failure, "");
    std::ifstream in(log);
    std::string first;
    ASSERT_TRUE(std::getline(in, first));
    pid = nlohmann::json::parse(first)["pid"].get<long long>();
    t0 = Clock::now();
  }
  const double took = std::chrono::duration<double>(Clock::now() - t0).count();
  EXPECT_GE(took, 2 * o.shutdown_seconds - 0.05);
  EXPECT_LT(took, 2 * o.shutdown_seconds + 1.5);
  EXPECT_NE(::kill(static_cast<pid_t>(pid), 0), 0);  // gone (and reaped)
  EXPECT_NE(slurp(log).find("\"shutdown\""), std::string::npos);
  fs::remove(log);
  {
    const hygipo::ExternalSystem real(fake({"none", "", "--log", log.string()}), 5, empty_policy, 18, 3,
                                      nlohmann::json::object(), o);
    EXPECT_EQ(fly(real).failure, "");
  }
  const std::string events = slurp(log);
  EXPECT_NE(events.find("\"shutdown\""), std::string::npos) << events;
  EXPECT_NE(events.find("\"exit\""), std::string::npos) << events;
}

// A long non-JSON line is quoted, cut to a readable length with its size.
TEST(ExternalProcess, LongNonJsonLineIsQuotedAndCut) {
  const std::string noise(5000, 'x');
  hygipo::ExternalProcessOptions o;
  o.shutdown_seconds = 0.2;
  const hygipo::ExternalSystem real({"sh", "-c", "read line; echo " + noise + "; sleep 5"}, 5, empty_policy,
                                    18, 3, nlohmann::json::object(), o);
  const std::string why = fly(real).failure;
  EXPECT_NE(why.find("reply is not a JSON object: \"xxxx"), std::string::npos) << why;
  EXPECT_NE(why.find("(5000 bytes)"), std::string::npos) << why;
  EXPECT_LT(why.size(), 600u) << why;
}
}  // namespace
