// Seeded random mutation fuzzer for the readers of everything a user (or a corrupted disk) can
// hand hygipo: JSON text (parse_json_text), policy files (policy_from_json + MlpPolicy),
// configs (quad::config_from_json) and checkpoints (io::trial_state_from_json).
//
// The contract under test: a reader either accepts its input or throws InputError. Any other
// exception is a failure; a crash or sanitizer report ends the process, and the input that
// caused it is left in --crash-dir (written from the signal / sanitizer death callback).
//
//   hygipo_fuzz_readers --reader json|policy|config|checkpoint [--seconds S] [--iterations N]
//                       [--seed K] [--crash-dir DIR]
//   hygipo_fuzz_readers --reader R --replay FILE       # rerun one saved input
//
// Iteration i draws its mutations from Rng(seed, i) alone, so a run is reproducible for a
// fixed iteration count; the time budget only bounds how many iterations run.
#include <fcntl.h>
#include <unistd.h>

#include <chrono>
#include <csignal>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <limits>
#include <iostream>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "hygipo/policy_file.hpp"
#include "hygipo/run_output.hpp"
#include "hygipo/experiment.hpp"
#include "hygipo/io.hpp"
#include "hygipo/mlp_policy.hpp"
#include "hygipo/quadcopter/benchmark.hpp"
#include "hygipo/rng.hpp"

#if defined(__SANITIZE_ADDRESS__)
#include <sanitizer/common_interface_defs.h>
#endif

