// A real system that is another process: the learner sends each rollout request as one JSON
// line on the process's stdin and reads one JSON line back from its stdout (protocol
// "hygipo-rollout", version 1, docs/protocol.md). A process that crashes, hangs past the
// timeout or answers garbage costs only that rollout: it comes back marked failed (never used
// for learning), the process is stopped and restarted for the next request; after
// `max_restarts` restarts in a row without one good reply the rollout throws RealSystemError.
#pragma once

#include <condition_variable>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "hygipo/interfaces.hpp"
#include "hygipo/settings_fields.hpp"

namespace hygipo {

/// How the external processes are started, supervised and stopped (config section `real`).
struct ExternalProcessOptions {
  /// s added to `timeout_seconds` for the first reply after a (re)start: process start, imports,
  /// JIT compilation.
  double startup_timeout_seconds = 60.0;
  /// Directory the process starts in ("": the learner's); a relative `command[0]` is found from it.
  std::string working_directory;
  /// Restarts of a process in a row, each after a failure (crash, hang, garbage, …) with no good
  /// reply between them, after which the next such failure stops the run.
  int max_restarts = 3;
  /// s the learner waits for a process to exit after the shutdown request (and again after
  /// SIGTERM) before escalating to SIGTERM (then SIGKILL).
  double shutdown_seconds = 5.0;
  /// Processes started from `command` and used in parallel (each serves one request at a time).
  int processes = 1;
};

/// The rows of ExternalProcessOptions (composed under "real." by the quadcopter config).
const SettingTable<ExternalProcessOptions>& external_process_fields();

class ExternalSystem final : public RealSystem {
 public:
  /// `command`: argv of the process (found on PATH if not a path). `policy_document(θ)`: the
  /// policy as the JSON the process expects (a hygipo-policy document). `timeout_seconds`:
  /// longest wait for one reply (plus options.startup_timeout_seconds after a start).
  /// `request_extras`: keys added to every request, e.g. {"command_limit": L, "controller": …},
  /// what the learner's model assumes about the system, so that the process can refuse to fly
  /// if it differs (docs/protocol.md).
  ExternalSystem(std::vector<std::string> command, double timeout_seconds,
                 std::function<nlohmann::json(const Vector&)> policy_document, int state_dim,
                 int input_dim, nlohmann::json request_extras = nlohmann::json::object(),
                 ExternalProcessOptions options = {});
  /// Sends every running process the shutdown request, waits, then SIGTERM, waits, SIGKILL.
  ~ExternalSystem() override;

  Trajectory rollout(const Policy& policy, const Vector& theta, const Vector& x0,
                     const Vector& ref, int horizon) const override;
  Trajectory rollout_seeded(const Policy& policy, const Vector& theta, const Vector& x0,
                            const Vector& ref, int horizon, std::uint64_t seed) const override;
  /// Requests run in parallel only with several processes; the result of a request depends on
  /// its seed only, so the outcome does not depend on which process served it.
  bool concurrent_rollouts() const override { return options_.processes > 1; }

 private:
  struct Process;
  struct Slot {
    std::unique_ptr<Process> process;
    bool answered = false;     ///< the running process has sent a reply since its start
    int failures_in_a_row = 0; ///< stops (each followed by a restart) since the last good reply
    bool busy = false;
  };
  Trajectory request(Slot& slot, const Vector& theta, const Vector& x0, const Vector& ref,
                     int horizon, std::uint64_t seed, long long id) const;
  std::vector<std::string> command_;
  double timeout_;
  std::function<nlohmann::json(const Vector&)> policy_document_;
  int n_, m_;
  nlohmann::json request_extras_;
  ExternalProcessOptions options_;
  mutable std::vector<Slot> slots_;
  mutable std::mutex mutex_;  ///< guards the slots' busy flags and next_id_
  mutable std::condition_variable slot_free_;
  mutable long long next_id_ = 1;
};

}  // namespace hygipo
