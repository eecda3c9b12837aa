// The output directory of `hygipo train`: claiming it for one process, the memory check done
// before anything is written, and the message printed when the run is interrupted by a signal.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace hygipo::app {

/// An output directory held by this process: created if missing and locked with flock(2) on
/// the directory itself for as long as the object lives (the lock is released by the kernel
/// when the process dies, so kill -9 never leaves a stale lock). Two processes can never both
/// hold it: the second one's claim is refused with a message naming the directory.
class RunDirectory {
 public:
  /// Claims `dir` for a new run: creates it (and its parents) or accepts an existing empty
  /// directory, locks it and checks — under the lock — that it is still empty, so of two
  /// concurrent `train --out DIR` at most one proceeds. OutputError if it cannot be created,
  /// InputError if another process holds it or it is not empty.
  static RunDirectory claim_new(const std::string& dir);
  /// Locks the existing run directory `dir` for `--resume`.
  static RunDirectory claim_existing(const std::string& dir);

  RunDirectory(RunDirectory&& other) noexcept;
  RunDirectory& operator=(RunDirectory&&) = delete;
  RunDirectory(const RunDirectory&) = delete;
  ~RunDirectory();

  /// Removes the directory again if this claim created it and it holds nothing but files
  /// listed in `own_files` (a new run that failed before its first record: no output directory
  /// is left behind). Otherwise does nothing.
  void abandon(const std::vector<std::string>& own_files);

 private:
  RunDirectory(std::string dir, int fd, bool created) : dir_(std::move(dir)), fd_(fd), created_(created) {}
  std::string dir_;
  int fd_ = -1;
  bool created_ = false;
};

/// Bytes the learner allocates for a policy with `parameters` parameters (k): the update keeps
/// kDenseMatricesPerUpdate k × k matrices (the model Hessian H, the output metric G, the QP
/// Hessian H + damping, its Cholesky factor, the QP's Gram/null-space work, and H⁻¹, which
/// the QP forms when its range-space steps pay for it) and `sensitivity_rows` rows of k
/// entries (the lifted sensitivities M_θ of the cost, constraint and input rows of every
/// rollout of a batch, and the weighted cost rows). For the default network (k = 1859,
/// batch 4, horizon 400) this is 434 MB.
inline constexpr int kDenseMatricesPerUpdate = 6;
double learner_memory_bytes(std::int64_t parameters, std::int64_t sensitivity_rows);
/// The machine's physical memory in bytes (`HYGIPO_MEMORY_LIMIT_BYTES` in the environment
/// replaces it); 0 when unknown.
double memory_available_bytes();
/// Refuses (InputError naming policy.hidden_layers, the parameter count and the memory
/// needed) a network whose learner would not fit into the machine's physical memory.
/// `HYGIPO_MEMORY_LIMIT_BYTES` in the environment replaces the physical memory (tests).
void check_learner_fits_memory(std::int64_t parameters, std::int64_t sensitivity_rows,
                               const std::vector<int>& hidden_layers);

/// A shell word for `s`: unchanged if it has only safe characters, else single-quoted.
std::string shell_quote(const std::string& s);

/// SIGINT/SIGTERM during `train`: the handler writes the prepared status line (where the run
/// stands, where its state is saved, the exact resume command) with write(2) and ends the
/// process with _exit(128 + signal) — 130 for SIGINT, 143 for SIGTERM. Everything it needs is
/// prepared outside the handler by set_interrupt_message; it only reads it (async-signal-safe).
void install_interrupt_handlers();
void set_interrupt_message(const std::string& message);
/// Restores the default dispositions (the run is over).
void remove_interrupt_handlers();

}  // namespace hygipo::app
