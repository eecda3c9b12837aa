#include <spawn.h>
#include <sys/wait.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <map>
#include <optional>
#include <sstream>
#include <thread>

#include "hygipo/policy_file.hpp"
#include "hygipo/commands.hpp"
#include "hygipo/blas.hpp"
#include "hygipo/io.hpp"
#include "hygipo/quadcopter/benchmark.hpp"
#include "hygipo/run_output.hpp"
#include "hygipo/run_summary.hpp"
#include "hygipo/mlp_policy.hpp"
#include "hygipo/run_dir.hpp"
#include "hygipo/trial_loop.hpp"

namespace hygipo::app {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const std::vector<std::string>& state_names() {
  static const std::vector<std::string> names{"px",  "py",  "pz",  "r00", "r01", "r02",
                                              "r10", "r11", "r12", "r20", "r21", "r22",
                                              "vx",  "vy",  "vz",  "wx",  "wy",  "wz"};
  return names;
}

const std::vector<std::string>& input_names() {
  static const std::vector<std::string> names{"u_x", "u_y", "u_z"};
  return names;
}

struct StopRequested {};

std::string format_seconds(double s) {
  std::ostringstream o;
  o << std::fixed << std::setprecision(s < 10 ? 2 : 1) << s << " s";
  return o.str();
}

/// summary.json: the generic across-trial statistics plus the paper's reference numbers.
json make_summary(const std::vector<TrialState>& trials, const quad::BenchmarkConfig& cfg,
                  double wall_seconds) {
  json s = io::summary_json(trials, cfg.trial, wall_seconds);
  if (cfg.real_system == "hardware")
    s["paper_reference"] = {{"hardware_terminal_distance", {{"mean", 0.12}}}};  // Sec. VI
  else
    s["paper_reference"] = {{"final_terminal_distance_100_samples", {{"mean", 0.20}, {"std", 0.07}}}};
  return s;
}

void write_trial_outputs(const TrialState& s, const quad::Benchmark& bench, const fs::path& dir) {
  write_policy_file((dir / "final_policy.json").string(), *bench.policy, s.theta);
  std::ostringstream wp;
  wp << std::setprecision(17) << "index,x,y,z\n";
  for (size_t i = 0; i < s.test_references.size(); ++i)
    wp << i << ',' << s.test_references[i][0] << ',' << s.test_references[i][1] << ','
       << s.test_references[i][2] << '\n';
  write_text_file_atomic((dir / "test_waypoints.csv").string(), wp.str());
}

/// Fig. 3 style: the scored test rollouts of an evaluation point on the first 15 test
/// waypoints (the very trajectories that were scored; nothing is flown again).
void write_test_trajectories(const TrialState& s, const std::vector<Trajectory>& tests,
                             const quad::Benchmark& bench, const fs::path& dir) {
  write_text_file_atomic((dir / "test_trajectories.csv").string(),
                         io::test_trajectories_csv(tests, *bench.policy, s.theta,
                                                   bench.command_period, 15, state_names(),
                                                   input_names()));
}

/// Runs the plot script on a finished run directory, with an argument vector (never a shell
/// string: the directory name is user input). Returns the script's exit status.
int run_plot_script(const fs::path& dir) {
  const char* env = std::getenv("HYGIPO_PYTHON");
  const std::string python = env ? env : HYGIPO_PYTHON;
  const std::string script = HYGIPO_PLOT_SCRIPT, target = dir.string();
  std::vector<char*> argv{const_cast<char*>(python.c_str()), const_cast<char*>(script.c_str()),
                          const_cast<char*>(target.c_str()), nullptr};
  pid_t pid = 0;
  if (posix_spawnp(&pid, python.c_str(), nullptr, nullptr, argv.data(), environ) != 0) return 127;
  int status = 0;
  while (waitpid(pid, &status, 0) < 0)
    if (errno != EINTR) return 127;
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128;
}

bool directory_has_files(const fs::path& p) {
  std::error_code ec;
  return fs::exists(p, ec) && fs::is_directory(p, ec) && !fs::is_empty(p, ec);
}

/// θ's parameter count; throws (naming policy.hidden_layers) when it does not fit an int.
std::int64_t policy_parameters(const quad::BenchmarkConfig& cfg) {
  std::vector<std::int64_t> layers{quad::layout::kStateDim + 3};
  for (int w : cfg.hidden_layers) layers.push_back(w);
  layers.push_back(quad::layout::kInputDim);
  return mlp_parameter_count(layers, "policy.hidden_layers");
}

/// The learner's size: θ's parameter count and the sensitivity rows of an update.
struct LearnerSize {
  std::int64_t parameters = 0, sensitivity_rows = 0;
};
LearnerSize learner_size(const quad::BenchmarkConfig& cfg, const TaskSpec& t) {
  const auto per_step = static_cast<std::int64_t>(t.cost_components().size() +
                                                  t.constrained_states().size() +
                                                  t.constrained_inputs().size());
  // Per rollout of a batch: the lifted rows of every step, and its weighted cost rows.
  return {policy_parameters(cfg),
          static_cast<std::int64_t>(t.horizon) * cfg.trial.batch_size *
              (per_step + static_cast<std::int64_t>(t.cost_components().size()))};
}

/// Refuses (naming policy.hidden_layers) a network whose parameter count does not fit an int,
/// or whose learner does not fit into memory; then builds the benchmark (which allocates
/// nothing of the network's size). Runs before the output directory is created.
quad::Benchmark checked_benchmark(const quad::BenchmarkConfig& cfg) {
  (void)policy_parameters(cfg);
  quad::Benchmark bench = quad::make_benchmark(cfg);
  const LearnerSize size = learner_size(cfg, bench.task);
  check_learner_fits_memory(size.parameters, size.sensitivity_rows, cfg.hidden_layers);
  return bench;
}

/// --concurrent-trials, with 0 (automatic) resolved: min(threads, trials) for a real system
/// that flies rollouts concurrently, as many as fit into memory; 1 with --stop-after-updates
/// (which then stops at the same update as a run one trial at a time).
int concurrent_trials(const TrainOptions& o, const quad::BenchmarkConfig& cfg,
                      const quad::Benchmark& bench) {
  if (o.concurrent_trials < 0)
    throw InputError("concurrent trials " + std::to_string(o.concurrent_trials) +
                     ": must be 0 (automatic) or at least 1");
  if (o.concurrent_trials > 0) {
    if (o.concurrent_trials > 1 && !bench.real->concurrent_rollouts())
      throw InputError("--concurrent-trials " + std::to_string(o.concurrent_trials) +
                       ": this config's real system flies one rollout at a time, so its trials "
                       "cannot run concurrently; use --concurrent-trials 1 or leave it out");
    if (o.concurrent_trials > 1 && o.stop_after_updates >= 0)
      throw InputError("--stop-after-updates needs --concurrent-trials 1 (or leave it out)");
    return o.concurrent_trials;
  }
  if (o.stop_after_updates >= 0 || !bench.real->concurrent_rollouts()) return 1;
  int n = std::max(1, std::min(cfg.trial.threads, cfg.trials));
  const double available = memory_available_bytes();
  const LearnerSize size = learner_size(cfg, bench.task);
  const double per_trial = learner_memory_bytes(size.parameters, size.sensitivity_rows);
  while (n > 1 && available > 0 && n * per_trial > available) --n;
  return n;
}

/// Where one trial stands: its completed updates and whether its checkpoint holds them.
struct TrialProgress {
  int completed = 0;
  bool saved = false;
};

/// "during trial 2/3 after 4 of 10 updates; …saved in DIR/trial_1/checkpoint.json. Continue
/// with: hygipo train --resume DIR" — what SIGINT/SIGTERM print (install_interrupt_handlers).
/// With several trials in flight, one such clause per trial.
std::string where_the_run_stands(const fs::path& dir, const std::map<int, TrialProgress>& in_flight,
                                 int trials, int updates) {
  std::string m;
  for (const auto& [trial, p] : in_flight) {
    m += "during trial " + std::to_string(trial + 1) + "/" + std::to_string(trials) + " after " +
         std::to_string(p.completed) + " of " + std::to_string(updates) +
         " update(s) of that trial; ";
    if (p.saved)
      m += "the state after update " + std::to_string(p.completed) + " is saved in " +
           (dir / ("trial_" + std::to_string(trial)) / "checkpoint.json").string();
    else
      m += "the run's settings are saved in " + dir.string();
    m += ". ";
  }
  return m + "Continue with: hygipo train --resume " + shell_quote(dir.string());
}

}  // namespace

