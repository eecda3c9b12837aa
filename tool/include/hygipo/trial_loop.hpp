// The trials of a run directory, for any system: per trial, continue from its checkpoint
// (validated against the run, metrics.csv rebuilt from it) or start fresh, run the TrialRunner
// with a checkpoint and metrics.csv after every evaluation point, and write the trial's final
// files. `hygipo train` (quadcopter) and `hygipo.train_system` (a user's system) both run it.
#pragma once

#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "hygipo/experiment.hpp"
#include "hygipo/mlp_policy.hpp"

namespace hygipo::app {

/// What the trials of a run learn: f_A, h, f_R, the task, the reference samplers, the
/// settings, the seed and the number of trials.
struct TrialProblem {
  std::shared_ptr<const NominalModel> nominal;
  std::shared_ptr<const MlpPolicy> policy;
  std::shared_ptr<const RealSystem> real;
  TaskSpec task;
  std::shared_ptr<const ReferenceSampler> training_references, test_references;
  LearnerSettings learner;
  TrialSettings trial;
  std::uint64_t seed = 0;  ///< trial t uses seed + t
  int trials = 1;
};

/// A TrialProblem and what the run directory's owner does at each point of the loop.
struct TrialLoop : TrialProblem {
  /// Non-empty: every update QP goes there (io/include/hygipo/qp_export.hpp).
  std::string export_qp_dir;
  /// Trials run at once, each on max(1, trial.threads / concurrent_trials) threads; once no
  /// trial is left to start, a running trial's next updates take the threads of the workers
  /// that stopped. A trial's results do not depend on its thread count, so this changes
  /// timings only. Values above 1 need a real system that flies rollouts concurrently
  /// (RealSystem::concurrent_rollouts).
  int concurrent_trials = 1;

  // The callbacks run one at a time (under one lock) when trials run concurrently.

  /// The final evaluation's scored test rollouts → trial_<t>/test_trajectories.csv (written
  /// before the checkpoint that says "finished", so they are never flown again).
  std::function<void(const TrialState&, const std::vector<Trajectory>&, const std::filesystem::path&)>
      write_test_trajectories;
  /// After a trial: its final files besides final_policy.json (e.g. the test references).
  std::function<void(const TrialState&, const std::filesystem::path&)> write_trial_files;
  /// After every evaluation point, once its checkpoint is on disk (printing, stopping).
  std::function<void(const TrialState&)> on_evaluation;
  /// Before each trial (after the previous one's files are written), e.g. to stop between trials.
  std::function<void(int)> before_trial;
  /// Before each trial and after each checkpoint: (trial, completed updates, checkpoint on
  /// disk) — e.g. the message a signal prints.
  std::function<void(int, int, bool)> on_progress;
};

/// Runs (or continues) every trial of `loop` in `dir` and returns their final states (in trial
/// order). With concurrent trials, the first exception a trial throws stops the others at
/// their next checkpoint (so nothing they computed is lost) and is rethrown here.
std::vector<TrialState> run_trial_loop(const std::filesystem::path& dir, const TrialLoop& loop);

/// QP observer writing every QP of trial `trial` under `dir` as
/// trial_<t>_update_<u>_attempt_<a> (u = state.completed_updates + 1); `state` must outlive it.
QpObserver qp_exporter(const std::string& dir, int trial, const TrialState& state);

}  // namespace hygipo::app
