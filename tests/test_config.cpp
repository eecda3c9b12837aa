// Bad input at the tool's boundary: config keys, types, ranges, relations, missing files, and
// the CLI's exit code 2 with nothing already written lost.
#include <gtest/gtest.h>

#include <fstream>
#include <functional>
#include <sstream>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "hygipo/policy_file.hpp"
#include "hygipo/io.hpp"
#include "hygipo/quadcopter/benchmark.hpp"

namespace {
using namespace hygipo;
namespace fs = std::filesystem;

std::string config_error(const std::string& text) {
  try {
    quad::config_from_json(nlohmann::json::parse(text), "test.json");
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

TEST(Config, PaperConfigHoldsTheSpecDefaults) {
  const auto loaded = quad::load_config(std::string(HYGIPO_SOURCE_DIR) + "/configs/paper_sim.json");
  // The spec's numbers, and one setting the spec does not pin: the float32 cost Hessian
  // (docs/algorithm.md, "Hessian precision"), which the shipped paper configs use for speed.
  quad::BenchmarkConfig expected;
  expected.learner.hessian_precision = "single";
  EXPECT_EQ(quad::config_to_json(loaded), quad::config_to_json(expected));
  EXPECT_EQ(loaded.trial.updates, 25);
  EXPECT_EQ(loaded.trial.batch_size, 4);
  EXPECT_EQ(loaded.trial.test_references, 50);
  EXPECT_EQ(loaded.trials, 5);
  EXPECT_DOUBLE_EQ(loaded.real_mass_scale, 1.2);
  EXPECT_DOUBLE_EQ(loaded.real_inertia_scale, 0.8);
  EXPECT_EQ(loaded.task.horizon, 400);
}

TEST(Config, UnknownKeyIsNamed) {
  const std::string e = config_error(R"({"trust_region": {"initial_radiuss": 0.1}})");
  EXPECT_NE(e.find("trust_region.initial_radiuss"), std::string::npos) << e;
  EXPECT_NE(e.find("unknown key"), std::string::npos) << e;
  EXPECT_NE(config_error(R"({"trust_regio": {}})").find("'trust_regio'"), std::string::npos);
}

TEST(Config, WrongTypeRangeAndRelationsAreNamed) {
  std::string e = config_error(R"({"experiment": {"trials": "five"}})");
  EXPECT_NE(e.find("experiment.trials"), std::string::npos) << e;
  EXPECT_NE(e.find("must be an integer"), std::string::npos) << e;
  e = config_error(R"({"trust_region": {"shrink_factor": 2}})");
  EXPECT_NE(e.find("trust_region.shrink_factor"), std::string::npos) << e;
  EXPECT_NE(e.find("is outside (0, 1)"), std::string::npos) << e;
  // The reader and validate() share the table: shrink_factor = 1 and gravity = 0 are refused
  // by both (they used to disagree).
  e = config_error(R"({"trust_region": {"shrink_factor": 1}})");
  EXPECT_NE(e.find("trust_region.shrink_factor"), std::string::npos) << e;
  e = config_error(R"({"simulation": {"gravity": 0}})");
  EXPECT_NE(e.find("simulation.gravity"), std::string::npos) << e;
  e = config_error(R"({"trust_region": {"initial_radius": 0.5, "max_radius": 0.1}})");
  EXPECT_NE(e.find("trust_region.max_radius': must be >= initial_radius"), std::string::npos) << e;
  e = config_error(R"({"experiment": {"batch_size": 3, "rollouts_per_waypoint": 2},
                       "task": {"training_waypoints": [[0.5, 0.5, 0.5]]}})");
  EXPECT_NE(e.find("experiment.batch_size"), std::string::npos) << e;
  e = config_error(R"({"task": {"running_position_weight": 0, "terminal_position_weight": 0}})");
  EXPECT_NE(e.find("task.terminal_position_weight"), std::string::npos) << e;
  e = config_error(R"({"nominal": {"inertia": [1, 2]}})");
  EXPECT_NE(e.find("nominal.inertia"), std::string::npos) << e;
  e = config_error(R"([1, 2])");
  EXPECT_NE(e.find("top level"), std::string::npos) << e;
  e = config_error(R"({"task": {"max_velocity": "inf"}})");
  EXPECT_EQ(e, "");
}

// Every config key reads back what was written, for values that differ from the defaults and
// from each other (so two swapped keys cannot pass), and the docs table matches the code.
TEST(Config, RoundTripWithDistinctValuesAndDocsTable) {
  quad::BenchmarkConfig c;
  nlohmann::json j = quad::config_to_json(c);
  double next = 0.37;
  std::function<void(nlohmann::json&)> bump = [&](nlohmann::json& node) {
    for (auto it = node.begin(); it != node.end(); ++it) {
      if (it->is_object()) bump(*it);
      else if (it->is_number_float()) *it = it->get<double>() * (1.0 + (next += 0.001));
    }
  };
  bump(j);
  // Keep the relations valid: nudge only floats by < 15 %, which every range admits except
  // the open-interval ratios; restore those that must stay below 1.
  j["trust_region"]["shrink_factor"] = 0.41;
  j["hardware"]["velocity_filter"] = 0.43;
  j["qp"]["box_pass_fraction"] = 0.07;
  j["trust_region"]["max_radius"] = 0.09;
  j["trust_region"]["min_radius"] = 0.00013;
  j["simulation"]["dt"] = 0.005;  // keeps hardware.command_period = dt · substeps valid
  const quad::BenchmarkConfig r = quad::config_from_json(j, "roundtrip");
  EXPECT_EQ(quad::config_to_json(r), j);
  const std::string doc = [] {
    std::ifstream in(std::string(HYGIPO_SOURCE_DIR) + "/docs/formats.md");
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  }();
  const std::string begin = "<!-- config-fields:begin -->\n", end = "<!-- config-fields:end -->";
  const auto b = doc.find(begin), e = doc.find(end);
  ASSERT_NE(b, std::string::npos);
  ASSERT_NE(e, std::string::npos);
  EXPECT_EQ(doc.substr(b + begin.size(), e - b - begin.size()), quad::config_markdown())
      << "docs/formats.md is out of date; replace its config-fields block with:\n"
      << quad::config_markdown();
}

TEST(Config, SetOverridesApplyAndAreChecked) {
  nlohmann::json j = nlohmann::json::parse(R"({"experiment": {"trials": 5}})");
  quad::apply_overrides(j, {"trust_region.model_check=false", "experiment.trials=2",
                            "learner.step_regularization=0.1"});
  const auto c = quad::config_from_json(j, "test");
  EXPECT_FALSE(c.learner.trust_region.model_check);
  EXPECT_EQ(c.trials, 2);
  EXPECT_DOUBLE_EQ(c.learner.step_regularization, 0.1);
  try {
    quad::apply_overrides(j, {"trust_region.model_check"});
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("KEY=VALUE"), std::string::npos) << e.what();
  }
  quad::apply_overrides(j, {"trust_region.model_chek=false"});
  try {
    quad::config_from_json(j, "test");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("trust_region.model_chek"), std::string::npos) << e.what();
  }
}

