#include "run_output.hpp"

#include <cmath>
#include <iomanip>
#include <limits>
#include <sstream>

namespace hygipo::app {

namespace {
using nlohmann::json;

// JSON has no NaN or infinity; they are stored as strings so checkpoints round-trip exactly.
json num(double x) {
  if (std::isnan(x)) return "nan";
  if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
  return x;
}
double to_num(const json& j) {
  if (j.is_string()) {
    const auto s = j.get<std::string>();
    if (s == "nan") return std::numeric_limits<double>::quiet_NaN();
    if (s == "inf") return std::numeric_limits<double>::infinity();
    if (s == "-inf") return -std::numeric_limits<double>::infinity();
    throw InputError("checkpoint: bad number string '" + s + "'");
  }
  return j.get<double>();
}
json vec(const Vector& v) {
  json a = json::array();
  for (Index i = 0; i < v.size(); ++i) a.push_back(num(v[i]));
  return a;
}
Vector to_vec(const json& j) {
  Vector v(static_cast<Index>(j.size()));
  for (Index i = 0; i < v.size(); ++i) v[i] = to_num(j[static_cast<size_t>(i)]);
  return v;
}
json mat(const Matrix& m) {
  json j;
  j["rows"] = m.rows();
  j["cols"] = m.cols();
  j["data"] = vec(Eigen::Map<const Vector>(m.data(), m.size()));
  return j;
}
Matrix to_mat(const json& j) {
  Matrix m(j.at("rows").get<Index>(), j.at("cols").get<Index>());
  const Vector d = to_vec(j.at("data"));
  if (d.size() != m.size()) throw InputError("checkpoint: matrix data size mismatch");
  Eigen::Map<Vector>(m.data(), m.size()) = d;
  return m;
}
json record_json(const UpdateRecord& r) {
  return {{"qp_status", r.qp_status},
          {"qp_iterations", r.qp_iterations},
          {"qp_active_rows", r.qp_active_rows},
          {"qp_active_bounds", r.qp_active_bounds},
          {"reoptimizations", r.reoptimizations},
          {"accepted", r.accepted},
          {"radius_used", num(r.radius_used)},
          {"radius_next", num(r.radius_next)},
          {"step_norm_inf", num(r.step_norm_inf)},
          {"measured_cost", num(r.measured_cost)},
          {"predicted_cost", num(r.predicted_cost)},
          {"hybrid_cost", num(r.hybrid_cost)},
          {"hybrid_start_cost", num(r.hybrid_start_cost)},
          {"ratio", num(r.ratio)},
          {"event", r.event},
          {"linearization_seconds", r.linearization_seconds},
          {"lifted_seconds", r.lifted_seconds},
          {"qp_build_seconds", r.qp_build_seconds},
          {"qp_solve_seconds", r.qp_solve_seconds},
          {"check_seconds", r.check_seconds},
          {"total_seconds", r.total_seconds}};
}
UpdateRecord record_from(const json& j) {
  UpdateRecord r;
  r.qp_status = j.at("qp_status");
  r.qp_iterations = j.at("qp_iterations");
  r.qp_active_rows = j.at("qp_active_rows");
  r.qp_active_bounds = j.at("qp_active_bounds");
  r.reoptimizations = j.at("reoptimizations");
  r.accepted = j.at("accepted");
  r.radius_used = to_num(j.at("radius_used"));
  r.radius_next = to_num(j.at("radius_next"));
  r.step_norm_inf = to_num(j.at("step_norm_inf"));
  r.measured_cost = to_num(j.at("measured_cost"));
  r.predicted_cost = to_num(j.at("predicted_cost"));
  r.hybrid_cost = to_num(j.at("hybrid_cost"));
  // Absent in checkpoints written before the field existed.
  r.hybrid_start_cost = j.contains("hybrid_start_cost") ? to_num(j.at("hybrid_start_cost")) : 0.0;
  r.ratio = to_num(j.at("ratio"));
  r.event = j.at("event");
  r.linearization_seconds = j.at("linearization_seconds");
  r.lifted_seconds = j.at("lifted_seconds");
  r.qp_build_seconds = j.at("qp_build_seconds");
  r.qp_solve_seconds = j.at("qp_solve_seconds");
  r.check_seconds = j.at("check_seconds");
  r.total_seconds = j.at("total_seconds");
  return r;
}
json traj_json(const Trajectory& t) {
  return {{"states", mat(t.states)}, {"inputs", mat(t.inputs)}, {"reference", vec(t.reference)}};
}
Trajectory traj_from(const json& j) {
  Trajectory t;
  t.states = to_mat(j.at("states"));
  t.inputs = to_mat(j.at("inputs"));
  t.reference = to_vec(j.at("reference"));
  return t;
}
}  // namespace

json trial_state_to_json(const TrialState& s) {
  json j;
  j["format"] = "hygipo-checkpoint";
  j["version"] = 1;
  j["trial"] = s.trial;
  j["seed"] = s.seed;
  j["completed_updates"] = s.completed_updates;
  j["finished"] = s.finished;
  j["stop_reason"] = s.stop_reason;
  j["theta"] = vec(s.theta);
  j["previous_theta"] = vec(s.previous_theta);
  j["training_rng"] = s.training_rng.state();
  j["consecutive_failures"] = s.consecutive_failures;
  j["test_references"] = json::array();
  for (const auto& r : s.test_references) j["test_references"].push_back(vec(r));
  j["learner"]["radius"] = num(s.learner.radius);
  j["learner"]["last_batch_cost"] = num(s.learner.last_batch_cost);
  j["learner"]["replay"] = json::array();
  for (const auto& e : s.learner.replay) {
    json b = json::array();
    for (const auto& t : e.batch) b.push_back(traj_json(t));
    j["learner"]["replay"].push_back({{"theta", vec(e.theta)}, {"batch", b}});
  }
  j["history"] = json::array();
  for (const auto& m : s.history)
    j["history"].push_back({{"update", m.update},
                            {"samples", m.samples},
                            {"learning_cost", num(m.learning_cost)},
                            {"test_cost", num(m.test_cost)},
                            {"terminal_mean", num(m.terminal_mean)},
                            {"terminal_std", num(m.terminal_std)},
                            {"test_diverged", m.test_diverged},
                            {"batch_diverged", m.batch_diverged},
                            {"batch_failed", m.batch_failed},
                            {"rollout_seconds", m.rollout_seconds},
                            {"test_seconds", m.test_seconds},
                            {"record", record_json(m.update_record)}});
  return j;
}

TrialState trial_state_from_json(const json& j, const std::string& source) {
  try {
    if (j.at("format") != "hygipo-checkpoint" || j.at("version") != 1)
      throw InputError("checkpoint " + source + ": not a hygipo-checkpoint version 1 file");
    TrialState s;
    s.trial = j.at("trial");
    s.seed = j.at("seed");
    s.completed_updates = j.at("completed_updates");
    s.finished = j.at("finished");
    s.stop_reason = j.at("stop_reason");
    s.theta = to_vec(j.at("theta"));
    s.previous_theta = to_vec(j.at("previous_theta"));
    s.training_rng.set_state(j.at("training_rng").get<Rng::State>());
    s.consecutive_failures = j.at("consecutive_failures");
    for (const auto& r : j.at("test_references")) s.test_references.push_back(to_vec(r));
    s.learner.radius = to_num(j.at("learner").at("radius"));
    s.learner.last_batch_cost = to_num(j.at("learner").at("last_batch_cost"));
    for (const auto& e : j.at("learner").at("replay")) {
      LearnerState::ReplayEntry entry;
      entry.theta = to_vec(e.at("theta"));
      for (const auto& t : e.at("batch")) entry.batch.push_back(traj_from(t));
      s.learner.replay.push_back(std::move(entry));
    }
    for (const auto& h : j.at("history")) {
      IterationMetrics m;
      m.update = h.at("update");
      m.samples = h.at("samples");
      m.learning_cost = to_num(h.at("learning_cost"));
      m.test_cost = to_num(h.at("test_cost"));
      m.terminal_mean = to_num(h.at("terminal_mean"));
      m.terminal_std = to_num(h.at("terminal_std"));
      m.test_diverged = h.at("test_diverged");
      m.batch_diverged = h.at("batch_diverged");
      m.batch_failed = h.value("batch_failed", 0);
      m.rollout_seconds = h.at("rollout_seconds");
      m.test_seconds = h.at("test_seconds");
      m.update_record = record_from(h.at("record"));
      s.history.push_back(m);
    }
    return s;
  } catch (const json::exception& e) {
    throw InputError("checkpoint " + source + ": malformed (" + std::string(e.what()) +
                     "); restore it from a backup or start a new run");
  }
}

std::string metrics_csv(const TrialState& s) {
  std::ostringstream o;
  o << std::setprecision(10);
  o << "update,samples,learning_cost,test_cost,terminal_distance_mean,terminal_distance_std,"
       "test_diverged,batch_diverged,batch_failed,trust_radius_used,trust_radius_next,step_norm_inf,accepted,"
       "reoptimizations,qp_status,qp_iterations,qp_active_rows,qp_active_bounds,measured_cost,predicted_cost,"
       "hybrid_cost,hybrid_start_cost,ratio,update_seconds,linearization_seconds,lifted_seconds,qp_build_seconds,"
       "qp_solve_seconds,check_seconds,rollout_seconds,test_seconds,event\n";
  for (const auto& m : s.history) {
    const auto& r = m.update_record;
    const bool has = m.update > 0;
    auto f = [&](double x) -> std::string {
      if (!has) return "";
      std::ostringstream t;
      t << std::setprecision(10) << x;
      return t.str();
    };
    std::string event = r.event;
    for (char& c : event)
      if (c == ',' || c == '\n') c = ';';
    o << m.update << ',' << m.samples << ',' << (has ? f(m.learning_cost) : "") << ','
      << m.test_cost << ',' << m.terminal_mean << ',' << m.terminal_std << ',' << m.test_diverged
      << ',' << m.batch_diverged << ',' << m.batch_failed << ',' << f(r.radius_used) << ',' << (has ? f(r.radius_next) : "")
      << ',' << f(r.step_norm_inf) << ',' << (has ? (r.accepted ? "1" : "0") : "") << ','
      << (has ? std::to_string(r.reoptimizations) : "") << ',' << (has ? r.qp_status : "") << ','
      << (has ? std::to_string(r.qp_iterations) : "") << ','
      << (has ? std::to_string(r.qp_active_rows) : "") << ','
      << (has ? std::to_string(r.qp_active_bounds) : "") << ',' << f(r.measured_cost) << ','
      << f(r.predicted_cost) << ',' << f(r.hybrid_cost) << ',' << f(r.hybrid_start_cost) << ','
      << f(r.ratio) << ','
      << f(r.total_seconds) << ',' << f(r.linearization_seconds) << ',' << f(r.lifted_seconds)
      << ',' << f(r.qp_build_seconds) << ',' << f(r.qp_solve_seconds) << ','
      << f(r.check_seconds) << ',' << f(m.rollout_seconds) << ',' << m.test_seconds << ','
      << event << '\n';
  }
  return o.str();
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

}  // namespace hygipo::app
