// Serialization of training runs: checkpoints (bitwise resumable), per-iteration metrics CSV,
// summaries and trajectory CSVs. The metrics of an evaluation point and the attempts of an
// update are each described by one field table (metric_fields(), attempt_fields()) from which
// the CSV header and rows, the checkpoint's JSON and the tables in docs/formats.md are made.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

#include "hygipo/experiment.hpp"

namespace hygipo::io {

/// Version of the checkpoint format; older checkpoints are refused with a message.
inline constexpr int kCheckpointVersion = 6;

using FieldValue = std::variant<double, long long, bool, std::string>;

/// One named quantity of a struct S: its name (CSV column, JSON key), unit, one-line doc, how
/// to read it and, for stored fields, how to restore it (set == nullptr: derived, CSV only).
template <class S>
struct Field {
  std::string_view name, unit, doc;
  FieldValue (*get)(const S&);
  void (*set)(S&, const FieldValue&) = nullptr;
  bool update_only = false;  ///< empty in the CSV row of update 0
  bool timing = false;       ///< wall-clock time: differs between identical runs
};

const std::vector<Field<IterationMetrics>>& metric_fields();
const std::vector<Field<Attempt>>& attempt_fields();

nlohmann::json trial_state_to_json(const TrialState& s);
/// Validates every entry; throws InputError naming `source`, the entry and the fix.
TrialState trial_state_from_json(const nlohmann::json& j, const std::string& source);

/// Per-iteration metrics of a trial (spec §6 plus trust-region and timing details).
std::string metrics_csv(const TrialState& s);
/// Markdown tables of metric_fields() and attempt_fields() (docs/formats.md holds them).
std::string fields_markdown();
/// "" when the evaluation has a terminal distance; else, for a person, why it has none
/// ("no usable test rollout: 2 diverged, 2 not delivered (first: …)").
std::string no_test_result(const IterationMetrics& m);
/// One line for a person: what an update did (outcome, attempts, dropped rollouts).
std::string describe_update(const IterationMetrics& m);

/// One trajectory as CSV rows: t (s), the 18 state entries, the policy outputs at x_t.
std::string trajectory_csv(const Trajectory& traj, const Matrix& outputs, double dt,
                           bool with_index_column, int index);

/// Population mean and std (ddof = 0).
struct MeanStd {
  double mean = 0, std = 0;
};
MeanStd mean_std(const std::vector<double>& v);

}  // namespace hygipo::io
