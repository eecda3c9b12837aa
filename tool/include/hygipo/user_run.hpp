// Training on a user's own system (docs/your_system.md): the same trial loop, checkpoints,
// metrics, summary and resume as `hygipo train`, for any nominal model, real system, task and
// MLP policy — the entry point of the Python API (hygipo.train_system) and of C++ users who
// want run directories.
#pragma once

#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "hygipo/experiment.hpp"
#include "hygipo/mlp_policy.hpp"
#include "hygipo/trial_loop.hpp"

namespace hygipo::app {

/// A TrialProblem (hygipo/trial_loop.hpp) and how its run files name and time things.
struct UserProblem : TrialProblem {
  std::vector<std::string> state_names;  ///< CSV columns (empty: x0, x1, …)
  std::vector<std::string> input_names;  ///< (empty: u0, u1, …)
  double step_seconds = 1.0;             ///< time per step in trajectory CSVs [s]
  /// The user's own record of the problem (model name, parameters …): stored in problem.json
  /// and compared on resume like everything else there.
  nlohmann::json description = nlohmann::json::object();
  /// Throws InputError naming the part that does not fit (dimensions, missing parts, settings).
  void validate() const;
};

/// The problem as recorded in problem.json (everything but `threads`): dimensions, network,
/// task, settings, seed, trials and the description. A resume refuses a different record.
nlohmann::json problem_record(const UserProblem& p);

struct UserRunOptions {
  std::string out_dir;
  bool resume = false;  ///< continue the run in out_dir (its problem.json must match)
  bool quiet = true;
  /// Non-empty: every update QP is written there (io/include/hygipo/qp_export.hpp), one
  /// directory per attempt, trial_<t>_update_<u>_attempt_<a>.
  std::string export_qp_dir;
  /// Called after each evaluation point (after the checkpoint is written).
  std::function<void(const TrialState&)> on_evaluation;
};

/// Runs (or continues) every trial and returns summary.json's content. Files: problem.json,
/// trial_<t>/{checkpoint.json, metrics.csv, final_policy.json, test_references.csv,
/// test_trajectories.csv}, summary.json (docs/formats.md).
nlohmann::json run_user_problem(const UserProblem& p, const UserRunOptions& o);

}  // namespace hygipo::app
