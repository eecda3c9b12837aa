// Serialization of training runs: checkpoints (bitwise resumable), per-iteration metrics CSV,
// summaries and trajectory CSVs.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "hygipo/experiment.hpp"

namespace hygipo::app {

nlohmann::json trial_state_to_json(const TrialState& s);
TrialState trial_state_from_json(const nlohmann::json& j, const std::string& source);

/// Per-iteration metrics of a trial (spec §6 plus trust-region and timing details).
std::string metrics_csv(const TrialState& s);

/// One trajectory as CSV rows: t (s), the 18 state entries, the policy outputs at x_t.
std::string trajectory_csv(const Trajectory& traj, const Matrix& outputs, double dt,
                           bool with_index_column, int index);

/// Population mean and std (ddof = 0).
struct MeanStd {
  double mean = 0, std = 0;
};
MeanStd mean_std(const std::vector<double>& v);

}  // namespace hygipo::app