TEST(Config, MissingAndMalformedFiles) {
  try {
    quad::load_config("/nonexistent/cfg.json");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("file not found"), std::string::npos);
  }
}

struct Cli {
  int rc;
  std::string err;
};
Cli run(const std::string& args) {
  const std::string errf = (fs::temp_directory_path() / ("hygipo_cli_err_" + std::to_string(::getpid()))).string();
  const std::string cmd = std::string(HYGIPO_BINARY) + " " + args + " > /dev/null 2> " + errf;
  const int rc = std::system(cmd.c_str());
  std::ifstream in(errf);
  std::stringstream ss;
  ss << in.rdbuf();
  fs::remove(errf);
  return {WEXITSTATUS(rc), ss.str()};
}

class CliTest : public ::testing::Test {
 protected:
  fs::path dir = fs::temp_directory_path() / ("hygipo_cli_" + std::to_string(::getpid()));
  void SetUp() override { fs::create_directories(dir); }
  void TearDown() override { fs::remove_all(dir); }
};

TEST_F(CliTest, BadInputExitsWithCode2AndOneLine) {
  Cli c = run("train --config " + (dir / "missing.json").string() + " --out " + (dir / "o").string());
  EXPECT_EQ(c.rc, 2);
  EXPECT_NE(c.err.find("missing.json: file not found"), std::string::npos) << c.err;
  EXPECT_EQ(std::count(c.err.begin(), c.err.end(), '\n'), 1) << c.err;
  EXPECT_FALSE(fs::exists(dir / "o"));

  std::ofstream(dir / "bad.json") << R"({"experiment": {"trails": 3}})";
  c = run("train --config " + (dir / "bad.json").string() + " --out " + (dir / "o").string());
  EXPECT_EQ(c.rc, 2);
  EXPECT_NE(c.err.find("experiment.trails"), std::string::npos) << c.err;

  c = run("train --config " + std::string(HYGIPO_SOURCE_DIR) + "/configs/paper_sim.json --out " +
          (dir / "o").string() + " --set qp.max_iterations=-3");
  EXPECT_EQ(c.rc, 2);
  EXPECT_NE(c.err.find("qp.max_iterations"), std::string::npos) << c.err;
  EXPECT_FALSE(fs::exists(dir / "o"));

  c = run("train --config x.json --out y --threads zero");
  EXPECT_EQ(c.rc, 2);
  c = run("rollout --policy " + (dir / "bad.json").string() + " --waypoint 0.5,0.5,0.5 --out " +
          (dir / "r.csv").string());
  EXPECT_EQ(c.rc, 2);
  EXPECT_NE(c.err.find("policy file"), std::string::npos) << c.err;
  EXPECT_FALSE(fs::exists(dir / "r.csv"));
}