int train_in(const fs::path& dir, const quad::BenchmarkConfig& cfg, const quad::Benchmark& bench,
             const TrainOptions& o, int concurrent, std::chrono::steady_clock::time_point t_start);

int run_train(const TrainOptions& o) {
  const auto t_start = std::chrono::steady_clock::now();
  const bool resume = !o.resume_dir.empty();
  if (resume && (!o.config_path.empty() || !o.out_dir.empty()))
    throw InputError("--resume DIR continues a run with its recorded config: drop --config/--out");
  if (!resume && (o.config_path.empty() || o.out_dir.empty()))
    throw InputError("train needs --config FILE and --out DIR (or --resume DIR)");
  if (resume && (o.seed >= 0 || o.trials > 0 || o.updates >= 0 || !o.overrides.empty()))
    throw InputError(
        "--resume keeps the run's config, seed, trials and updates: drop "
        "--seed/--trials/--updates/--set");

  fs::path dir;
  quad::BenchmarkConfig cfg;
  std::optional<quad::Benchmark> bench;  // built (and checked) once, before anything is written
  int concurrent = 1;  // trials at once (--concurrent-trials resolved before anything is written)
  json run;
  std::optional<RunDirectory> claim;
  if (resume) {
    dir = o.resume_dir;
    if (!fs::exists(dir / "run.json"))
      throw InputError("--resume " + dir.string() +
                       ": no run.json there (is this a hygipo train output directory?)");
    run = read_json_file((dir / "run.json").string(), "run file");
    cfg = quad::config_from_json(read_json_file((dir / "config.json").string(), "config"),
                                 (dir / "config.json").string());
    // The thread count changes no result (fixed reduction order), so --threads may differ.
    const int recorded = run.value("threads", 2);
    cfg.trial.threads = o.threads > 0 ? o.threads : recorded;
    // The kernel is a record, not an input: a missing or malformed one is not checked.
    const auto recorded_kernel = run.find("blas_kernel");
    const std::string kernel = recorded_kernel != run.end() && recorded_kernel->is_string()
                                   ? recorded_kernel->get<std::string>()
                                   : std::string();
    const std::string now = blas_kernel_name();
    if (!kernel.empty() && kernel != now)
      std::cerr << "hygipo: note: this run was started with OpenBLAS kernel " << kernel
                << " and continues with " << now
                << " (OPENBLAS_CORETYPE or another machine): the continued updates match an "
                   "uninterrupted run only to roundoff; set OPENBLAS_CORETYPE="
                << kernel << " to continue it bit for bit\n";
    bench.emplace(checked_benchmark(cfg));
    concurrent = concurrent_trials(o, cfg, *bench);
    claim.emplace(RunDirectory::claim_existing(dir.string()));
  } else {
    dir = o.out_dir;
    if (directory_has_files(dir))
      throw InputError("--out " + dir.string() +
                       " already exists and is not empty; choose a new directory, or continue "
                       "that run with --resume " + dir.string());
    if (fs::exists(dir) && !fs::is_directory(dir))
      throw InputError("--out " + dir.string() + " exists and is not a directory");
    {
      json doc = read_json_file(o.config_path, "config");
      quad::apply_overrides(doc, o.overrides);
      cfg = quad::config_from_json(
          doc, o.overrides.empty() ? o.config_path : o.config_path + " (with --set overrides)");
    }
    if (o.seed >= 0) cfg.seed = static_cast<std::uint64_t>(o.seed);
    if (o.trials > 0) cfg.trials = o.trials;
    if (o.updates >= 0) cfg.trial.updates = o.updates;
    cfg.trial.threads = o.threads > 0 ? o.threads : 2;
    // Every check of the config runs before anything is written (no directory is left
    // behind by a refused run): validate, the network's size and memory, the benchmark.
    cfg.validate();
    bench.emplace(checked_benchmark(cfg));
    concurrent = concurrent_trials(o, cfg, *bench);
    claim.emplace(RunDirectory::claim_new(dir.string()));
    run = {{"format", "hygipo-run"},
           {"version", 1},
           {"seed", cfg.seed},
           {"threads", cfg.trial.threads},
           {"blas_kernel", blas_kernel_name()},
           {"trials", cfg.trials},
           {"config_source", o.config_path},
           {"overrides", o.overrides}};
    try {
      write_text_file_atomic((dir / "config.json").string(), quad::config_to_json(cfg).dump(2) + "\n");
      write_text_file_atomic((dir / "run.json").string(), run.dump(2) + "\n");
    } catch (...) {
      claim->abandon({"config.json", "run.json"});
      throw;
    }
  }
  cfg.learner.threads = cfg.trial.threads;
  use_single_threaded_blas();  // parallel over fixed panels instead: thread-count independent

  try {
    return train_in(dir, cfg, *bench, o, concurrent, t_start);
  } catch (const OutputError& e) {
    throw OutputError(std::string(e.what()) + "; what was computed before is saved, continue with: "
                      "hygipo train --resume " + shell_quote(dir.string()));
  } catch (const RealSystemError& e) {
    throw RealSystemError(std::string(e.what()) + "; the run is saved up to its last evaluation, "
                          "continue with: hygipo train --resume " + shell_quote(dir.string()));
  }
}