namespace {
using namespace hygipo;
using json = nlohmann::json;
namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------------
// Crash capture: the input under test is kept in a buffer that a signal handler (or the
// sanitizer's death callback) writes to a file with async-signal-safe calls only.

std::string g_current_input;
char g_crash_path[4096] = {0};

void save_current_input() {
  if (g_crash_path[0] == 0) return;
  const int fd = ::open(g_crash_path, O_WRONLY | O_CREAT | O_TRUNC, 0644);
  if (fd < 0) return;
  const char* p = g_current_input.data();
  size_t left = g_current_input.size();
  while (left > 0) {
    const ssize_t n = ::write(fd, p, left);
    if (n <= 0) break;
    p += n;
    left -= static_cast<size_t>(n);
  }
  ::close(fd);
}

extern "C" void on_fatal_signal(int sig) {
  save_current_input();
  static const char msg[] = "hygipo_fuzz_readers: fatal signal; input saved to the crash file\n";
  [[maybe_unused]] const ssize_t n = ::write(2, msg, sizeof msg - 1);
  std::signal(sig, SIG_DFL);
  std::raise(sig);
}

void install_crash_capture(const std::string& path) {
  std::strncpy(g_crash_path, path.c_str(), sizeof g_crash_path - 1);
  for (int sig : {SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT}) std::signal(sig, on_fatal_signal);
#if defined(__SANITIZE_ADDRESS__)
  __sanitizer_set_death_callback(save_current_input);
#endif
}

// ---------------------------------------------------------------------------------------------
// Seeds: valid documents of each kind, so mutations start close to what the readers accept.

std::string read_file(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

std::vector<std::string> policy_seeds() {
  const MlpPolicy paper({21, 32, 32, 3}, 18, 18, {0, 1, 2});
  Rng rng(3, 0);
  const MlpPolicy small({4, 2, 1}, 3, 3, {2});
  Rng rng2(4, 0);
  return {policy_to_json(paper, paper.initial_parameters(rng)).dump(),
          policy_to_json(small, small.initial_parameters(rng2)).dump(2)};
}

std::vector<std::string> config_seeds() {
  const fs::path configs = fs::path(HYGIPO_SOURCE_DIR) / "configs";
  return {read_file(configs / "paper_sim.json"), read_file(configs / "paper_hardware.json"),
          quad::config_to_json(quad::BenchmarkConfig{}).dump(1)};
}

/// A checkpoint before any update and one after an update of a small problem (so the replay
/// memory, previous θ and history are populated).
std::vector<std::string> checkpoint_seeds() {
  quad::BenchmarkConfig cfg;
  cfg.task.horizon = 20;
  cfg.trial.updates = 1;
  cfg.trial.batch_size = 2;
  cfg.trial.test_references = 2;
  cfg.trial.threads = 1;
  cfg.learner.threads = 1;
  cfg.hidden_layers = {4};
  const quad::Benchmark bench = quad::make_benchmark(cfg);
  TrialState s = initial_trial_state(0, 5, *bench.policy, *bench.test_waypoints,
                                     cfg.trial.test_references, cfg.learner.trust_region);
  std::vector<std::string> seeds{io::trial_state_to_json(s).dump()};
  TrialRunner runner(bench.nominal, bench.policy, bench.real, bench.task, bench.waypoints,
                     cfg.learner, cfg.trial);
  runner.run(s, [](const TrialState&, const std::vector<Trajectory>&) {});
  seeds.push_back(io::trial_state_to_json(s).dump());
  return seeds;
}

// ---------------------------------------------------------------------------------------------
// Mutations.

using Random = std::mt19937_64;

size_t below(Random& r, size_t n) { return n == 0 ? 0 : std::uniform_int_distribution<size_t>(0, n - 1)(r); }
bool chance(Random& r, double p) { return std::uniform_real_distribution<double>(0, 1)(r) < p; }

/// Values that sit on the edges readers get wrong: int/uint64 boundaries, wrap-around
/// candidates, non-finite-looking strings, empty containers, huge and tiny doubles.
json hostile_value(Random& r) {
  static const std::vector<json> values = {
      0, -1, 1, 2, 3, 21, 1000, 1001, 100000, 100001, 1073741824, 1073741825, 2147483647,
      2147483648LL, -2147483648LL, 4294967295LL, 4294967296LL, 4294967317LL,
      9223372036854775807LL, std::numeric_limits<long long>::min(), 18446744073709551615ULL,
      1e308, -1e308, 5e-324, 1e-300, 0.5, -0.0, 1.5, 1e12, 1e13, "", "x", "nan", "inf", "-inf",
      "1", "true", nullptr, true, false, json::array(), json::object(), json::array({json::array()}),
      json::array({1, 2}), json::array({0.5, 0.5, 0.5}), json::array({"a", "b"}),
      json::object({{"x", 1}})};
  return values[below(r, values.size())];
}

/// Text snippets spliced into the raw document (the tree mutations cannot produce these).
const std::vector<std::string>& hostile_tokens() {
  static const std::vector<std::string> tokens = {
      "1e999", "-1e999", "1e-999", "4294967317", "18446744073709551616", "-9223372036854775809",
      "99999999999999999999", "NaN", "Infinity", "-0", "0x10", "01", "1.", ".5", "\"\\u0000\"",
      "\"\\ud800\"", "\"\xff\xfe\"", "null", "[]", "{}", "[[[[", "]]]]", "}", "{", ",", ":",
      "\"theta\": [],", "\"layers\": [1],", "\"trials\": 5,", "\"version\": 1,"};
  return tokens;
}

/// Every node of j (pre-order), for picking one uniformly.
void collect(json& j, std::vector<json*>& out) {
  out.push_back(&j);
  if (j.is_structured())
    for (auto& child : j) collect(child, out);
}

void mutate_tree(json& root, Random& r) {
  std::vector<json*> nodes;
  collect(root, nodes);
  json& node = *nodes[below(r, nodes.size())];
  switch (below(r, 7)) {
    case 0:  // replace with an edge value
      node = hostile_value(r);
      break;
    case 1:  // replace with a copy of another subtree (right shape, wrong place)
      node = json(*nodes[below(r, nodes.size())]);
      break;
    case 2:  // drop a key or an element
      if (node.is_object() && !node.empty()) {
        auto it = node.begin();
        std::advance(it, static_cast<long>(below(r, node.size())));
        node.erase(it.key());
      } else if (node.is_array() && !node.empty()) {
        node.erase(below(r, node.size()));
      }
      break;
    case 3:  // shorten an array
      if (node.is_array() && !node.empty()) {
        const size_t keep = below(r, node.size());
        json shorter = json::array();
        for (size_t i = 0; i < keep; ++i) shorter.push_back(node[i]);
        node = std::move(shorter);
      }
      break;
    case 4:  // lengthen an array by repeating its entries
      if (node.is_array() && !node.empty()) {
        const size_t extra = 1 + below(r, 2 * node.size() + 1);
        for (size_t i = 0; i < extra; ++i) node.push_back(json(node[i % node.size()]));
      }
      break;
    case 5:  // add an unknown key
      if (node.is_object()) node["fuzz_" + std::to_string(below(r, 100))] = hostile_value(r);
      break;
    case 6:  // scale a number (sign flips, overflow towards inf, rounding of integers)
      if (node.is_number()) {
        static const double factors[] = {-1.0, 0.0, 1e300, 1e-300, 1.5, 2.0, 1e9};
        node = node.get<double>() * factors[below(r, std::size(factors))];
      }
      break;
  }
}

void mutate_text(std::string& text, Random& r) {
  const size_t pos = below(r, text.size() + 1);
  switch (below(r, 6)) {
    case 0:  // overwrite a byte
      if (!text.empty()) text[below(r, text.size())] = static_cast<char>(below(r, 256));
      break;
    case 1:  // delete a span
      text.erase(pos, 1 + below(r, 16));
      break;
    case 2:  // duplicate a span
      if (!text.empty()) {
        const size_t from = below(r, text.size());
        text.insert(pos, text.substr(from, 1 + below(r, 64)));
      }
      break;
    case 3:  // splice in a token
      text.insert(pos, hostile_tokens()[below(r, hostile_tokens().size())]);
      break;
    case 4:  // truncate
      text.resize(pos);
      break;
    case 5: {  // repeat a key: "k": → "k": 0, "k":
      const size_t quote = text.find("\":", pos);
      const size_t open = quote == std::string::npos ? quote : text.rfind('"', quote - 1);
      if (open != std::string::npos) {
        const std::string key = text.substr(open, quote - open + 2);
        text.insert(open, key + " 0, ");
      }
      break;
    }
  }
}

std::string mutant(const std::vector<std::string>& seeds, const std::vector<json>& trees,
                   std::uint64_t seed, std::uint64_t iteration) {
  Random r(seed * 0x9E3779B97F4A7C15ULL + iteration);
  const size_t which = below(r, seeds.size());
  std::string text;
  if (chance(r, 0.75)) {
    json tree = trees[which];
    const size_t n = 1 + below(r, 4);
    for (size_t i = 0; i < n; ++i) mutate_tree(tree, r);
    text = chance(r, 0.5) ? tree.dump() : tree.dump(1);
    if (chance(r, 0.3)) mutate_text(text, r);
  } else {
    text = seeds[which];
    const size_t n = 1 + below(r, 3);
    for (size_t i = 0; i < n; ++i) mutate_text(text, r);
  }
  return text;
}

// ---------------------------------------------------------------------------------------------
// Readers under test: each parses the text and runs one reader; InputError is a pass.

void read_policy(const std::string& text) {
  const PolicyFile pf = policy_from_json(parse_json_text(text, "fuzz policy"), "fuzz policy");
  // A policy that reads is usable: build it and evaluate it once at zero.
  std::vector<int> refs = pf.reference_inputs.empty() ? std::vector<int>{0, 1, 2}
                                                      : pf.reference_inputs;
  const int state_dim = pf.layers.front() - static_cast<int>(refs.size());
  if (state_dim <= 0) return;
  // In use the reference dimension is the benchmark's (18); a file naming a far larger index
  // is refused there by the MlpPolicy constructor, so only plausible ones are built here.
  int reference_dim = 1;
  for (int i : refs) {
    if (i >= 1000) return;
    reference_dim = std::max(reference_dim, i + 1);
  }
  const MlpPolicy policy(pf.layers, state_dim, reference_dim, refs);
  auto data = policy.make_data();
  Vector u(policy.output_dim());
  policy.evaluate(Vector::Zero(state_dim), Vector::Zero(reference_dim), pf.theta, *data, u);
}

void read_config(const std::string& text) {
  quad::config_from_json(parse_json_text(text, "fuzz config"), "fuzz config");
}

void read_checkpoint(const std::string& text) {
  io::trial_state_from_json(parse_json_text(text, "fuzz checkpoint"), "fuzz checkpoint");
}

struct Target {
  std::function<std::vector<std::string>()> seeds;
  std::function<void(const std::string&)> read;
};

std::map<std::string, Target> targets() {
  return {
      {"json",
       {[] {
          auto s = policy_seeds();
          for (auto& c : config_seeds()) s.push_back(c);
          return s;
        },
        [](const std::string& t) { parse_json_text(t, "fuzz json"); }}},
      {"policy", {policy_seeds, read_policy}},
      {"config", {config_seeds, read_config}},
      {"checkpoint", {checkpoint_seeds, read_checkpoint}},
  };
}

std::uint64_t g_accepted = 0;  // inputs the reader accepted (the rest were InputErrors)

/// "" if the reader accepted the input or threw InputError, else what went wrong.
std::string run_one(const Target& target, const std::string& text) {
  g_current_input = text;
  try {
    target.read(text);
    ++g_accepted;
  } catch (const InputError&) {
  } catch (const std::exception& e) {
    return std::string("exception (not InputError): ") + e.what();
  } catch (...) {
    return "unknown exception";
  }
  return "";
}

int usage() {
  std::cerr << "usage: hygipo_fuzz_readers --reader json|policy|config|checkpoint [--seconds S] "
               "[--iterations N] [--seed K] [--crash-dir DIR] [--replay FILE]\n";
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  std::string reader, crash_dir = "fuzz_failures", replay;
  double seconds = 5;
  std::uint64_t iterations = UINT64_MAX, seed = 1;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string flag = argv[i], value = argv[i + 1];
    if (flag == "--reader") reader = value;
    else if (flag == "--seconds") seconds = std::stod(value);
    else if (flag == "--iterations") iterations = std::stoull(value);
    else if (flag == "--seed") seed = std::stoull(value);
    else if (flag == "--crash-dir") crash_dir = value;
    else if (flag == "--replay") replay = value;
    else return usage();
  }
  const auto all = targets();
  if (!all.count(reader) || argc % 2 == 0) return usage();
  const Target& target = all.at(reader);

  if (!replay.empty()) {
    const std::string problem = run_one(target, read_file(replay));
    std::cout << (problem.empty() ? "ok (accepted or InputError)" : problem) << "\n";
    return problem.empty() ? 0 : 1;
  }

  fs::create_directories(crash_dir);
  install_crash_capture((fs::path(crash_dir) / (reader + "-crash.json")).string());
  const std::vector<std::string> seeds = target.seeds();
  std::vector<json> trees;
  for (const auto& s : seeds) trees.push_back(json::parse(s));
  for (const auto& s : seeds) {
    const std::string problem = run_one(target, s);
    if (!problem.empty()) {
      std::cerr << "seed document rejected: " << problem << "\n";
      return 1;
    }
  }

  g_accepted = 0;
  // One saved input per distinct failure message (the first 120 characters).
  std::map<std::string, std::uint64_t> failures;
  std::uint64_t done = 0;
  const auto start = std::chrono::steady_clock::now();
  const auto elapsed = [&] {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  };
  double slowest = 0;
  std::uint64_t slowest_iteration = 0;
  for (; done < iterations && elapsed() < seconds; ++done) {
    const double before = elapsed();
    const std::string text = mutant(seeds, trees, seed, done);
    const std::string problem = run_one(target, text);
    if (elapsed() - before > slowest) {
      slowest = elapsed() - before;
      slowest_iteration = done;
    }
    if (problem.empty()) continue;
    const std::string key = problem.substr(0, 120);
    if (failures.count(key)) continue;
    failures[key] = done;
    const fs::path saved = fs::path(crash_dir) / (reader + "-" + std::to_string(done) + ".json");
    std::ofstream(saved, std::ios::binary) << text;
    std::cerr << "FAIL iteration " << done << ": " << problem << " (input: " << saved.string()
              << ")\n";
  }
  std::cout << "fuzz " << reader << ": " << done << " inputs (" << g_accepted
            << " accepted, the rest refused with InputError) in " << elapsed() << " s (seed "
            << seed << "), slowest " << slowest << " s (iteration " << slowest_iteration << "), "
            << failures.size() << " distinct failures\n";
  return failures.empty() ? 0 : 1;
}
