#include "hygipo/user_run.hpp"

#include <chrono>
#include <cmath>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <optional>
#include <set>
#include <sstream>

#include "hygipo/blas.hpp"
#include "hygipo/io.hpp"
#include "hygipo/run_output.hpp"
#include "hygipo/run_summary.hpp"
#include "hygipo/settings_json.hpp"
#include "hygipo/run_dir.hpp"
#include "hygipo/trial_loop.hpp"

namespace hygipo::app {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

json vector_json(const Vector& v) {
  json a = json::array();
  for (Index i = 0; i < v.size(); ++i) a.push_back(fields::detail::number_json(v[i]));  // ±inf as "inf"
  return a;
}

std::vector<std::string> names_or_default(const std::vector<std::string>& names, int n,
                                          const std::string& stem) {
  if (!names.empty()) return names;
  std::vector<std::string> out;
  for (int i = 0; i < n; ++i) out.push_back(stem + std::to_string(i));
  return out;
}

/// Keys (one level into objects) whose values differ between two records.
std::vector<std::string> differing_keys(const json& a, const json& b) {
  std::vector<std::string> out;
  std::set<std::string> keys;
  for (const auto& [k, v] : a.items()) keys.insert(k);
  for (const auto& [k, v] : b.items()) keys.insert(k);
  for (const auto& k : keys) {
    const json va = a.value(k, json()), vb = b.value(k, json());
    if (va == vb) continue;
    if (va.is_object() && vb.is_object()) {
      for (const auto& sub : differing_keys(va, vb)) out.push_back(k + "." + sub);
    } else {
      out.push_back(k);
    }
  }
  return out;
}

std::string references_csv(const std::vector<Vector>& refs) {
  std::ostringstream o;
  o << std::setprecision(17) << "index";
  const Index n = refs.empty() ? 0 : refs.front().size();
  for (Index i = 0; i < n; ++i) o << ",r" << i;
  o << '\n';
  for (size_t k = 0; k < refs.size(); ++k) {
    o << k;
    for (Index i = 0; i < refs[k].size(); ++i) o << ',' << refs[k][i];
    o << '\n';
  }
  return o.str();
}

}  // namespace

void UserProblem::validate() const {
  if (!nominal) throw InputError("problem: no nominal model");
  if (!policy) throw InputError("problem: no policy");
  if (!real) throw InputError("problem: no real system");
  if (!training_references || !test_references)
    throw InputError("problem: training and test reference samplers are required");
  UpdateProblem{nominal, policy, task, learner, {}}.validate();
  trial.validate();
  validate_realized_check(trial, learner.trust_region);
  if (policy->reference_dim() != nominal->state_dim())
    throw InputError("problem: the policy's references have " + std::to_string(policy->reference_dim()) +
                     " entries; references are target states and need " +
                     std::to_string(nominal->state_dim()));
  if (trials < 1) throw InputError("problem: trials must be at least 1");
  if (!state_names.empty() && static_cast<int>(state_names.size()) != nominal->state_dim())
    throw InputError("problem: " + std::to_string(state_names.size()) + " state names for " +
                     std::to_string(nominal->state_dim()) + " states");
  if (!input_names.empty() && static_cast<int>(input_names.size()) != nominal->input_dim())
    throw InputError("problem: " + std::to_string(input_names.size()) + " input names for " +
                     std::to_string(nominal->input_dim()) + " inputs");
  if (!(step_seconds > 0) || !std::isfinite(step_seconds))
    throw InputError("problem: step_seconds must be positive and finite");
}

json problem_record(const UserProblem& p) {
  json task = {{"horizon", p.task.horizon},
               {"initial_state", vector_json(p.task.initial_state)},
               {"running_weight", vector_json(p.task.running_weight)},
               {"terminal_weight", vector_json(p.task.terminal_weight)},
               {"state_lower", vector_json(p.task.state_lower)},
               {"state_upper", vector_json(p.task.state_upper)},
               {"input_lower", vector_json(p.task.input_lower)},
               {"input_upper", vector_json(p.task.input_upper)}};
  json training_refs = json::array();
  for (const auto& r : p.trial.training_references) training_refs.push_back(vector_json(r));
  json trial = {{"updates", p.trial.updates},
                {"batch_size", p.trial.batch_size},
                {"sample_budget", p.trial.sample_budget},
                {"test_references", p.trial.test_references},
                {"max_consecutive_failures", p.trial.max_consecutive_failures},
                {"training_references", training_refs},
                {"rollouts_per_reference", p.trial.rollouts_per_reference}};
  return {{"format", "hygipo-problem"},
          {"version", 1},
          {"state_dim", p.nominal->state_dim()},
          {"input_dim", p.nominal->input_dim()},
          {"layers", p.policy->layers()},
          {"reference_inputs", p.policy->reference_inputs()},
          {"task", task},
          {"learner", learner_settings_to_json(p.learner)},
          {"trial", trial},
          {"seed", p.seed},
          {"trials", p.trials},
          {"state_names", names_or_default(p.state_names, p.nominal->state_dim(), "x")},
          {"input_names", names_or_default(p.input_names, p.nominal->input_dim(), "u")},
          {"step_seconds", p.step_seconds},
          {"description", p.description}};
}