int train_in(const fs::path& dir, const quad::BenchmarkConfig& cfg, const quad::Benchmark& bench,
             const TrainOptions& o, int concurrent, std::chrono::steady_clock::time_point t_start) {
  int updates_this_process = 0;
  TrialLoop loop;
  loop.nominal = bench.nominal;
  loop.policy = bench.policy;
  loop.real = bench.real;
  loop.task = bench.task;
  loop.training_references = bench.waypoints;
  loop.test_references = bench.test_waypoints;
  loop.learner = cfg.learner;
  loop.trial = cfg.trial;
  loop.seed = cfg.seed;
  loop.trials = cfg.trials;
  loop.export_qp_dir = o.export_qp_dir;
  loop.write_test_trajectories = [&](const TrialState& st, const std::vector<Trajectory>& tests,
                                     const fs::path& tdir) {
    write_test_trajectories(st, tests, bench, tdir);
  };
  std::map<int, TrialProgress> in_flight;  // trials started and not yet finished
  loop.write_trial_files = [&](const TrialState& st, const fs::path& tdir) {
    if (!st.stop_message().empty())
      std::cerr << "hygipo: trial " << st.trial << ": " << st.stop_message() << "\n";
    write_trial_outputs(st, bench, tdir);
    // A finished trial leaves the message while others are in flight (the last one's stays
    // until the next trial starts).
    in_flight.erase(st.trial);
    if (!in_flight.empty())
      set_interrupt_message(where_the_run_stands(dir, in_flight, cfg.trials, cfg.trial.updates));
  };
  loop.before_trial = [&](int trial) {
    if (trial > 0 && o.stop_after_updates >= 0 && updates_this_process >= o.stop_after_updates)
      throw StopRequested{};
  };
  loop.concurrent_trials = concurrent;
  loop.on_progress = [&](int trial, int completed, bool saved) {
    in_flight[trial] = {completed, saved};
    set_interrupt_message(where_the_run_stands(dir, in_flight, cfg.trials, cfg.trial.updates));
  };
  loop.on_evaluation = [&](const TrialState& st) {
    const IterationMetrics& m = st.history.back();
    if (!o.quiet) {
      std::ostringstream line;
      line << std::fixed << std::setprecision(4) << "[trial " << st.trial + 1 << "/" << cfg.trials
           << "] update " << std::setw(3) << m.update << "/" << cfg.trial.updates << "  samples "
           << std::setw(4) << m.samples;
      if (const std::string none = io::no_test_result(m); !none.empty())
        line << "  " << none;
      else
        line << "  test distance " << m.terminal_mean << " ± " << m.terminal_std
             << " m  test cost " << std::setprecision(2) << m.test_cost;
      if (m.update > 0)
        line << "  radius " << std::setprecision(4) << m.update_summary.final_attempt().radius
             << "  " << format_seconds(m.update_summary.total_seconds) << "  ["
             << io::describe_update(m) << "]";
      std::cout << line.str() << std::endl;
    }
    if (m.update > 0) ++updates_this_process;
    if (o.stop_after_updates >= 0 && updates_this_process >= o.stop_after_updates && !st.finished())
      throw StopRequested{};
  };
  const std::vector<TrialState> states = run_trial_loop(dir, loop);
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  const json summary = make_summary(states, cfg, wall);
  write_text_file_atomic((dir / "summary.json").string(), summary.dump(2) + "\n");
  set_interrupt_message("after all trials finished; the results in " + dir.string() +
                        " are complete (only the plots may be missing: " HYGIPO_PLOT_SCRIPT " " +
                        shell_quote(dir.string()) + ")");
  if (const std::string none = io::no_result_message(states); !none.empty()) {
    std::cerr << "hygipo: error: " << none << "; wrote " << dir.string() << "\n";
    return 4;
  }
  std::cout << std::fixed << std::setprecision(4) << "hygipo: " << states.size() << " trial(s), "
            << "final terminal distance " << summary["final_terminal_distance"]["mean"].get<double>()
            << " ± " << summary["final_terminal_distance"]["std"].get<double>() << " m after "
            << states.front().history.back().samples << " samples; wrote " << dir.string() << " ("
            << format_seconds(wall) << ")" << std::endl;
  if (!o.no_plots && run_plot_script(dir) != 0)
    std::cerr << "hygipo: warning: plotting failed; results are complete. Retry with: "
              << HYGIPO_PLOT_SCRIPT << " " << dir.string() << "\n";
  return 0;
}



