#include "hygipo/run_summary.hpp"

#include <algorithm>
#include <limits>

#include "hygipo/run_output.hpp"

namespace hygipo::io {

namespace {
nlohmann::json mean_std_json(const std::vector<double>& v) {
  const MeanStd m = mean_std(v);
  return {{"mean", m.mean}, {"std", m.std}};
}
}  // namespace

nlohmann::json summary_json(const std::vector<TrialState>& trials, const TrialSettings& trial,
                            double wall_seconds) {
  using json = nlohmann::json;
  json s;
  s["format"] = "hygipo-summary";
  s["version"] = 1;
  s["trials"] = trials.size();
  s["seeds"] = json::array();
  for (const auto& t : trials) s["seeds"].push_back(t.seed);
  size_t points = trials.empty() ? 0 : trials.front().history.size();
  for (const auto& t : trials) points = std::min(points, t.history.size());
  s["evaluations"] = json::array();
  for (size_t e = 0; e < points; ++e) {
    std::vector<double> dist, cost, learn;
    for (const auto& t : trials) {
      dist.push_back(t.history[e].terminal_mean);
      cost.push_back(t.history[e].test_cost);
      if (e > 0) learn.push_back(t.history[e].learning_cost);
    }
    json p = {{"update", e},
              {"samples", trials.front().history[e].samples},
              {"terminal_distance", mean_std_json(dist)},
              {"test_cost", mean_std_json(cost)}};
    if (e > 0) p["learning_cost"] = mean_std_json(learn);
    s["evaluations"].push_back(p);
  }
  // Trials with the realized check (or undelivered rollouts) reach a sample count at different
  // updates: at every multiple g of the batch size, each trial's last evaluation with at most
  // g samples.
  s["by_samples"] = json::array();
  int most = 0;
  for (const auto& t : trials)
    if (!t.history.empty()) most = std::max(most, t.history.back().samples);
  const int step = std::max(1, trial.batch_size);
  for (int g = 0; g <= most; g += step) {
    std::vector<double> dist;
    for (const auto& t : trials) {
      const IterationMetrics* at = nullptr;
      for (const auto& m : t.history)
        if (m.samples <= g) at = &m;
      if (at) dist.push_back(at->terminal_mean);
    }
    s["by_samples"].push_back({{"samples", g}, {"terminal_distance", mean_std_json(dist)}});
  }
  std::vector<double> fdist, fcost;
  std::vector<int> fsamples;
  for (const auto& t : trials) {
    if (t.history.empty()) continue;
    fdist.push_back(t.history.back().terminal_mean);
    fcost.push_back(t.history.back().test_cost);
    fsamples.push_back(t.history.back().samples);
  }
  s["final_terminal_distance"] = mean_std_json(fdist);
  s["final_test_cost"] = mean_std_json(fcost);
  s["final_samples"] = fsamples;
  s["no_result"] = json::array();
  for (const auto& t : trials)
    if (!t.history.empty() && !no_test_result(t.history.back()).empty())
      s["no_result"].push_back({{"trial", t.trial}, {"reason", no_test_result(t.history.back())}});
  s["stopped_early"] = json::array();
  for (const auto& t : trials)
    if (t.termination == TrialTermination::ConsecutiveFailures)
      s["stopped_early"].push_back({{"trial", t.trial}, {"reason", t.stop_message()}});
  s["wall_seconds_this_process"] = wall_seconds;
  s["protocol"] = {{"updates_per_trial", trial.updates},
                   {"sample_budget", trial.sample_budget},
                   {"rollouts_per_update", trial.batch_size},
                   {"test_waypoints", trial.test_references}};
  return s;
}

Matrix policy_outputs(const Policy& policy, const Vector& theta, const Trajectory& tr) {
  Matrix out(policy.output_dim(), tr.states.cols());
  auto data = policy.make_data();
  Vector u(policy.output_dim());
  for (Index t = 0; t < tr.states.cols(); ++t) {
    if (!tr.states.col(t).allFinite()) {
      out.col(t).setConstant(std::numeric_limits<double>::quiet_NaN());
      continue;
    }
    policy.evaluate(tr.states.col(t), tr.reference, theta, *data, u);
    out.col(t) = u;
  }
  return out;
}

std::string trajectory_header(const std::vector<std::string>& state_names,
                              const std::vector<std::string>& input_names, bool with_index) {
  std::string h = with_index ? "waypoint_index,t" : "t";
  for (const auto& n : state_names) h += "," + n;
  for (const auto& n : input_names) h += "," + n;
  return h + "\n";
}

std::string test_trajectories_csv(const std::vector<Trajectory>& tests, const Policy& policy,
                                  const Vector& theta, double step_seconds, size_t shown,
                                  const std::vector<std::string>& state_names,
                                  const std::vector<std::string>& input_names) {
  std::string csv = trajectory_header(state_names, input_names, true);
  for (size_t i = 0; i < std::min(shown, tests.size()); ++i)
    csv += trajectory_csv(tests[i], policy_outputs(policy, theta, tests[i]), step_seconds, true,
                          static_cast<int>(i));
  return csv;
}

std::string no_result_message(const std::vector<TrialState>& trials) {
  std::string s;
  for (const auto& t : trials)
    if (!t.history.empty() && !no_test_result(t.history.back()).empty())
      s += (s.empty() ? "" : "; ") + std::string("trial ") + std::to_string(t.trial) + ": " +
           no_test_result(t.history.back());
  if (s.empty()) return s;
  return "the final test evaluation gave no terminal distance (" + s +
         "); the run has no result. Undelivered rollouts: see the real system's messages above; "
         "diverged ones: the learned policy fails on the test waypoints";
}

}  // namespace hygipo::io
