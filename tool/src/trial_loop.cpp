#include "hygipo/trial_loop.hpp"

#include <algorithm>
#include <atomic>
#include <exception>
#include <mutex>
#include <thread>

#include "hygipo/io.hpp"
#include "hygipo/policy_file.hpp"
#include "hygipo/qp_export.hpp"
#include "hygipo/run_output.hpp"

namespace hygipo::app {

namespace fs = std::filesystem;

namespace {

/// What the checkpoint reader cannot know: this run's network, references, seeds and limits.
void check_checkpoint_fits(const TrialState& s, const TrialLoop& l, int trial, const fs::path& ckpt) {
  auto refuse = [&](const std::string& what) {
    throw InputError("checkpoint " + ckpt.string() + ": " + what +
                     "; restore the file from a backup or start a new run");
  };
  if (s.theta.size() != l.policy->num_params())
    refuse("theta has " + std::to_string(s.theta.size()) + " entries, the run's network needs " +
           std::to_string(l.policy->num_params()));
  if (s.trial != trial) refuse("trial is " + std::to_string(s.trial) + ", expected " + std::to_string(trial));
  if (s.seed != l.seed + static_cast<std::uint64_t>(trial))
    refuse("seed " + std::to_string(s.seed) + " does not match the run's seed");
  bool refs_fit = static_cast<int>(s.test_references.size()) == l.trial.test_references;
  for (const auto& r : s.test_references) refs_fit = refs_fit && r.size() == l.policy->reference_dim();
  if (!refs_fit)
    refuse("test_references do not match the run (" + std::to_string(l.trial.test_references) +
           " references of " + std::to_string(l.policy->reference_dim()) + " entries)");
  if (s.completed_updates > l.trial.updates) refuse("completed_updates exceeds the run's updates");
  // The realized check's baseline: this run's batch, references, states, outputs and horizon.
  const MeasuredBatch& b = s.baseline;
  bool baseline_fits = b.empty() || static_cast<int>(b.references.size()) == l.trial.batch_size;
  for (const auto& r : b.references) baseline_fits = baseline_fits && r.size() == l.policy->reference_dim();
  for (const Trajectory& t : b.rollouts)
    baseline_fits = baseline_fits && t.states.rows() == l.nominal->state_dim() &&
                    t.inputs.rows() == l.nominal->input_dim() && t.horizon() == l.task.horizon;
  if (!baseline_fits)
    refuse("baseline does not match the run (" + std::to_string(l.trial.batch_size) + " references, rollouts of " +
           std::to_string(l.task.horizon) + " steps with " + std::to_string(l.nominal->state_dim()) +
           " states and " + std::to_string(l.nominal->input_dim()) + " inputs)");
  const auto& tr = l.learner.trust_region;
  if (!(s.trust_radius >= tr.min_radius && s.trust_radius <= tr.max_radius))
    refuse("trust_radius outside [trust_region.min_radius, trust_region.max_radius]");
}

}  // namespace

QpObserver qp_exporter(const std::string& dir, int trial, const TrialState& state) {
  return [dir, trial, &state](const QpSnapshot& snap) {
    const int update = state.completed_updates + 1;
    const std::string name = "trial_" + std::to_string(trial) + "_update_" +
                             std::to_string(update) + "_attempt_" + std::to_string(snap.attempt);
    io::write_qp_snapshot((fs::path(dir) / name).string(), snap,
                          {{"trial", trial}, {"update", update}});
  };
}

namespace {

/// Thrown into a trial's checkpoint callback when another trial failed: ends that trial
/// after its checkpoint is on disk.
struct OtherTrialFailed {};

}  // namespace

std::vector<TrialState> run_trial_loop(const fs::path& dir, const TrialLoop& l) {
  const int workers = std::max(1, std::min(l.concurrent_trials, l.trials));
  if (workers > 1 && !l.real->concurrent_rollouts())
    throw InputError("concurrent trials need a real system that flies rollouts concurrently; "
                     "this one does not: run the trials one after another (1 at a time)");
  TrialSettings trial_settings = l.trial;
  LearnerSettings learner_settings = l.learner;
  trial_settings.threads = std::max(1, l.trial.threads / workers);
  learner_settings.threads = trial_settings.threads;

  std::vector<TrialState> states(static_cast<size_t>(l.trials));
  std::mutex callbacks;  // the loop's callbacks run one at a time
  std::atomic<int> next_trial{0};
  // Workers that may still take a trial: when one has no trial left, the others' next updates
  // share its threads.
  std::atomic<int> working{workers};
  const auto threads_now = [&] { return std::max(1, l.trial.threads / std::max(1, working.load())); };
  std::atomic<bool> failed{false};
  std::exception_ptr first_error;

  auto run_one = [&](int trial) {
    {
      const std::lock_guard<std::mutex> lock(callbacks);
      if (l.before_trial) l.before_trial(trial);
    }
    const fs::path tdir = dir / ("trial_" + std::to_string(trial));
    create_directories_or_explain(tdir.string());
    const fs::path ckpt = tdir / "checkpoint.json";
    TrialState& s = states[static_cast<size_t>(trial)];
    const bool resumed = fs::exists(ckpt);
    if (resumed) {
      s = io::trial_state_from_json(read_json_file(ckpt.string(), "checkpoint"), ckpt.string());
      check_checkpoint_fits(s, l, trial, ckpt);
      // metrics.csv is derived from the checkpoint's history: rebuild it, so a kill between
      // the checkpoint's rename and the metrics.csv write never leaves it a row short.
      write_text_file_atomic((tdir / "metrics.csv").string(), io::metrics_csv(s));
    } else {
      s = initial_trial_state(trial, l.seed + static_cast<std::uint64_t>(trial), *l.policy,
                              *l.test_references, l.trial.test_references, l.learner.trust_region);
    }
    {
      const std::lock_guard<std::mutex> lock(callbacks);
      if (l.on_progress) l.on_progress(trial, s.completed_updates, resumed);
    }
    if (!s.finished()) {
      TrialRunner runner(l.nominal, l.policy, l.real, l.task, l.training_references,
                         learner_settings, trial_settings);
      runner.set_threads(threads_now());
      if (!l.export_qp_dir.empty()) runner.set_qp_observer(qp_exporter(l.export_qp_dir, trial, s));
      runner.run(s, [&](const TrialState& st, const std::vector<Trajectory>& tests) {
        if (st.finished() && l.write_test_trajectories) {
          const std::lock_guard<std::mutex> held(callbacks);
          l.write_test_trajectories(st, tests, tdir);
        }
        write_text_file_atomic(ckpt.string(), io::trial_state_to_json(st).dump() + "\n");
        write_text_file_atomic((tdir / "metrics.csv").string(), io::metrics_csv(st));
        {
          const std::lock_guard<std::mutex> held(callbacks);
          if (l.on_progress) l.on_progress(trial, st.completed_updates, true);
          if (l.on_evaluation) l.on_evaluation(st);
        }
        if (failed.load() && !st.finished()) throw OtherTrialFailed{};
        runner.set_threads(threads_now());
      });
    }
    write_policy_file((tdir / "final_policy.json").string(), *l.policy, s.theta);
    const std::lock_guard<std::mutex> lock(callbacks);
    if (l.write_trial_files) l.write_trial_files(s, tdir);
  };

  auto work = [&] {
    for (int trial = next_trial++; trial < l.trials && !failed.load(); trial = next_trial++) {
      try {
        run_one(trial);
      } catch (const OtherTrialFailed&) {
        break;
      } catch (...) {
        const std::lock_guard<std::mutex> lock(callbacks);
        if (!first_error) first_error = std::current_exception();
        failed.store(true);
        break;
      }
    }
    --working;
  };
  if (workers == 1) {
    work();
  } else {
    std::vector<std::thread> pool;
    for (int w = 0; w < workers; ++w) pool.emplace_back(work);
    for (std::thread& t : pool) t.join();
  }
  if (first_error) std::rethrow_exception(first_error);
  return states;
}

}  // namespace hygipo::app
