// Across-trial results and trajectory files of a run directory, for any system: summary.json
// (mean ± std of every evaluation point over trials) and the test-trajectory CSV layout. The
// quadcopter CLI adds its paper references to the same summary.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "hygipo/experiment.hpp"

namespace hygipo::io {

/// summary.json (format hygipo-summary, version 1): per evaluation point the mean ± std over
/// trials of terminal distance, test cost and learning cost; finals; early stops; wall time.
nlohmann::json summary_json(const std::vector<TrialState>& trials, const TrialSettings& trial,
                            double wall_seconds);

/// "" when every trial's final evaluation has a terminal distance; else one message naming the
/// trials without one and why (summary.json lists them under "no_result"). A run with such a
/// trial has no result to report and must not end as a success.
std::string no_result_message(const std::vector<TrialState>& trials);

/// Policy outputs h(x_t) at every state of the trajectory (NaN where the state is not finite;
/// the output at the last state is not applied).
Matrix policy_outputs(const Policy& policy, const Vector& theta, const Trajectory& tr);

/// Header of trajectory_csv rows: [waypoint_index,]t,<state names>,<input names>.
std::string trajectory_header(const std::vector<std::string>& state_names,
                              const std::vector<std::string>& input_names, bool with_index);

/// The first `shown` scored test rollouts with their policy outputs, one CSV document.
std::string test_trajectories_csv(const std::vector<Trajectory>& tests, const Policy& policy,
                                  const Vector& theta, double step_seconds, size_t shown,
                                  const std::vector<std::string>& state_names,
                                  const std::vector<std::string>& input_names);

}  // namespace hygipo::io
