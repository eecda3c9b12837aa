// hygipo: sample-efficient policy learning with hybrid gradients (HyGIPO).
#include <CLI/CLI.hpp>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <iostream>

#include "hygipo/commands.hpp"
#include "hygipo/types.hpp"

namespace {

// Ranges of the flags that override config entries: the config reader's ranges
// (quadcopter/src/benchmark.cpp, config_from_json), so that a run the CLI starts is one its
// --resume (which re-reads config.json) accepts.
constexpr long long kMaxSeed = 1LL << 30;    // experiment.seed
constexpr long long kMaxTrials = 1000;       // experiment.trials
constexpr long long kMaxUpdates = 100000;    // experiment.updates
constexpr long long kMaxThreads = 1024;      // far above any machine this runs on

/// A decimal integer in [low, high]. CLI11 runs validators on the text before converting it,
/// so a value that does not fit is refused here instead of being clamped or wrapped, and the
/// message (CLI11 prefixes the flag) names the value and the range instead of CLI11's
/// "Could not convert" or the type's full range.
/// `hidden_flag` names the flag in the message for options without a help group, which CLI11
/// does not name itself.
CLI::Validator integer_in(long long low, long long high, const std::string& origin,
                          const std::string& hidden_flag = "") {
  const std::string range = "[" + std::to_string(low) + ", " + std::to_string(high) + "]";
  return CLI::Validator(
      [=](std::string& text) -> std::string {
        long long value = 0;
        const char* end = text.data() + text.size();
        const auto [ptr, ec] = std::from_chars(text.data(), end, value);
        if (ec != std::errc() || ptr != end || value < low || value > high)
          return hidden_flag + "'" + text + "' is not an integer in " + range + origin;
        return {};
      },
      "INT in " + range);
}

/// A decimal integer in [0, 2^64 − 1] (seeds of the real system's random effects).
CLI::Validator unsigned_64() {
  return CLI::Validator(
      [](std::string& text) -> std::string {
        std::uint64_t value = 0;
        const char* end = text.data() + text.size();
        const auto [ptr, ec] = std::from_chars(text.data(), end, value);
        if (ec != std::errc() || ptr != end)
          return "'" + text + "' is not an integer in [0, 18446744073709551615]";
        return {};
      },
      "UINT64");
}

/// A finite decimal number (nan and inf would make every row of a rollout nan).
CLI::Validator finite_number() {
  return CLI::Validator(
      [](std::string& text) -> std::string {
        double value = 0;
        const char* end = text.data() + text.size();
        const auto [ptr, ec] = std::from_chars(text.data(), end, value);
        if (ec != std::errc() || ptr != end || !std::isfinite(value))
          return "'" + text + "' is not a finite number (give X,Y,Z in metres, e.g. 0.5,0.5,0.8)";
        return {};
      },
      "NUMBER");
}

}  // namespace

