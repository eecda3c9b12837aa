// The four abstractions of HyGIPO (paper Sec. III): nominal model f_A, parameterized policy h,
// real system f_R, and the task (cost, constraints, start, horizon). The core knows nothing else
// about the application.
#pragma once

#include <memory>
#include <vector>

#include "hygipo/rng.hpp"
#include "hygipo/types.hpp"

namespace hygipo {

/// Discrete-time nominal model x_{t+1} = f_A(x_t, u_t) with its Jacobians.
class NominalModel {
 public:
  virtual ~NominalModel() = default;
  virtual int state_dim() const = 0;
  virtual int input_dim() const = 0;
  /// x_next = f(x, u).
  virtual void step(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                    Eigen::Ref<Vector> x_next) const = 0;
  /// x_next = f(x, u), A = ∂f/∂x (n × n), B = ∂f/∂u (n × m).
  virtual void linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                         Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                         Eigen::Ref<Matrix> B) const = 0;
};

/// Per-thread scratch memory of a policy (Pinocchio's model/data split): the policy is const and
/// shareable, its data is created once per thread and reused so evaluation does not allocate.
class PolicyData {
 public:
  virtual ~PolicyData() = default;
};

/// u = h(x, x_ref; θ) with θ ∈ R^k a flat parameter vector.
class Policy {
 public:
  virtual ~Policy() = default;
  virtual int state_dim() const = 0;
  virtual int reference_dim() const = 0;
  virtual int output_dim() const = 0;
  virtual int num_params() const = 0;
  virtual std::unique_ptr<PolicyData> make_data() const = 0;
  /// Draws initial parameters from the policy's default distribution.
  virtual Vector initial_parameters(Rng& rng) const = 0;
  virtual void evaluate(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& ref,
                        const Vector& theta, PolicyData& data, Eigen::Ref<Vector> u) const = 0;
  /// u and its Jacobians ∂h/∂x (m × n) and ∂h/∂θ (m × k).
  virtual void jacobians(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& ref,
                         const Vector& theta, PolicyData& data, Eigen::Ref<Vector> u,
                         Eigen::Ref<Matrix> du_dx, Eigen::Ref<Matrix> du_dtheta) const = 0;
};

/// The system whose rollouts are expensive: it runs the policy from x0 toward `ref` for
/// `horizon` steps and returns what was measured. A simulator, a hardware bridge or an external
/// process. A rollout may come back non-finite (diverged); the learner handles that.
class RealSystem {
 public:
  virtual ~RealSystem() = default;
  virtual Trajectory rollout(const Policy& policy, const Vector& theta, const Vector& x0,
                             const Vector& ref, int horizon) const = 0;
  /// A rollout whose random effects (noise, start scatter, …) are drawn from `seed`, so that
  /// runs are reproducible and resumable. Deterministic systems ignore the seed.
  virtual Trajectory rollout_seeded(const Policy& policy, const Vector& theta, const Vector& x0,
                                    const Vector& ref, int horizon, std::uint64_t /*seed*/) const {
    return rollout(policy, theta, x0, ref, horizon);
  }
  /// Whether rollout() may be called from several threads at once.
  virtual bool concurrent_rollouts() const { return true; }
};

/// The learning task: cost (12) with diagonal weights, box constraints on states and inputs,
/// start state and horizon. Infinite bounds mean "unconstrained".
struct TaskSpec {
  int horizon = 0;            ///< N, number of steps.
  Vector initial_state;       ///< x_0 of every rollout (n).
  Vector running_weight;      ///< diag Q (n): weight of (x_t − x_ref) for t = 1 … N−1.
  Vector terminal_weight;     ///< diag P (n): weight of (x_N − x_ref).
  Vector state_lower, state_upper;  ///< Bounds on x_1 … x_N (n each, ±inf = none).
  Vector input_lower, input_upper;  ///< Bounds on u_0 … u_{N−1} (m each, ±inf = none).

  /// Throws InputError naming the violated rule.
  void validate(int state_dim, int input_dim) const;
  /// J = Σ_{t=0}^{N−1} (x_t − r)ᵀQ(x_t − r) + (x_N − r)ᵀP(x_N − r) of a measured trajectory.
  double cost(const Trajectory& traj) const;
  /// |x_N − r| over the components with nonzero terminal weight (the terminal distance).
  double terminal_error(const Trajectory& traj) const;
  /// Indices of components with nonzero running or terminal weight.
  std::vector<int> cost_components() const;
  /// Indices of state components with a finite bound.
  std::vector<int> constrained_states() const;
  std::vector<int> constrained_inputs() const;
};

/// Draws the references (x_ref) of training and test rollouts.
class ReferenceSampler {
 public:
  virtual ~ReferenceSampler() = default;
  virtual Vector sample(Rng& rng) const = 0;
  /// A fixed set of references spread over the domain (no randomness), where the learner may
  /// regularize the policy away from the references it flew. Empty: none known.
  virtual std::vector<Vector> spread() const { return {}; }
};

/// x_ref uniform in the box [lower, upper] (components with lower == upper are fixed).
class BoxReferenceSampler final : public ReferenceSampler {
 public:
  BoxReferenceSampler(Vector lower, Vector upper);
  Vector sample(Rng& rng) const override;
  /// The centre and the corners of the box (over its non-degenerate components).
  std::vector<Vector> spread() const override;

 private:
  Vector lower_, upper_;
};

}  // namespace hygipo
