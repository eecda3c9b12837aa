// A real system that is another process: the learner sends each rollout request as one JSON
// line on the process's stdin and reads one JSON line back from its stdout (protocol
// "hygipo-rollout", version 1, docs/protocol.md). A process that crashes, hangs past the
// timeout or answers garbage costs only that rollout: it comes back marked failed (never used
// for learning), the process is killed and restarted for the next request.
#pragma once

#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "hygipo/interfaces.hpp"

namespace hygipo {

class ExternalSystem final : public RealSystem {
 public:
  /// `command`: argv of the process (found on PATH if not a path). `policy_document(θ)`: the
  /// policy as the JSON the process expects (a hygipo-policy document). `timeout_seconds`:
  /// longest wait for one reply (including the process start). `request_extras`: keys added
  /// to every request, e.g. {"command_limit": L}, where the learner's model clamps commands,
  /// so that the process can refuse to fly if it clamps elsewhere (docs/protocol.md).
  ExternalSystem(std::vector<std::string> command, double timeout_seconds,
                 std::function<nlohmann::json(const Vector&)> policy_document, int state_dim,
                 int input_dim, nlohmann::json request_extras = nlohmann::json::object());
  ~ExternalSystem() override;

  Trajectory rollout(const Policy& policy, const Vector& theta, const Vector& x0,
                     const Vector& ref, int horizon) const override;
  Trajectory rollout_seeded(const Policy& policy, const Vector& theta, const Vector& x0,
                            const Vector& ref, int horizon, std::uint64_t seed) const override;
  bool concurrent_rollouts() const override { return false; }

 private:
  struct Process;
  std::vector<std::string> command_;
  double timeout_;
  std::function<nlohmann::json(const Vector&)> policy_document_;
  int n_, m_;
  nlohmann::json request_extras_;
  mutable std::unique_ptr<Process> process_;
  mutable std::mutex mutex_;
  mutable long long next_id_ = 1;
};

}  // namespace hygipo