int main(int argc, char** argv) {
  using namespace hygipo::app;
  CLI::App app{"hygipo: Hybrid Gradient-based Iterative Policy Optimization"};
  app.require_subcommand(1);

  TrainOptions train;
  auto* t = app.add_subcommand("train", "Run the learning experiment (paper protocol)");
  t->add_option("--config", train.config_path, "Config file (JSON), e.g. configs/paper_sim.json");
  t->add_option("--out", train.out_dir, "New output directory");
  t->add_option("--resume", train.resume_dir, "Continue the interrupted run in this directory");
  t->add_option("--seed", train.seed, "Base seed S: trials use S, S+1, … (default: config's, 0)")
      ->check(integer_in(0, kMaxSeed, " (the range of experiment.seed)"));
  t->add_option("--threads", train.threads, "Worker threads (default 2; resume: the run's)")
      ->check(integer_in(1, kMaxThreads, ""));
  t->add_option("--concurrent-trials", train.concurrent_trials,
                "Trials run at once, sharing the threads (default: min(threads, trials) when the "
                "real system flies rollouts concurrently, else 1); changes timings, not results")
      ->check(integer_in(1, kMaxThreads, ""));
  t->add_option("--trials", train.trials, "Override experiment.trials")
      ->check(integer_in(1, kMaxTrials, " (the range of experiment.trials)"));
  t->add_option("--updates", train.updates, "Override experiment.updates")
      ->check(integer_in(0, kMaxUpdates, " (the range of experiment.updates)"));
  t->add_option("--set", train.overrides,
                 "Override a config entry: KEY=VALUE with a dotted key and a JSON value, e.g. "
                 "--set trust_region.model_check=false (repeatable)");
  t->add_flag("--quiet", train.quiet, "Print only errors and the final summary line");
  t->add_flag("--no-plots", train.no_plots, "Skip the PNG plots");
  t->add_option("--export-qp", train.export_qp_dir,
                "Write every update QP to DIR (solver-neutral; bench/peer_qp.py solves them)");
  t->add_option("--stop-after-updates", train.stop_after_updates,
                "Stop after this many updates in this process (to test --resume)")
      ->check(integer_in(0, kMaxUpdates, "", "--stop-after-updates "))
      ->group("");

  RolloutOptions ro;
  auto* r = app.add_subcommand("rollout", "Write one trajectory of a policy to CSV");
  r->add_option("--policy", ro.policy_path, "Policy file (hygipo-policy JSON)")->required();
  r->add_option("--waypoint", ro.waypoint, "Waypoint X,Y,Z in metres")
      ->required()
      ->delimiter(',')
      ->expected(3)
      ->check(finite_number());
  r->add_option("--system", ro.system, "real (f_R) or nominal (f_A)")
      ->check(CLI::IsMember({"real", "nominal"}));
  r->add_option("--out", ro.out_path, "Output CSV file")->required();
  r->add_option("--config", ro.config_path, "Config file for the system parameters (default: spec)");
  r->add_flag("--force", ro.force, "Overwrite an existing output file");
  r->add_option("--seed", ro.seed, "Seed of the real system's random effects (default 0)")
      ->check(unsigned_64());

  ExportOptions ex;
  auto* e = app.add_subcommand("export", "Write a policy as dependency-free C source");
  e->add_option("--policy", ex.policy_path, "Policy file (hygipo-policy JSON)")->required();
  e->add_option("--format", ex.format, "Output language (c)");
  e->add_option("--out", ex.out_dir, "Output directory (default .)");
  e->add_option("--name", ex.name, "C identifier prefix and file name (default hygipo_policy)");
  e->add_option("--precision", ex.precision, "double or float (microcontrollers without an FPU for doubles)");
  e->add_flag("--force", ex.force, "Overwrite existing files");

  ServeOptions sv;
  auto* sub_serve = app.add_subcommand(
      "serve", "Serve the built-in real system over the hygipo-rollout protocol (stdin/stdout)");
  sub_serve->add_option("--config", sv.config_path, "Config file of the system (default: spec)");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::string message = e.what();
    // CLI11 prefixes errors of hidden options with their (empty) name: drop the bare ": ".
    if (message.rfind(": ", 0) == 0) message.erase(0, 2);
    std::cerr << "hygipo: error: " << message << " (run 'hygipo " <<
        (app.get_subcommands().empty() ? "" : app.get_subcommands()[0]->get_name() + " ")
              << "--help')\n";
    return 2;
  }
  try {
    if (*t) return run_train_entry(train);
    if (*r) return run_rollout(ro);
    if (*e) return run_export(ex);
    if (*sub_serve) return run_serve(sv);
  } catch (const hygipo::InputError& e) {
    std::cerr << "hygipo: error: " << e.what() << "\n";
    return 2;
  } catch (const hygipo::RealSystemError& e) {
    std::cerr << "hygipo: error: " << e.what() << "\n";
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "hygipo: internal error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