int run_rollout(const RolloutOptions& o) {
  if (o.waypoint.size() != 3) throw InputError("--waypoint needs X,Y,Z");
  if (fs::is_directory(o.out_path))
    throw InputError("--out " + o.out_path + " is a directory; name the CSV file to write");
  if (fs::exists(o.out_path) && !o.force)
    throw InputError("--out " + o.out_path + " exists; choose another file or add --force");
  quad::BenchmarkConfig cfg;
  if (!o.config_path.empty()) cfg = quad::load_config(o.config_path);
  const quad::Benchmark bench = quad::make_benchmark(cfg);
  const PolicyFile pf = read_policy_file(o.policy_path);
  if (pf.layers != bench.policy->layers())
    throw InputError("policy file " + o.policy_path + ": layers do not match the config's network (" +
                     json(bench.policy->layers()).dump() + ")");
  if (!pf.reference_inputs.empty() && pf.reference_inputs != bench.policy->reference_inputs())
    throw InputError("policy file " + o.policy_path + ": reference_inputs must be [0, 1, 2]");
  const Eigen::Vector3d p(o.waypoint[0], o.waypoint[1], o.waypoint[2]);
  const Vector ref = quad::waypoint_reference(p);
  // real: the config's real system (plain model, hardware-like simulator or external process);
  // nominal: f_A at the command rate.
  const Trajectory tr =
      o.system == "real"
          ? bench.real->rollout_seeded(*bench.policy, pf.theta, bench.task.initial_state, ref,
                                       bench.task.horizon, o.seed)
          : ModelRealSystem(bench.nominal)
                .rollout(*bench.policy, pf.theta, bench.task.initial_state, ref, bench.task.horizon);
  if (!tr.failure.empty()) throw std::runtime_error("the real system failed: " + tr.failure);
  const std::string csv =
      io::trajectory_header(state_names(), input_names(), false) +
      io::trajectory_csv(tr, io::policy_outputs(*bench.policy, pf.theta, tr),
                     bench.command_period, false, 0);
  write_text_file_atomic(o.out_path, csv);
  return 0;
}

}  // namespace hygipo::app

int hygipo::app::run_train_entry(const TrainOptions& o) {
  // SIGINT/SIGTERM print where the run stands and the resume command (the state is saved after
  // every update); the message is published once the output directory is claimed.
  install_interrupt_handlers();
  struct Restore {
    ~Restore() { remove_interrupt_handlers(); }
  } restore;
  try {
    return run_train(o);
  } catch (const StopRequested&) {
    const std::string dir = o.resume_dir.empty() ? o.out_dir : o.resume_dir;
    std::cerr << "hygipo: stopped on request after " << o.stop_after_updates
              << " update(s); continue with: hygipo train --resume " << dir << "\n";
    return 3;
  }
}