TEST_F(CliTest, ExistingOutputIsNeverOverwritten) {
  fs::create_directories(dir / "run");
  std::ofstream(dir / "run" / "keep.txt") << "precious";
  const Cli c = run("train --config " + std::string(HYGIPO_SOURCE_DIR) +
                    "/configs/paper_sim.json --out " + (dir / "run").string());
  EXPECT_EQ(c.rc, 2);
  EXPECT_NE(c.err.find("--resume"), std::string::npos) << c.err;
  std::ifstream in(dir / "run" / "keep.txt");
  std::string s;
  in >> s;
  EXPECT_EQ(s, "precious");
  EXPECT_EQ(fs::directory_iterator(dir / "run")->path().filename(), "keep.txt");
}

TEST_F(CliTest, RolloutWritesHeaderAnd401Rows) {
  const quad::Benchmark b = quad::make_benchmark(quad::BenchmarkConfig{});
  Rng rng(0, 0);
  const Vector theta = b.policy->initial_parameters(rng);
  write_policy_file((dir / "p.json").string(), *b.policy, theta);
  const std::string out = (dir / "r.csv").string();
  ASSERT_EQ(run("rollout --policy " + (dir / "p.json").string() +
                " --waypoint 0.5,0.2,0.8 --system nominal --out " + out).rc, 0);
  std::ifstream in(out);
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line.rfind("t,px,py,pz,r00", 0), 0u) << line;
  EXPECT_EQ(std::count(line.begin(), line.end(), ','), 21);
  int rows = 0;
  std::string last;
  while (std::getline(in, line)) ++rows, last = line;
  EXPECT_EQ(rows, 401);
  EXPECT_EQ(last.rfind("2,", 0), 0u) << last;  // t = N·dt = 2 s
  // The rollout equals the library's f_A rollout.
  const Trajectory tr = ModelRealSystem(b.nominal).rollout(
      *b.policy, theta, b.task.initial_state, quad::waypoint_reference({0.5, 0.2, 0.8}), 400);
  std::stringstream ls(last);
  std::string cell;
  std::getline(ls, cell, ',');
  std::getline(ls, cell, ',');
  EXPECT_DOUBLE_EQ(std::stod(cell), tr.states(0, 400));
  // Refuses to overwrite without --force.
  EXPECT_EQ(run("rollout --policy " + (dir / "p.json").string() +
                " --waypoint 0.5,0.2,0.8 --out " + out).rc, 2);
}

}  // namespace
