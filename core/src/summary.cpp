#include "hygipo/summary.hpp"

#include <array>
#include <utility>

namespace hygipo {

namespace {

template <class E, std::size_t N>
using NameTable = std::array<std::pair<E, std::string_view>, N>;

// The stable names written to CSV and checkpoints. Renaming one breaks old files.
constexpr NameTable<AttemptOutcome, 5> kAttemptNames{{
    {AttemptOutcome::Accepted, "accepted"},
    {AttemptOutcome::QpUnsolved, "qp_unsolved"},
    {AttemptOutcome::NoPredictedDecrease, "no_predicted_decrease"},
    {AttemptOutcome::RatioBelowAccept, "ratio_below_accept"},
    {AttemptOutcome::HybridViolatesConstraints, "hybrid_violates_constraints"},
}};
constexpr NameTable<UpdateOutcome, 8> kUpdateNames{{
    {UpdateOutcome::None, "none"},
    {UpdateOutcome::Accepted, "accepted"},
    {UpdateOutcome::Rejected, "rejected"},
    {UpdateOutcome::StepUndone, "step_undone"},
    {UpdateOutcome::FinalCheck, "final_check"},
    {UpdateOutcome::AllDiverged, "all_diverged"},
    {UpdateOutcome::NoUsableBatch, "no_usable_batch"},
    {UpdateOutcome::BaselineRefuted, "baseline_refuted"},
}};
constexpr NameTable<RealizedCheck, 4> kRealizedCheckNames{{
    {RealizedCheck::NotMade, "none"},
    {RealizedCheck::Passed, "passed"},
    {RealizedCheck::Increased, "increased"},
    {RealizedCheck::Diverged, "diverged"},
}};
constexpr NameTable<TrialTermination, 3> kTerminationNames{{
    {TrialTermination::Running, "running"},
    {TrialTermination::Completed, "completed"},
    {TrialTermination::ConsecutiveFailures, "consecutive_failures"},
}};

template <class E, std::size_t N>
std::string_view name_of(const NameTable<E, N>& table, E v) {
  for (const auto& [value, name] : table)
    if (value == v) return name;
  return "unknown";
}
template <class E, std::size_t N>
std::optional<E> value_of(const NameTable<E, N>& table, std::string_view name) {
  for (const auto& [value, n] : table)
    if (n == name) return value;
  return std::nullopt;
}

template <class E, std::size_t N>
std::string joined(const NameTable<E, N>& table) {
  std::string s;
  for (const auto& entry : table) s += (s.empty() ? "" : ", ") + std::string(entry.second);
  return s;
}

}  // namespace

const std::string& attempt_outcome_names() {
  static const std::string s = joined(kAttemptNames);
  return s;
}
const std::string& update_outcome_names() {
  static const std::string s = joined(kUpdateNames);
  return s;
}
const std::string& realized_check_names() {
  static const std::string s = joined(kRealizedCheckNames);
  return s;
}
const std::string& qp_status_names() {
  static const std::string s = [] {
    std::string out;
    for (QpStatus v : {QpStatus::Solved, QpStatus::MaxIterations, QpStatus::Infeasible,
                       QpStatus::NotFinite, QpStatus::Failed})
      out += (out.empty() ? "" : ", ") + to_string(v);
    return out;
  }();
  return s;
}

std::string_view to_string(AttemptOutcome v) { return name_of(kAttemptNames, v); }
std::string_view to_string(UpdateOutcome v) { return name_of(kUpdateNames, v); }
std::string_view to_string(RealizedCheck v) { return name_of(kRealizedCheckNames, v); }
std::string_view to_string(TrialTermination v) { return name_of(kTerminationNames, v); }
std::optional<AttemptOutcome> attempt_outcome_from(std::string_view n) { return value_of(kAttemptNames, n); }
std::optional<UpdateOutcome> update_outcome_from(std::string_view n) { return value_of(kUpdateNames, n); }
std::optional<RealizedCheck> realized_check_from(std::string_view n) {
  return value_of(kRealizedCheckNames, n);
}
std::optional<TrialTermination> trial_termination_from(std::string_view n) {
  return value_of(kTerminationNames, n);
}
std::optional<QpStatus> qp_status_from(std::string_view n) {
  // The names are owned by to_string(QpStatus) in qp.cpp.
  for (QpStatus s : {QpStatus::Solved, QpStatus::MaxIterations, QpStatus::Infeasible,
                     QpStatus::NotFinite, QpStatus::Failed})
    if (to_string(s) == n) return s;
  return std::nullopt;
}

const Attempt& UpdateSummary::final_attempt() const {
  static const Attempt none{};
  return attempts.empty() ? none : attempts.back();
}

int UpdateSummary::total_qp_iterations() const {
  int n = 0;
  for (const Attempt& a : attempts) n += a.qp_iterations;
  return n;
}

bool UpdateSummary::counts_as_failure() const {
  switch (outcome) {
    case UpdateOutcome::StepUndone:
    case UpdateOutcome::AllDiverged:
    case UpdateOutcome::NoUsableBatch:
      return true;
    case UpdateOutcome::Accepted:
    case UpdateOutcome::Rejected:
      return !attempts.empty() && attempts.back().qp_status != QpStatus::Solved;
    case UpdateOutcome::None:
    case UpdateOutcome::FinalCheck:
    case UpdateOutcome::BaselineRefuted:  // the loop's answer to a refuted step, not trouble
      return false;
  }
  return false;
}

void UpdateSummary::clear() {
  auto kept = std::move(attempts);
  kept.clear();
  *this = UpdateSummary{};
  attempts = std::move(kept);
}

}  // namespace hygipo
