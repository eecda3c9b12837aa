#include "hygipo/run_output.hpp"

#include <cmath>
#include <iomanip>
#include <limits>
#include <sstream>

namespace hygipo::io {

namespace {
const std::string& qp_status_of_final_attempt_doc() {
  static const std::string s = "QP status of the final attempt (" + qp_status_names() + ")";
  return s;
}
const std::string& realized_check_doc() {
  static const std::string s = "realized check of the previous update's step (" + realized_check_names() + ")";
  return s;
}
using nlohmann::json;
using M = IterationMetrics;
using A = Attempt;

// JSON has no NaN or infinity; they are stored as strings so checkpoints round-trip exactly.
json num(double x) {
  if (std::isnan(x)) return "nan";
  if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
  return x;
}

[[noreturn]] void bad(const std::string& source, const std::string& where, const std::string& what) {
  throw InputError("checkpoint " + source + ": " + where + " " + what +
                   "; restore the file from a backup or start a new run");
}

double to_num(const json& j, const std::string& source, const std::string& where) {
  if (j.is_string()) {
    const auto s = j.get<std::string>();
    if (s == "nan") return std::numeric_limits<double>::quiet_NaN();
    if (s == "inf") return std::numeric_limits<double>::infinity();
    if (s == "-inf") return -std::numeric_limits<double>::infinity();
  }
  if (!j.is_number()) bad(source, where, "must be a number (or \"nan\", \"inf\", \"-inf\")");
  return j.get<double>();
}

long long to_count(const json& j, const std::string& source, const std::string& where,
                   long long hi = std::numeric_limits<int>::max()) {
  if (!j.is_number_integer()) bad(source, where, "must be an integer");
  const auto v = j.is_number_unsigned() && j.get<std::uint64_t>() > static_cast<std::uint64_t>(hi)
                     ? hi + 1
                     : j.get<long long>();
  if (v < 0 || v > hi) bad(source, where, "must be in [0, " + std::to_string(hi) + "]");
  return v;
}

json vec(const Vector& v) {
  json a = json::array();
  for (Index i = 0; i < v.size(); ++i) a.push_back(num(v[i]));
  return a;
}
Vector to_vec(const json& j, const std::string& source, const std::string& where) {
  if (!j.is_array()) bad(source, where, "must be an array of numbers");
  Vector v(static_cast<Index>(j.size()));
  for (Index i = 0; i < v.size(); ++i)
    v[i] = to_num(j[static_cast<size_t>(i)], source, where + "[" + std::to_string(i) + "]");
  return v;
}
Vector to_finite_vec(const json& j, const std::string& source, const std::string& where) {
  Vector v = to_vec(j, source, where);
  if (!v.allFinite()) bad(source, where, "must hold finite numbers only");
  return v;
}

// Field accessors. The enums are stored by their stable names.
template <class E>
E enum_from(const FieldValue& v, std::optional<E> (*parse)(std::string_view)) {
  const auto& name = std::get<std::string>(v);
  const std::optional<E> e = parse(name);
  if (!e) throw InputError("unknown name \"" + name + "\"");
  return *e;
}
FieldValue real(double x) { return x; }
FieldValue count(long long x) { return x; }
int as_int(const FieldValue& v) { return static_cast<int>(std::get<long long>(v)); }
double as_real(const FieldValue& v) { return std::get<double>(v); }

const Attempt& fin(const M& m) { return m.update_summary.final_attempt(); }

std::string attempt_chain(const UpdateSummary& u) {
  std::string s;
  for (const Attempt& a : u.attempts) s += (s.empty() ? "" : ">") + std::string(to_string(a.outcome));
  return s;
}

std::string csv_text(const FieldValue& v) {
  if (const double* d = std::get_if<double>(&v)) {
    std::ostringstream t;
    t << std::setprecision(10) << *d;
    return t.str();
  }
  if (const long long* i = std::get_if<long long>(&v)) return std::to_string(*i);
  if (const bool* b = std::get_if<bool>(&v)) return *b ? "1" : "0";
  std::string s = std::get<std::string>(v);
  for (char& c : s)
    if (c == ',' || c == '\n' || c == '\r') c = ';';
  return s;
}

json to_json(const FieldValue& v) {
  if (const double* d = std::get_if<double>(&v)) return num(*d);
  if (const long long* i = std::get_if<long long>(&v)) return *i;
  if (const bool* b = std::get_if<bool>(&v)) return *b;
  return std::get<std::string>(v);
}

/// Reads the JSON value of a field of the kind its default value has.
FieldValue from_json(const json& j, const FieldValue& kind, const std::string& source,
                     const std::string& where) {
  switch (kind.index()) {
    case 0: return to_num(j, source, where);
    case 1: return to_count(j, source, where);
    case 2:
      if (!j.is_boolean()) bad(source, where, "must be true or false");
      return j.get<bool>();
    default:
      if (!j.is_string()) bad(source, where, "must be a string");
      return j.get<std::string>();
  }
}

template <class S>
json fields_to_json(const std::vector<Field<S>>& fields, const S& s) {
  json j = json::object();
  for (const auto& f : fields)
    if (f.set) j[std::string(f.name)] = to_json(f.get(s));
  return j;
}

template <class S>
void fields_from_json(const std::vector<Field<S>>& fields, const json& j, S& s,
                      const std::string& source, const std::string& where) {
  if (!j.is_object()) bad(source, where, "must be an object");
  for (const auto& f : fields) {
    if (!f.set) continue;
    const std::string key(f.name), at = where + "." + key;
    const auto it = j.find(key);
    if (it == j.end()) bad(source, at, "is missing");
    try {
      f.set(s, from_json(*it, f.get(S{}), source, at));
    } catch (const InputError& e) {
      if (std::string(e.what()).rfind("checkpoint ", 0) == 0) throw;
      bad(source, at, e.what());
    }
  }
  for (auto it = j.begin(); it != j.end(); ++it) {
    bool known = it.key() == "attempts";
    for (const auto& f : fields) known = known || (f.set && f.name == it.key());
    if (!known) bad(source, where + "." + it.key(), "is not a known field");
  }
}

template <class S>
std::string markdown_table(const std::vector<Field<S>>& fields) {
  std::string s = "| name | unit | stored | meaning |\n|---|---|---|---|\n";
  for (const auto& f : fields)
    s += "| `" + std::string(f.name) + "` | " + (f.unit.empty() ? "–" : std::string(f.unit)) +
         " | " + (f.set ? "yes" : "derived") + (f.timing ? ", timing" : "") + " | " +
         std::string(f.doc) + " |\n";
  return s;
}

}  // namespace

// The fields of one evaluation point, in CSV column order.
const std::vector<Field<M>>& metric_fields() {
  static const std::vector<Field<M>> fields = {
      {"update", "", "updates done before this evaluation",
       [](const M& m) { return count(m.update); }, [](M& m, const FieldValue& v) { m.update = as_int(v); }},
      {"samples", "", "batch rollouts the real system delivered so far (undelivered ones do not count)",
       [](const M& m) { return count(m.samples); }, [](M& m, const FieldValue& v) { m.samples = as_int(v); }},
      {"learning_cost", "", "mean J of the batch rolled out with the pre-update θ",
       [](const M& m) { return real(m.learning_cost); },
       [](M& m, const FieldValue& v) { m.learning_cost = as_real(v); }, true},
      {"test_cost", "", "mean J over the test rollouts",
       [](const M& m) { return real(m.test_cost); }, [](M& m, const FieldValue& v) { m.test_cost = as_real(v); }},
      {"terminal_distance_mean", "m", "mean |p_N − p_ref| over the test rollouts",
       [](const M& m) { return real(m.terminal_mean); },
       [](M& m, const FieldValue& v) { m.terminal_mean = as_real(v); }},
      {"terminal_distance_std", "m", "population std of |p_N − p_ref| over the test rollouts",
       [](const M& m) { return real(m.terminal_std); },
       [](M& m, const FieldValue& v) { m.terminal_std = as_real(v); }},
      {"test_diverged", "", "test rollouts that diverged (left out of the means)",
       [](const M& m) { return count(m.test_diverged); },
       [](M& m, const FieldValue& v) { m.test_diverged = as_int(v); }},
      {"test_undelivered", "", "test rollouts the real system did not deliver (left out of the means)",
       [](const M& m) { return count(m.test_undelivered); },
       [](M& m, const FieldValue& v) { m.test_undelivered = as_int(v); }},
      {"batch_diverged", "", "batch rollouts that diverged",
       [](const M& m) { return count(m.batch_diverged); },
       [](M& m, const FieldValue& v) { m.batch_diverged = as_int(v); }},
      {"batch_failed", "", "batch rollouts the real system did not deliver",
       [](const M& m) { return count(m.batch_failed); },
       [](M& m, const FieldValue& v) { m.batch_failed = as_int(v); }},
      {"trust_radius_used", "", "δ of the final attempt (accepted or last tried)",
       [](const M& m) { return real(fin(m).radius); }, nullptr, true},
      {"trust_radius_next", "", "δ for the next update",
       [](const M& m) { return real(m.update_summary.radius_next); },
       [](M& m, const FieldValue& v) { m.update_summary.radius_next = as_real(v); }, true},
      {"step_norm_inf", "", "|θ̂|∞ of the applied step (0: none)",
       [](const M& m) { return real(m.update_summary.step_norm_inf); },
       [](M& m, const FieldValue& v) { m.update_summary.step_norm_inf = as_real(v); }, true},
      {"accepted", "", "1 when a step was applied",
       [](const M& m) -> FieldValue { return m.update_summary.accepted(); }, nullptr, true},
      {"reoptimizations", "", "attempts after the first",
       [](const M& m) {
         return count(std::max<long long>(0, static_cast<long long>(m.update_summary.attempts.size()) - 1));
       },
       nullptr, true},
      {"qp_status", "", qp_status_of_final_attempt_doc(),
       [](const M& m) -> FieldValue { return to_string(fin(m).qp_status); }, nullptr, true},
      {"qp_iterations", "", "QP iterations summed over the attempts",
       [](const M& m) { return count(m.update_summary.total_qp_iterations()); }, nullptr, true},
      {"qp_active_rows", "", "state/input rows active at the final attempt's solution",
       [](const M& m) { return count(fin(m).qp_active_rows); }, nullptr, true},
      {"qp_active_bounds", "", "entries of θ̂ at the trust-region bound in the final attempt",
       [](const M& m) { return count(fin(m).qp_active_bounds); }, nullptr, true},
      {"measured_cost", "", "q(0): the batch's mean cost from the task's start",
       [](const M& m) { return real(m.update_summary.measured_cost); },
       [](M& m, const FieldValue& v) { m.update_summary.measured_cost = as_real(v); }, true},
      {"predicted_cost", "", "q(θ̂) of the final attempt",
       [](const M& m) { return real(fin(m).predicted_cost); }, nullptr, true},
      {"hybrid_cost", "", "J of the hybrid rollouts at the final attempt's step",
       [](const M& m) { return real(fin(m).hybrid_cost); }, nullptr, true},
      {"hybrid_start_cost", "", "J of the hybrid rollouts at θ̂ = 0",
       [](const M& m) { return real(m.update_summary.hybrid_start_cost); },
       [](M& m, const FieldValue& v) { m.update_summary.hybrid_start_cost = as_real(v); }, true},
      {"ratio", "", "ρ of the final attempt",
       [](const M& m) { return real(fin(m).ratio); }, nullptr, true},
      {"residual_unexplained", "", "learner.residual_correction: share of the batch's centred one-step residuals the fit leaves unexplained (0: off)",
       [](const M& m) { return real(m.update_summary.residual_unexplained); },
       [](M& m, const FieldValue& v) { m.update_summary.residual_unexplained = as_real(v); }, true},
      {"realized_check", "", realized_check_doc(),
       [](const M& m) -> FieldValue { return std::string(to_string(m.realized_check)); },
       [](M& m, const FieldValue& v) { m.realized_check = enum_from(v, &realized_check_from); }, true},
      {"check_rollouts", "", "rollouts re-flown for the realized check (included in samples)",
       [](const M& m) { return count(m.check_rollouts); },
       [](M& m, const FieldValue& v) { m.check_rollouts = as_int(v); }, true},
      {"check_cost", "", "mean J of the check's rollouts with the stepped θ",
       [](const M& m) { return real(m.check_cost); },
       [](M& m, const FieldValue& v) { m.check_cost = as_real(v); }, true},
      {"check_baseline_cost", "", "mean J of the same batch positions before the step",
       [](const M& m) { return real(m.check_baseline_cost); },
       [](M& m, const FieldValue& v) { m.check_baseline_cost = as_real(v); }, true},
      {"update_seconds", "s", "wall time of the update",
       [](const M& m) { return real(m.update_summary.total_seconds); },
       [](M& m, const FieldValue& v) { m.update_summary.total_seconds = as_real(v); }, true, true},
      {"linearization_seconds", "s", "Jacobians of f_A and h (share of the parallel wall time)",
       [](const M& m) { return real(m.update_summary.linearization_seconds); },
       [](M& m, const FieldValue& v) { m.update_summary.linearization_seconds = as_real(v); }, true, true},
      {"lifted_seconds", "s", "lifted recursion (share of the parallel wall time)",
       [](const M& m) { return real(m.update_summary.lifted_seconds); },
       [](M& m, const FieldValue& v) { m.update_summary.lifted_seconds = as_real(v); }, true, true},
      {"qp_build_seconds", "s", "quadratic model and damping",
       [](const M& m) { return real(m.update_summary.qp_build_seconds); },
       [](M& m, const FieldValue& v) { m.update_summary.qp_build_seconds = as_real(v); }, true, true},
      {"qp_solve_seconds", "s", "QP factorization and solves",
       [](const M& m) { return real(m.update_summary.qp_solve_seconds); },
       [](M& m, const FieldValue& v) { m.update_summary.qp_solve_seconds = as_real(v); }, true, true},
      {"check_seconds", "s", "hybrid rollouts",
       [](const M& m) { return real(m.update_summary.check_seconds); },
       [](M& m, const FieldValue& v) { m.update_summary.check_seconds = as_real(v); }, true, true},
      {"rollout_seconds", "s", "wall time of the batch rollouts",
       [](const M& m) { return real(m.rollout_seconds); },
       [](M& m, const FieldValue& v) { m.rollout_seconds = as_real(v); }, true, true},
      {"test_seconds", "s", "wall time of the test rollouts",
       [](const M& m) { return real(m.test_seconds); },
       [](M& m, const FieldValue& v) { m.test_seconds = as_real(v); }, false, true},
      {"outcome", "", update_outcome_names(),
       [](const M& m) -> FieldValue { return std::string(to_string(m.update_summary.outcome)); },
       [](M& m, const FieldValue& v) { m.update_summary.outcome = enum_from(v, &update_outcome_from); }, true},
      {"attempt_outcomes", "", "outcome of each attempt in order, joined by >",
       [](const M& m) -> FieldValue { return attempt_chain(m.update_summary); }, nullptr, true},
      {"delivery_failure", "", "why the first undelivered rollout failed (batch, else test; empty: none)",
       [](const M& m) -> FieldValue { return m.delivery_failure; },
       [](M& m, const FieldValue& v) { m.delivery_failure = std::get<std::string>(v); }},
  };
  return fields;
}

const std::vector<Field<A>>& attempt_fields() {
  static const std::vector<Field<A>> fields = {
      {"radius", "", "δ of this attempt", [](const A& a) { return real(a.radius); },
       [](A& a, const FieldValue& v) { a.radius = as_real(v); }},
      {"qp_status", "", qp_status_names(),
       [](const A& a) -> FieldValue { return to_string(a.qp_status); },
       [](A& a, const FieldValue& v) { a.qp_status = enum_from(v, &qp_status_from); }},
      {"qp_iterations", "", "QP iterations", [](const A& a) { return count(a.qp_iterations); },
       [](A& a, const FieldValue& v) { a.qp_iterations = as_int(v); }},
      {"qp_active_rows", "", "rows active at the solution", [](const A& a) { return count(a.qp_active_rows); },
       [](A& a, const FieldValue& v) { a.qp_active_rows = as_int(v); }},
      {"qp_active_bounds", "", "entries of θ̂ at the bound", [](const A& a) { return count(a.qp_active_bounds); },
       [](A& a, const FieldValue& v) { a.qp_active_bounds = as_int(v); }},
      {"predicted_cost", "", "q(θ̂)", [](const A& a) { return real(a.predicted_cost); },
       [](A& a, const FieldValue& v) { a.predicted_cost = as_real(v); }},
      {"hybrid_cost", "", "J of the hybrid rollouts at θ + θ̂", [](const A& a) { return real(a.hybrid_cost); },
       [](A& a, const FieldValue& v) { a.hybrid_cost = as_real(v); }},
      {"ratio", "", "ρ = (J_hyb(0) − J_hyb(θ̂)) / (q(0) − q(θ̂))", [](const A& a) { return real(a.ratio); },
       [](A& a, const FieldValue& v) { a.ratio = as_real(v); }},
      {"outcome", "", attempt_outcome_names(),
       [](const A& a) -> FieldValue { return std::string(to_string(a.outcome)); },
       [](A& a, const FieldValue& v) { a.outcome = enum_from(v, &attempt_outcome_from); }},
  };
  return fields;
}

namespace {
// A matrix as an array of its columns (a trajectory's states x_0..x_N, inputs u_0..u_{N-1}).
json columns(const Matrix& m) {
  json a = json::array();
  for (Index c = 0; c < m.cols(); ++c) a.push_back(vec(m.col(c)));
  return a;
}
Matrix from_columns(const json& j, Index rows, const std::string& source, const std::string& where) {
  if (!j.is_array() || j.empty()) bad(source, where, "must be a non-empty array of columns");
  Matrix m(rows, static_cast<Index>(j.size()));
  for (std::size_t c = 0; c < j.size(); ++c) {
    const Vector col = to_finite_vec(j[c], source, where + "[" + std::to_string(c) + "]");
    if (col.size() != rows) bad(source, where + "[" + std::to_string(c) + "]", "must be as long as the first column");
    m.col(static_cast<Index>(c)) = col;
  }
  return m;
}

json batch_to_json(const MeasuredBatch& b) {
  json j;
  j["references"] = json::array();
  for (const Vector& r : b.references) j["references"].push_back(vec(r));
  j["rollouts"] = json::array();
  for (std::size_t i = 0; i < b.rollouts.size(); ++i)
    j["rollouts"].push_back({{"position", b.positions[i]},
                             {"states", columns(b.rollouts[i].states)},
                             {"inputs", columns(b.rollouts[i].inputs)}});
  return j;
}

MeasuredBatch batch_from_json(const json& j, const std::string& source) {
  MeasuredBatch b;
  if (!j.is_object()) bad(source, "baseline", "must be an object");
  const auto refs = j.find("references"), rolls = j.find("rollouts");
  if (refs == j.end() || !refs->is_array()) bad(source, "baseline.references", "must be an array");
  if (rolls == j.end() || !rolls->is_array()) bad(source, "baseline.rollouts", "must be an array");
  for (std::size_t i = 0; i < refs->size(); ++i)
    b.references.push_back(to_finite_vec((*refs)[i], source, "baseline.references[" + std::to_string(i) + "]"));
  for (std::size_t i = 0; i < rolls->size(); ++i) {
    const std::string where = "baseline.rollouts[" + std::to_string(i) + "]";
    const json& r = (*rolls)[i];
    if (!r.is_object() || !r.contains("position") || !r["position"].is_number_integer())
      bad(source, where + ".position", "must be an integer");
    const int p = r["position"].get<int>();
    if (p < 0 || p >= static_cast<int>(b.references.size()) || (!b.positions.empty() && p <= b.positions.back()))
      bad(source, where + ".position", "must be an ascending position of the batch");
    if (!r.contains("states") || !r.contains("inputs")) bad(source, where, "must hold states and inputs");
    const json& st = r["states"];
    const json& in = r["inputs"];
    if (!st.is_array() || st.empty() || !st[0].is_array() || !in.is_array() || in.empty() || !in[0].is_array())
      bad(source, where, "must hold non-empty states and inputs");
    Trajectory t;
    t.states = from_columns(st, static_cast<Index>(st[0].size()), source, where + ".states");
    t.inputs = from_columns(in, static_cast<Index>(in[0].size()), source, where + ".inputs");
    if (t.states.cols() != t.inputs.cols() + 1) bad(source, where, "must have one more state than inputs");
    t.reference = b.references[p];
    b.positions.push_back(p);
    b.rollouts.push_back(std::move(t));
  }
  return b;
}
json anchors_to_json(const OutputAnchors& a) {
  json j;
  j["states"] = json::array();
  for (const Vector& x : a.states) j["states"].push_back(vec(x));
  j["references"] = json::array();
  for (const Vector& r : a.references) j["references"].push_back(vec(r));
  j["batch_pairs"] = a.batch_pairs;
  return j;
}

OutputAnchors anchors_from_json(const json& j, const std::string& source) {
  OutputAnchors a;
  if (!j.is_object()) bad(source, "output_anchors", "must be an object");
  const auto st = j.find("states"), refs = j.find("references"), counts = j.find("batch_pairs");
  if (st == j.end() || !st->is_array()) bad(source, "output_anchors.states", "must be an array");
  if (refs == j.end() || !refs->is_array() || refs->size() != st->size())
    bad(source, "output_anchors.references", "must be an array as long as output_anchors.states");
  if (counts == j.end() || !counts->is_array()) bad(source, "output_anchors.batch_pairs", "must be an array");
  for (std::size_t i = 0; i < st->size(); ++i) {
    const std::string at = "[" + std::to_string(i) + "]";
    a.states.push_back(to_finite_vec((*st)[i], source, "output_anchors.states" + at));
    a.references.push_back(to_finite_vec((*refs)[i], source, "output_anchors.references" + at));
    if (a.states.back().size() != a.states.front().size() || a.states.back().size() == 0 ||
        a.references.back().size() != a.references.front().size() || a.references.back().size() == 0)
      bad(source, "output_anchors" + at, "must have a state and a reference as long as the first's");
  }
  std::size_t total = 0;
  for (std::size_t i = 0; i < counts->size(); ++i) {
    a.batch_pairs.push_back(static_cast<int>(
        to_count((*counts)[i], source, "output_anchors.batch_pairs[" + std::to_string(i) + "]")));
    total += static_cast<std::size_t>(a.batch_pairs.back());
  }
  if (total != a.states.size())
    bad(source, "output_anchors.batch_pairs", "must add up to the number of anchor states");
  return a;
}
}  // namespace

json trial_state_to_json(const TrialState& s) {
  json j;
  j["format"] = "hygipo-checkpoint";
  j["version"] = kCheckpointVersion;
  j["trial"] = s.trial;
  j["seed"] = s.seed;
  j["completed_updates"] = s.completed_updates;
  j["termination"] = to_string(s.termination);
  j["theta"] = vec(s.theta);
  j["previous_theta"] = vec(s.previous_theta);
  j["baseline"] = batch_to_json(s.baseline);
  j["output_anchors"] = anchors_to_json(s.anchors);
  j["training_rng"] = s.training_rng.state();
  j["consecutive_failures"] = s.consecutive_failures;
  j["trust_radius"] = num(s.trust_radius);
  j["test_references"] = json::array();
  for (const auto& r : s.test_references) j["test_references"].push_back(vec(r));
  j["history"] = json::array();
  for (const auto& m : s.history) {
    json h = fields_to_json(metric_fields(), m);
    h["attempts"] = json::array();
    for (const Attempt& a : m.update_summary.attempts) h["attempts"].push_back(fields_to_json(attempt_fields(), a));
    j["history"].push_back(std::move(h));
  }
  return j;
}

TrialState trial_state_from_json(const json& j, const std::string& source) {
  const auto format = j.is_object() ? j.find("format") : j.end();
  if (!j.is_object() || format == j.end() || !format->is_string() || *format != "hygipo-checkpoint")
    bad(source, "the file", "is not a hygipo checkpoint");
  const auto version = j.find("version");
  // Version 4 is version 5 without output anchors, version 5 is version 6 without the
  // residual correction's metric (each predates its option, so its runs had neither).
  if (version == j.end() || !version->is_number_integer() ||
      (*version != kCheckpointVersion && *version != 4 && *version != 5))
    throw InputError("checkpoint " + source + ": format version " +
                     (version == j.end() ? std::string("(none)") : version->dump()) +
                     ", this hygipo reads versions 4 to " + std::to_string(kCheckpointVersion) +
                     " only (version 1 held options that were removed, version 2 counted "
                     "undelivered test rollouts as diverged, version 3 had no realized-check "
                     "baseline); start a new run, or "
                     "finish this one with the hygipo that wrote it");
  const bool has_anchors = *version >= 5;
  const bool has_residual_metric = *version >= 6;
  auto at = [&](const char* key) -> const json& {
    const auto it = j.find(key);
    if (it == j.end()) bad(source, key, "is missing");
    return *it;
  };
  TrialState s;
  s.trial = static_cast<int>(to_count(at("trial"), source, "trial"));
  if (!at("seed").is_number_unsigned()) bad(source, "seed", "must be a non-negative integer");
  s.seed = at("seed").get<std::uint64_t>();
  s.completed_updates = static_cast<int>(to_count(at("completed_updates"), source, "completed_updates"));
  if (!at("termination").is_string() || !trial_termination_from(at("termination").get<std::string>()))
    bad(source, "termination", "must be one of running, completed, consecutive_failures");
  s.termination = *trial_termination_from(at("termination").get<std::string>());
  s.theta = to_finite_vec(at("theta"), source, "theta");
  if (s.theta.size() == 0) bad(source, "theta", "must not be empty");
  s.previous_theta = to_finite_vec(at("previous_theta"), source, "previous_theta");
  if (s.previous_theta.size() != 0 && s.previous_theta.size() != s.theta.size())
    bad(source, "previous_theta", "must be empty or as long as theta");
  s.baseline = batch_from_json(at("baseline"), source);
  if (has_anchors) s.anchors = anchors_from_json(at("output_anchors"), source);
  const json& rng = at("training_rng");
  if (!rng.is_array() || rng.size() != 4) bad(source, "training_rng", "must be an array of 4 integers");
  Rng::State st{};
  for (size_t i = 0; i < 4; ++i) {
    if (!rng[i].is_number_unsigned()) bad(source, "training_rng", "must hold non-negative integers");
    st[i] = rng[i].get<std::uint64_t>();
  }
  if (st[0] == 0 && st[1] == 0 && st[2] == 0 && st[3] == 0)
    bad(source, "training_rng", "is all zero (not a state the generator can reach)");
  s.training_rng.set_state(st);
  s.consecutive_failures = static_cast<int>(to_count(at("consecutive_failures"), source, "consecutive_failures"));
  s.trust_radius = to_num(at("trust_radius"), source, "trust_radius");
  if (!(s.trust_radius > 0 && std::isfinite(s.trust_radius))) bad(source, "trust_radius", "must be a positive number");
  const json& refs = at("test_references");
  if (!refs.is_array() || refs.empty()) bad(source, "test_references", "must be a non-empty array");
  for (size_t i = 0; i < refs.size(); ++i) {
    s.test_references.push_back(to_finite_vec(refs[i], source, "test_references[" + std::to_string(i) + "]"));
    if (s.test_references.back().size() != s.test_references.front().size() || s.test_references.back().size() == 0)
      bad(source, "test_references[" + std::to_string(i) + "]", "must be as long as the others and not empty");
  }
  const json& hist = at("history");
  if (!hist.is_array() || hist.empty()) bad(source, "history", "must be a non-empty array");
  for (size_t i = 0; i < hist.size(); ++i) {
    const std::string where = "history[" + std::to_string(i) + "]";
    IterationMetrics m;
    if (has_residual_metric || !hist[i].is_object()) {
      fields_from_json(metric_fields(), hist[i], m, source, where);
    } else {
      json with_metric = hist[i];
      with_metric["residual_unexplained"] = 0.0;
      fields_from_json(metric_fields(), with_metric, m, source, where);
    }
    const auto a = hist[i].find("attempts");
    if (a == hist[i].end() || !a->is_array()) bad(source, where + ".attempts", "must be an array");
    for (size_t k = 0; k < a->size(); ++k) {
      Attempt att;
      fields_from_json(attempt_fields(), (*a)[k], att, source, where + ".attempts[" + std::to_string(k) + "]");
      m.update_summary.attempts.push_back(att);
    }
    if (m.update != static_cast<int>(i)) bad(source, where + ".update", "must equal its position in the history");
    s.history.push_back(std::move(m));
  }
  if (s.completed_updates + 1 != static_cast<int>(s.history.size()))
    bad(source, "completed_updates", "must equal the number of updates in the history");
  return s;
}

std::string metrics_csv(const TrialState& s) {
  std::string out;
  for (const auto& f : metric_fields()) out += (out.empty() ? "" : ",") + std::string(f.name);
  out += '\n';
  for (const auto& m : s.history) {
    bool first = true;
    for (const auto& f : metric_fields()) {
      if (!first) out += ',';
      first = false;
      if (!(f.update_only && m.update == 0)) out += csv_text(f.get(m));
    }
    out += '\n';
  }
  return out;
}

std::string fields_markdown() {
  return "Columns of `trial_S/metrics.csv` and entries of a checkpoint's `history` (derived "
         "columns are computed from the attempts and not stored):\n\n" +
         markdown_table(metric_fields()) +
         "\nEntries of each `history[i].attempts[j]` (one per trust radius tried):\n\n" +
         markdown_table(attempt_fields());
}

std::string no_test_result(const IterationMetrics& m) {
  if (std::isfinite(m.terminal_mean)) return "";
  std::string s = "no usable test rollout: " + std::to_string(m.test_diverged) + " diverged, " +
                  std::to_string(m.test_undelivered) + " not delivered";
  if (m.test_undelivered > 0 && !m.delivery_failure.empty()) s += " (first: " + m.delivery_failure + ")";
  return s;
}

std::string describe_update(const IterationMetrics& m) {
  const UpdateSummary& u = m.update_summary;
  std::string s(to_string(u.outcome));
  if (u.attempts.size() > 1) s += " after " + attempt_chain(u);
  if (m.batch_diverged > 0) s += "; " + std::to_string(m.batch_diverged) + " diverged rollout(s)";
  if (m.batch_failed > 0)
    s += "; " + std::to_string(m.batch_failed) + " rollout(s) not delivered (first: " + m.delivery_failure + ")";
  if (u.hessian_rebuilt_in_double) s += "; float32 H not positive definite, rebuilt in double";
  return s;
}

std::string trajectory_csv(const Trajectory& traj, const Matrix& outputs, double dt,
                           bool with_index_column, int index) {
  std::ostringstream o;
  o << std::setprecision(17);
  for (Index t = 0; t < traj.states.cols(); ++t) {
    if (with_index_column) o << index << ',';
    o << static_cast<double>(t) * dt;
    for (Index i = 0; i < traj.states.rows(); ++i) o << ',' << traj.states(i, t);
    for (Index i = 0; i < outputs.rows(); ++i) o << ',' << outputs(i, t);
    o << '\n';
  }
  return o.str();
}

MeanStd mean_std(const std::vector<double>& v) {
  MeanStd r;
  if (v.empty()) return r;
  for (double x : v) r.mean += x / static_cast<double>(v.size());
  for (double x : v) r.std += (x - r.mean) * (x - r.mean) / static_cast<double>(v.size());
  r.std = std::sqrt(r.std);
  return r;
}

}  // namespace hygipo::io
