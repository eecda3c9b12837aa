#include <cmath>

#include "hygipo/interfaces.hpp"

namespace hygipo {

namespace {
void require_size(const Vector& v, int n, const std::string& name) {
  if (v.size() != n)
    throw InputError("task: " + name + " has " + std::to_string(v.size()) + " entries, needs " +
                     std::to_string(n));
}
void require_bounds(const Vector& lo, const Vector& hi, const std::string& name) {
  for (Index i = 0; i < lo.size(); ++i)
    if (!(lo[i] < hi[i]))
      throw InputError("task: " + name + " lower bound must be below upper bound at index " +
                       std::to_string(i));
}
}  // namespace

void TaskSpec::validate(int n, int m) const {
  if (horizon < 1) throw InputError("task: horizon must be at least 1 step");
  require_size(initial_state, n, "initial_state");
  require_size(running_weight, n, "running_weight");
  require_size(terminal_weight, n, "terminal_weight");
  require_size(state_lower, n, "state_lower");
  require_size(state_upper, n, "state_upper");
  require_size(input_lower, m, "input_lower");
  require_size(input_upper, m, "input_upper");
  if (!initial_state.allFinite()) throw InputError("task: initial_state must be finite");
  if ((running_weight.array() < 0).any() || (terminal_weight.array() < 0).any() ||
      !running_weight.allFinite() || !terminal_weight.allFinite())
    throw InputError("task: cost weights must be finite and non-negative");
  if ((running_weight.array() + terminal_weight.array()).sum() <= 0)
    throw InputError("task: at least one cost weight must be positive");
  require_bounds(state_lower, state_upper, "state");
  require_bounds(input_lower, input_upper, "input");
}

double TaskSpec::cost(const Trajectory& traj) const {
  double J = 0;
  const Index N = traj.horizon();
  for (Index t = 0; t < N; ++t)
    J += (running_weight.array() * (traj.states.col(t) - traj.reference).array().square()).sum();
  J += (terminal_weight.array() * (traj.states.col(N) - traj.reference).array().square()).sum();
  return J;
}

double TaskSpec::terminal_error(const Trajectory& traj) const {
  double s = 0;
  const Index N = traj.horizon();
  for (Index i = 0; i < terminal_weight.size(); ++i)
    if (terminal_weight[i] > 0) s += std::pow(traj.states(i, N) - traj.reference[i], 2);
  return std::sqrt(s);
}

std::vector<int> TaskSpec::cost_components() const {
  std::vector<int> idx;
  for (Index i = 0; i < running_weight.size(); ++i)
    if (running_weight[i] > 0 || terminal_weight[i] > 0) idx.push_back(static_cast<int>(i));
  return idx;
}

std::vector<int> TaskSpec::constrained_states() const {
  std::vector<int> idx;
  for (Index i = 0; i < state_lower.size(); ++i)
    if (std::isfinite(state_lower[i]) || std::isfinite(state_upper[i]))
      idx.push_back(static_cast<int>(i));
  return idx;
}

std::vector<int> TaskSpec::constrained_inputs() const {
  std::vector<int> idx;
  for (Index i = 0; i < input_lower.size(); ++i)
    if (std::isfinite(input_lower[i]) || std::isfinite(input_upper[i]))
      idx.push_back(static_cast<int>(i));
  return idx;
}

BoxReferenceSampler::BoxReferenceSampler(Vector lower, Vector upper)
    : lower_(std::move(lower)), upper_(std::move(upper)) {
  if (lower_.size() != upper_.size())
    throw InputError("reference box: lower and upper sizes differ");
  if ((lower_.array() > upper_.array()).any())
    throw InputError("reference box: lower must not exceed upper");
}

std::vector<Vector> BoxReferenceSampler::spread() const {
  std::vector<Index> free;
  for (Index i = 0; i < lower_.size(); ++i)
    if (lower_[i] < upper_[i]) free.push_back(i);
  std::vector<Vector> points{0.5 * (lower_ + upper_)};
  if (free.size() > 10) return points;  // 2^k corners would be too many
  for (std::size_t mask = 0; mask < (std::size_t{1} << free.size()); ++mask) {
    Vector r = lower_;
    for (std::size_t b = 0; b < free.size(); ++b)
      if (mask & (std::size_t{1} << b)) r[free[b]] = upper_[free[b]];
    points.push_back(std::move(r));
  }
  return points;
}

Vector BoxReferenceSampler::sample(Rng& rng) const {
  Vector r(lower_.size());
  for (Index i = 0; i < r.size(); ++i)
    r[i] = lower_[i] == upper_[i] ? lower_[i] : rng.uniform(lower_[i], upper_[i]);
  return r;
}

}  // namespace hygipo