json run_user_problem(const UserProblem& p_in, const UserRunOptions& o) {
  const auto t_start = std::chrono::steady_clock::now();
  p_in.validate();
  UserProblem p = p_in;
  p.learner.threads = p.trial.threads;
  const json record = problem_record(p);
  const std::vector<std::string> states = record["state_names"], inputs = record["input_names"];
  const fs::path dir = o.out_dir;
  if (dir.empty()) throw InputError("train_system: an output directory is required");
  const fs::path problem_file = dir / "problem.json";
  std::optional<RunDirectory> claim;  // one process per run directory, held for the run
  if (o.resume) {
    if (!fs::exists(problem_file))
      throw InputError("resume " + dir.string() + ": no problem.json there (not a train_system run)");
    const json old = read_json_file(problem_file.string(), "problem record");
    const auto diff = differing_keys(old, record);
    if (!diff.empty()) {
      std::string keys;
      for (const auto& k : diff) keys += (keys.empty() ? "" : ", ") + k;
      throw InputError("resume " + dir.string() + ": the problem differs from the recorded one in " +
                       keys + "; resume with the same definition or start a new run");
    }
    claim.emplace(RunDirectory::claim_existing(dir.string()));
  } else {
    std::error_code ec;
    if (fs::exists(dir, ec) && !(fs::is_directory(dir, ec) && fs::is_empty(dir, ec)))
      throw InputError("output directory " + dir.string() +
                       " exists and is not empty; choose a new one, or pass resume=True to continue it");
    claim.emplace(RunDirectory::claim_new(dir.string()));
    try {
      write_text_file_atomic(problem_file.string(), record.dump(2) + "\n");
    } catch (...) {
      claim->abandon({"problem.json"});
      throw;
    }
  }
  use_single_threaded_blas();  // parallel over fixed panels instead: thread-count independent

  TrialLoop loop;
  static_cast<TrialProblem&>(loop) = p;
  loop.export_qp_dir = o.export_qp_dir;
  loop.write_test_trajectories = [&](const TrialState& st, const std::vector<Trajectory>& tests,
                                     const fs::path& tdir) {
    write_text_file_atomic((tdir / "test_trajectories.csv").string(),
                           io::test_trajectories_csv(tests, *p.policy, st.theta, p.step_seconds,
                                                     15, states, inputs));
  };
  loop.write_trial_files = [&](const TrialState& st, const fs::path& tdir) {
    if (!st.stop_message().empty() && !o.quiet)
      std::cerr << "hygipo: trial " << st.trial << ": " << st.stop_message() << "\n";
    write_text_file_atomic((tdir / "test_references.csv").string(), references_csv(st.test_references));
  };
  loop.on_evaluation = [&](const TrialState& st) {
    const IterationMetrics& m = st.history.back();
    if (!o.quiet) {
      std::ostringstream line;
      line << "[trial " << st.trial + 1 << "/" << p.trials << "] update " << m.update << "/"
           << p.trial.updates << "  samples " << m.samples;
      if (const std::string none = io::no_test_result(m); !none.empty())
        line << "  " << none;
      else
        line << "  test distance " << m.terminal_mean << " ± " << m.terminal_std << "  test cost "
             << m.test_cost;
      if (m.update > 0) line << "  [" << io::describe_update(m) << "]";
      std::cout << line.str() << std::endl;
    }
    if (o.on_evaluation) o.on_evaluation(st);
  };
  const std::vector<TrialState> done = run_trial_loop(dir, loop);
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  json summary = io::summary_json(done, p.trial, wall);
  write_text_file_atomic((dir / "summary.json").string(), summary.dump(2) + "\n");
  if (const std::string none = io::no_result_message(done); !none.empty())
    throw std::runtime_error(none + "; wrote " + dir.string());
  return summary;
}

}  // namespace hygipo::app
