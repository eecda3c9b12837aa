// Basic linear-algebra aliases and the measured trajectory record shared by every component.
#pragma once

#include <Eigen/Core>
#include <stdexcept>
#include <string>

namespace hygipo {

using Vector = Eigen::VectorXd;
using Matrix = Eigen::MatrixXd;
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Index = Eigen::Index;

/// Error for bad user input at a boundary (config, CLI, files, protocol): the message says what is
/// wrong and how to fix it. The tool maps it to exit code 2.
class InputError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The real system cannot deliver rollouts any more (e.g. an external process that failed after
/// every allowed restart): the trial cannot continue. The message says what failed and how to
/// fix it; the tool saves nothing new (the last checkpoint stays valid) and exits 1.
class RealSystemError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// A settings struct's validate() found a field breaking a rule. `key` is the field's name
/// within its struct (e.g. "min_radius"); the layer that read the settings knows where the
/// struct lives (a config section, a Python argument) and prefixes it.
class SettingError : public InputError {
 public:
  SettingError(std::string key, const std::string& rule)
      : InputError(key + " " + rule), key_(std::move(key)), rule_(rule) {}
  const std::string& key() const { return key_; }
  const std::string& rule() const { return rule_; }

 private:
  std::string key_, rule_;
};

/// One rollout: states x_0 … x_N (columns of `states`, n × (N+1)) and the inputs u_0 … u_{N-1}
/// applied over each step (columns of `inputs`, m × N), toward the reference `reference`.
struct Trajectory {
  Matrix states;
  Matrix inputs;
  Vector reference;
  /// Non-empty when the real system could not deliver this rollout (an external process that
  /// crashed, hung or answered garbage): the trajectory is not used, and it is not a divergence.
  std::string failure;

  Index horizon() const { return inputs.cols(); }
  /// True when every state and input entry is finite.
  bool is_finite() const { return states.allFinite() && inputs.allFinite(); }
};

}  // namespace hygipo
