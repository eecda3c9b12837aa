// The tool's subcommands.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace hygipo::app {

struct TrainOptions {
  std::string config_path;  ///< --config (new run)
  std::string out_dir;      ///< --out (new run)
  std::string resume_dir;   ///< --resume (continue a run)
  long long seed = -1;      ///< --seed (-1: config's)
  int threads = 0;          ///< --threads (0: default/recorded)
  /// --concurrent-trials: trials run at once, sharing --threads (0: automatic).
  int concurrent_trials = 0;
  int trials = 0;           ///< --trials override (0: config's)
  int updates = -1;         ///< --updates override (-1: config's)
  /// --set KEY=VALUE overrides of config entries (dotted keys, JSON values), in order.
  std::vector<std::string> overrides;
  bool quiet = false;
  bool no_plots = false;
  int stop_after_updates = -1;  ///< testing aid: stop the process after this many updates
  std::string export_qp_dir;    ///< --export-qp: every update QP is written there
};
int run_train(const TrainOptions& o);
/// run_train, mapping a requested stop (--stop-after-updates) to exit code 3.
int run_train_entry(const TrainOptions& o);

struct RolloutOptions {
  std::string policy_path, out_path, config_path, system = "real";
  std::vector<double> waypoint;
  std::uint64_t seed = 0;  ///< seed of the real system's random effects (hardware-like simulator)
  bool force = false;
};
int run_rollout(const RolloutOptions& o);

struct ExportOptions {
  std::string policy_path, out_dir = ".", name = "hygipo_policy", format = "c",
                            precision = "double";
  bool force = false;
};
/// Writes NAME.h and NAME.c evaluating the policy (see apps/export.cpp).
int run_export(const ExportOptions& o);

struct ServeOptions {
  std::string config_path;
};
/// Serves the config's built-in real system over the hygipo-rollout protocol on stdin/stdout.
int run_serve(const ServeOptions& o);

}  // namespace hygipo::app
