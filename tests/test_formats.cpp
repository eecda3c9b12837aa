// Run outputs made from the field tables: the docs table equals the code's, a checkpoint
// round-trips every stored field (non-default, pairwise distinct values, so swapped fields
// are caught), and damaged or old checkpoints are refused with a message naming the entry.
#include <gtest/gtest.h>

#include <fstream>
#include <sstream>

#include "hygipo/run_output.hpp"

namespace {
using namespace hygipo;
using nlohmann::json;

std::string slurp(const std::string& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

TEST(Formats, DocsTablesMatchTheCode) {
  const std::string doc = slurp(std::string(HYGIPO_SOURCE_DIR) + "/docs/formats.md");
  const std::string begin = "<!-- fields:begin -->\n", end = "<!-- fields:end -->";
  const auto b = doc.find(begin), e = doc.find(end);
  ASSERT_NE(b, std::string::npos);
  ASSERT_NE(e, std::string::npos);
  EXPECT_EQ(doc.substr(b + begin.size(), e - b - begin.size()), io::fields_markdown())
      << "docs/formats.md is out of date; replace its fields block with:\n"
      << io::fields_markdown();
}

/// A trial state whose every stored field holds a distinct, non-default value.
TrialState distinct_state() {
  TrialState s;
  s.trial = 3;
  s.seed = 123456789012345ULL;
  s.completed_updates = 1;
  s.termination = TrialTermination::ConsecutiveFailures;
  s.theta = (Vector(3) << 0.25, -1.5, 3.125).finished();
  s.previous_theta = (Vector(3) << 7, 8, 9).finished();
  s.training_rng = Rng(99, 1);
  s.baseline.references = {(Vector(2) << 0.1, 0.2).finished(), (Vector(2) << 0.3, 0.4).finished(),
                           (Vector(2) << 0.5, 0.6).finished()};
  for (int p : {0, 2}) {  // position 1 not usable
    Trajectory t;
    t.states = Matrix::Constant(4, 3, 0.125 * (p + 1));
    t.states(1, 2) = -3.0e-17;
    t.inputs = Matrix::Constant(2, 2, -0.75 * (p + 1));
    t.reference = s.baseline.references[p];
    s.baseline.positions.push_back(p);
    s.baseline.rollouts.push_back(t);
  }
  s.test_references = {(Vector(2) << 0.5, 0.75).finished(), (Vector(2) << 1.5, 2.5).finished()};
  s.consecutive_failures = 4;
  s.trust_radius = 0.0371;
  s.anchors.states = {(Vector(3) << 1.5, -2.25, 1e-300).finished(), (Vector(3) << 0.1, 0.2, 0.3).finished(),
                      (Vector(3) << -7.0, 8.0, 9.5).finished()};
  s.anchors.references = {(Vector(2) << 0.5, 0.6).finished(), (Vector(2) << 0.7, 0.8).finished(),
                          (Vector(2) << 0.9, 1.0).finished()};
  s.anchors.batch_pairs = {1, 2};
  double next = 1.0;  // every real field gets its own value
  int count = 1;
  for (int u = 0; u < 2; ++u) {
    IterationMetrics m;
    for (const auto& f : io::metric_fields()) {
      if (!f.set) continue;
      const io::FieldValue kind = f.get(IterationMetrics{});
      if (kind.index() == 0) f.set(m, next += 0.5);
      if (kind.index() == 1) f.set(m, static_cast<long long>(count++));
    }
    m.update = u;
    m.update_summary.outcome = u == 0 ? UpdateOutcome::None : UpdateOutcome::StepUndone;
    m.delivery_failure = u == 0 ? "" : "timed out, twice";
    m.realized_check = u == 0 ? RealizedCheck::NotMade : RealizedCheck::Increased;
    for (int k = 0; k < u + 1; ++k) {
      Attempt a;
      for (const auto& f : io::attempt_fields()) {
        const io::FieldValue kind = f.get(Attempt{});
        if (kind.index() == 0) f.set(a, next += 0.5);
        if (kind.index() == 1) f.set(a, static_cast<long long>(count++));
      }
      a.qp_status = k == 0 ? QpStatus::MaxIterations : QpStatus::Solved;
      a.outcome = k == 0 ? AttemptOutcome::RatioBelowAccept : AttemptOutcome::HybridViolatesConstraints;
      m.update_summary.attempts.push_back(a);
    }
    s.history.push_back(m);
  }
  return s;
}

TEST(Formats, CheckpointRoundTripsEveryStoredField) {
  const TrialState s = distinct_state();
  const json j = io::trial_state_to_json(s);
  const TrialState r = io::trial_state_from_json(json::parse(j.dump()), "test");
  EXPECT_EQ(io::trial_state_to_json(r), j);
  EXPECT_EQ(io::metrics_csv(r), io::metrics_csv(s));
  EXPECT_EQ(r.termination, s.termination);
  EXPECT_EQ(r.theta, s.theta);
  EXPECT_EQ(r.training_rng.state(), s.training_rng.state());
  ASSERT_EQ(r.baseline.rollouts.size(), 2u);
  EXPECT_EQ(r.baseline.positions, s.baseline.positions);
  for (int i = 0; i < 2; ++i) {
    EXPECT_EQ(r.baseline.rollouts[i].states, s.baseline.rollouts[i].states);  // bitwise
    EXPECT_EQ(r.baseline.rollouts[i].inputs, s.baseline.rollouts[i].inputs);
    EXPECT_EQ(r.baseline.rollouts[i].reference, s.baseline.references[s.baseline.positions[i]]);
  }
  EXPECT_EQ(r.anchors.states, s.anchors.states);  // bitwise
  EXPECT_EQ(r.anchors.references, s.anchors.references);
  EXPECT_EQ(r.anchors.batch_pairs, s.anchors.batch_pairs);
  EXPECT_EQ(r.history[1].realized_check, RealizedCheck::Increased);
  ASSERT_EQ(r.history[1].update_summary.attempts.size(), 2u);
  EXPECT_EQ(r.history[1].update_summary.attempts[1].outcome, AttemptOutcome::HybridViolatesConstraints);
  // Distinct values: two swapped fields would change the JSON above; check a few by name.
  EXPECT_NE(r.history[1].test_cost, r.history[1].terminal_mean);
  EXPECT_NE(r.history[1].update_summary.measured_cost, r.history[1].update_summary.hybrid_start_cost);
}

std::string load_error(const json& j) {
  try {
    io::trial_state_from_json(j, "ckpt.json");
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

TEST(Formats, DamagedCheckpointsAreRefusedNamingTheEntry) {
  const json good = io::trial_state_to_json(distinct_state());
  struct Case {
    const char* entry;
    json value;
  };
  const std::vector<Case> cases = {
      {"theta", json::array()},
      {"theta", json::array({1.0, "abc", 2.0})},
      {"theta", json::array({1.0, "nan", 2.0})},
      {"previous_theta", json::array({1.0, 2.0})},
      {"completed_updates", 1000000000000LL},
      {"completed_updates", 5},
      {"trust_radius", -1.0},
      {"training_rng", json::array({0, 0, 0, 0})},
      {"test_references", json::array()},
      {"termination", "done"},
      {"history", json::array()},
      {"baseline", json::array()},
      {"output_anchors", json::array()},
  };
  for (const auto& c : cases) {
    json j = good;
    j[c.entry] = c.value;
    const std::string msg = load_error(j);
    EXPECT_NE(msg.find("ckpt.json"), std::string::npos) << c.entry << ": " << msg;
    EXPECT_NE(msg.find(c.entry), std::string::npos) << c.entry << ": " << msg;
  }
  json j = good;
  j["test_references"][1] = json::array({1.0});
  EXPECT_NE(load_error(j).find("test_references[1]"), std::string::npos);
  j = good;
  j["history"][1]["outcome"] = "exploded";
  EXPECT_NE(load_error(j).find("history[1].outcome"), std::string::npos) << load_error(j);
  j = good;
  j["history"][1]["attempts"][0]["ratio"] = "x";
  EXPECT_NE(load_error(j).find("history[1].attempts[0].ratio"), std::string::npos) << load_error(j);
  j = good;
  j["output_anchors"]["batch_pairs"] = json::array({1, 1});  // 2 pairs for 3 states
  EXPECT_NE(load_error(j).find("output_anchors.batch_pairs"), std::string::npos) << load_error(j);
  j = good;
  j["output_anchors"]["references"][2] = json::array({1.0});
  EXPECT_NE(load_error(j).find("output_anchors[2]"), std::string::npos) << load_error(j);
  j = good;  // a version-4 checkpoint (before anchors) is read with none
  j["version"] = 4;
  j.erase("output_anchors");
  EXPECT_EQ(load_error(j), "");
  EXPECT_EQ(io::trial_state_from_json(j, "v4").anchors.size(), 0u);
  j = good;  // a version-5 checkpoint (before the residual correction) is read with its metric 0
  j["version"] = 5;
  for (auto& h : j["history"]) h.erase("residual_unexplained");
  EXPECT_EQ(load_error(j), "");
  for (const auto& m : io::trial_state_from_json(j, "v5").history)
    EXPECT_EQ(m.update_summary.residual_unexplained, 0.0);
  j = good;
  j["baseline"]["rollouts"][1]["position"] = 7;  // beyond the batch
  EXPECT_NE(load_error(j).find("baseline.rollouts[1].position"), std::string::npos) << load_error(j);
  j = good;
  j["baseline"]["rollouts"][0]["states"][1] = json::array({1.0});
  EXPECT_NE(load_error(j).find("baseline.rollouts[0].states[1]"), std::string::npos) << load_error(j);
  j = good;
  j["version"] = 1;
  EXPECT_NE(load_error(j).find("version"), std::string::npos);
}

}  // namespace
