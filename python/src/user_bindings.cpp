// Python bindings of the generic pieces (docs/your_system.md): nominal models (generated C
// code from CasADi, or Python functions), MLP policies, real systems (a Python callable, a
// model, an external process), reference samplers, and train_system — the same trial loop,
// checkpoints and run files as `hygipo train`. hygipo/system.py is the user-facing layer.
#include <pybind11/eigen.h>
#include <pybind11/functional.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include "hygipo/external_system.hpp"
#include "hygipo/generated_model.hpp"
#include "hygipo/linear_model.hpp"
#include "hygipo/model_system.hpp"
#include "hygipo/policy_file.hpp"
#include "hygipo/quadcopter/benchmark.hpp"
#include "hygipo/settings_json.hpp"
#include "hygipo/user_run.hpp"

namespace py = pybind11;
using namespace hygipo;
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

namespace {

std::string shape_text(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

/// A float64 array of exactly `rows`×`cols` (cols = 0: a vector of `rows`), or InputError
/// naming `what` and both shapes.
RowMatrix checked_array(const py::handle& obj, py::ssize_t rows, py::ssize_t cols,
                        const std::string& what) {
  py::array_t<double, py::array::c_style | py::array::forcecast> a;
  try {
    a = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(obj);
  } catch (const py::error_already_set&) {
  }
  const std::string want = cols == 0 ? "(" + std::to_string(rows) + ",)"
                                     : "(" + std::to_string(rows) + ", " + std::to_string(cols) + ")";
  if (!a) throw InputError(what + " must be an array of numbers of shape " + want);
  const bool ok = cols == 0 ? (a.ndim() == 1 && a.shape(0) == rows)
                            : (a.ndim() == 2 && a.shape(0) == rows && a.shape(1) == cols);
  if (!ok) throw InputError(what + " has shape " + shape_text(a) + ", expected " + want);
  RowMatrix out(rows, cols == 0 ? 1 : cols);
  std::copy(a.data(), a.data() + a.size(), out.data());
  return out;
}

/// f_A as Python functions: step(x, u) → x_next and linearize(x, u) → (x_next, A, B). Each
/// call takes the GIL; the learner runs such a model on one thread.
class PythonModel final : public NominalModel {
 public:
  PythonModel(int n, int m, py::function step, py::function linearize)
      : n_(n), m_(m), step_(std::move(step)), lin_(std::move(linearize)) {
    if (n < 1 || m < 1) throw InputError("PythonModel: state_dim and input_dim must be positive");
  }
  int state_dim() const override { return n_; }
  int input_dim() const override { return m_; }
  void step(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
            Eigen::Ref<Vector> x_next) const override {
    py::gil_scoped_acquire gil;
    const py::object r = step_(Vector(x), Vector(u));
    x_next = checked_array(r, n_, 0, "nominal model step(x, u)").col(0);
  }
  void linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                 Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                 Eigen::Ref<Matrix> B) const override {
    py::gil_scoped_acquire gil;
    const py::object r = lin_(Vector(x), Vector(u));
    if (!py::isinstance<py::tuple>(r) || py::len(r) != 3)
      throw InputError("nominal model linearize(x, u) must return a tuple (x_next, A, B)");
    const py::tuple t = r;
    x_next = checked_array(t[0], n_, 0, "linearize(x, u)[0] (x_next)").col(0);
    A = checked_array(t[1], n_, n_, "linearize(x, u)[1] (A = ∂f/∂x)");
    B = checked_array(t[2], n_, m_, "linearize(x, u)[2] (B = ∂f/∂u)");
  }

 private:
  int n_, m_;
  py::function step_, lin_;
};

/// The policy with fixed θ, as a Python callable u = policy(x, ref) for real systems.
class PolicyFunction {
 public:
  PolicyFunction(const Policy& p, Vector theta) : p_(p), theta_(std::move(theta)), data_(p.make_data()) {}
  Vector call(const Vector& x, const Vector& ref) const {
    if (x.size() != p_.state_dim() || ref.size() != p_.reference_dim())
      throw InputError("policy(x, ref): x needs " + std::to_string(p_.state_dim()) + " entries and ref " +
                       std::to_string(p_.reference_dim()) + ", got " + std::to_string(x.size()) +
                       " and " + std::to_string(ref.size()));
    Vector u(p_.output_dim());
    p_.evaluate(x, ref, theta_, *data_, u);
    return u;
  }
  const Vector& theta() const { return theta_; }

 private:
  const Policy& p_;
  Vector theta_;
  std::unique_ptr<PolicyData> data_;
};

/// f_R as a Python callable rollout(policy, x0, ref, horizon, seed) → (states, inputs) with
/// states (horizon + 1) × n (x_0 … x_N) and inputs horizon × m: u_t as the policy returned it,
/// before any clamp the system applies (the learner linearizes there). Raising
/// hygipo.RolloutFailed marks the rollout undelivered; any other exception stops training.
class PythonRealSystem final : public RealSystem {
 public:
  PythonRealSystem(int n, int m, py::function rollout, py::object failure_type)
      : n_(n), m_(m), rollout_(std::move(rollout)), failure_(std::move(failure_type)) {}
  Trajectory rollout(const Policy& policy, const Vector& theta, const Vector& x0,
                     const Vector& ref, int horizon) const override {
    return rollout_seeded(policy, theta, x0, ref, horizon, 0);
  }
  Trajectory rollout_seeded(const Policy& policy, const Vector& theta, const Vector& x0,
                            const Vector& ref, int horizon, std::uint64_t seed) const override {
    py::gil_scoped_acquire gil;
    Trajectory tr;
    tr.reference = ref;
    py::object r;
    try {
      r = rollout_(PolicyFunction(policy, theta), x0, ref, horizon, seed);
    } catch (py::error_already_set& e) {
      if (!e.matches(failure_)) throw;
      tr.failure = py::str(e.value()).cast<std::string>();
      if (tr.failure.empty()) tr.failure = "RolloutFailed";
      return tr;
    }
    if (!py::isinstance<py::tuple>(r) || py::len(r) != 2)
      throw InputError("real system rollout(...) must return a tuple (states, inputs)");
    const py::tuple t = r;
    tr.states = checked_array(t[0], horizon + 1, n_,
                              "rollout(...) states (x_0 … x_N, one row per step)").transpose();
    tr.inputs = checked_array(t[1], horizon, m_,
                              "rollout(...) inputs (u_0 … u_{N-1}, one row per step)").transpose();
    return tr;
  }
  bool concurrent_rollouts() const override { return false; }

 private:
  int n_, m_;
  py::function rollout_;
  py::object failure_;
};

/// Training references from a Python function of a 64-bit seed (drawn from the trial's
/// stream, so runs are reproducible and resumable).
class PythonReferenceSampler final : public ReferenceSampler {
 public:
  PythonReferenceSampler(int n, py::function sample, std::vector<Vector> spread)
      : n_(n), sample_(std::move(sample)), spread_(std::move(spread)) {}
  Vector sample(Rng& rng) const override {
    const std::uint64_t seed = rng.next_u64();
    py::gil_scoped_acquire gil;
    return checked_array(sample_(seed), n_, 0, "reference sampler(seed)").col(0);
  }
  std::vector<Vector> spread() const override { return spread_; }

 private:
  int n_;
  py::function sample_;
  std::vector<Vector> spread_;
};

Vector bound_vector(const std::optional<Vector>& v, int n, double fill) {
  return v ? *v : Vector::Constant(n, fill);
}

py::dict train_system(std::shared_ptr<const NominalModel> nominal,
                      std::shared_ptr<const MlpPolicy> policy, std::shared_ptr<const RealSystem> real,
                      int horizon, const Vector& initial_state, const Vector& running_weight,
                      const Vector& terminal_weight, std::optional<Vector> state_lower,
                      std::optional<Vector> state_upper, std::optional<Vector> input_lower,
                      std::optional<Vector> input_upper,
                      std::shared_ptr<const ReferenceSampler> training_references,
                      std::shared_ptr<const ReferenceSampler> test_references,
                      const std::string& learner_json, int updates, int batch_size,
                      int sample_budget, int test_count, int max_consecutive_failures, std::uint64_t seed, int trials,
                      int threads, std::vector<std::string> state_names,
                      std::vector<std::string> input_names, double step_seconds,
                      const std::string& description_json, const std::string& out, bool resume,
                      bool quiet, std::function<void(int, int, double)> on_evaluation,
                      const std::string& export_qp) {
  app::UserProblem p;
  p.nominal = std::move(nominal);
  p.policy = std::move(policy);
  p.real = std::move(real);
  if (!p.nominal) throw InputError("train_system: no nominal model");
  const int n = p.nominal->state_dim(), m = p.nominal->input_dim();
  const double inf = std::numeric_limits<double>::infinity();
  p.task.horizon = horizon;
  p.task.initial_state = initial_state;
  p.task.running_weight = running_weight;
  p.task.terminal_weight = terminal_weight;
  p.task.state_lower = bound_vector(state_lower, n, -inf);
  p.task.state_upper = bound_vector(state_upper, n, inf);
  p.task.input_lower = bound_vector(input_lower, m, -inf);
  p.task.input_upper = bound_vector(input_upper, m, inf);
  p.training_references = std::move(training_references);
  p.test_references = std::move(test_references);
  p.learner = learner_settings_from_json(nlohmann::json::parse(learner_json), "learner settings");
  p.trial.updates = updates;
  p.trial.batch_size = batch_size;
  p.trial.sample_budget = sample_budget;
  p.trial.test_references = test_count;
  p.trial.max_consecutive_failures = max_consecutive_failures;
  // A model in Python is called under the GIL: one thread (and no exception inside an OpenMP
  // region).
  const bool python_model = dynamic_cast<const PythonModel*>(p.nominal.get()) != nullptr;
  p.trial.threads = python_model ? 1 : threads;
  p.seed = seed;
  p.trials = trials;
  p.state_names = std::move(state_names);
  p.input_names = std::move(input_names);
  p.step_seconds = step_seconds;
  p.description = nlohmann::json::parse(description_json);
  app::UserRunOptions o;
  o.out_dir = out;
  o.resume = resume;
  o.quiet = quiet;
  o.export_qp_dir = export_qp;
  if (on_evaluation)
    o.on_evaluation = [&](const TrialState& s) {
      const IterationMetrics& mm = s.history.back();
      py::gil_scoped_acquire gil;
      on_evaluation(s.trial, mm.update, mm.terminal_mean);
    };
  nlohmann::json summary;
  {
    py::gil_scoped_release release;
    summary = app::run_user_problem(p, o);
  }
  py::dict result;
  result["summary_json"] = summary.dump();
  result["threads"] = p.trial.threads;
  return result;
}

/// The quadcopter benchmark of a config file (default: the spec) as generic pieces, so that it
/// runs through train_system with its native nominal model or a re-expression of it (e.g.
/// hygipo.quadcopter_casadi): f_A, f_R, the policy, the task, the samplers, the learner and
/// trial settings, and the physical parameters f_A is built from (SI units).
py::dict quadcopter_problem(const std::string& config_path) {
  const quad::BenchmarkConfig c =
      config_path.empty() ? quad::BenchmarkConfig{} : quad::load_config(config_path);
  if (!c.task.training_waypoints.empty())
    throw InputError("quadcopter_problem: fixed training waypoints (task.training_waypoints) are "
                     "not supported; use the waypoint box");
  const quad::Benchmark b = quad::make_benchmark(c);
  const quad::QuadParams& q = c.nominal;
  py::dict params;
  params["mass"] = q.body.mass;                    // kg, f_A's rigid body
  params["inertia"] = Vector(q.body.inertia);      // kg m², diag(J) in the body frame
  params["gravity"] = q.body.gravity;              // m/s²
  params["dt"] = q.dt;                             // s, one RK4 step
  params["command_substeps"] = c.command_substeps; // RK4 steps per policy command (input held)
  params["controller_mass"] = q.controller.mass;   // kg, m_c
  params["kv"] = Vector(q.controller.kv);          // N s/m
  params["kr"] = Vector(q.controller.kr);          // N m/rad
  params["kw"] = Vector(q.controller.kw);          // N m s/rad
  params["max_thrust_factor"] = q.controller.max_thrust_factor;
  params["min_vertical_force_factor"] = q.controller.min_vertical_force_factor;
  params["command_limit"] = q.controller.command_limit;  // m/s
  params["vertical_first"] = q.controller.vertical_first;  // thrust-vector saturation rule
  params["real_mass_scale"] = c.real_mass_scale;
  params["real_inertia_scale"] = c.real_inertia_scale;
  py::dict task;
  task["horizon"] = b.task.horizon;
  task["initial_state"] = b.task.initial_state;
  task["running_weight"] = b.task.running_weight;
  task["terminal_weight"] = b.task.terminal_weight;
  task["state_lower"] = b.task.state_lower;
  task["state_upper"] = b.task.state_upper;
  task["input_lower"] = b.task.input_lower;
  task["input_upper"] = b.task.input_upper;
  py::dict trial;
  trial["updates"] = c.trial.updates;
  trial["batch_size"] = c.trial.batch_size;
  trial["sample_budget"] = c.trial.sample_budget;
  trial["test_count"] = c.trial.test_references;
  trial["max_consecutive_failures"] = c.trial.max_consecutive_failures;
  trial["seed"] = c.seed;
  trial["trials"] = c.trials;
  py::dict d;
  d["nominal"] = std::const_pointer_cast<NominalModel>(b.nominal);
  d["real_model"] = std::const_pointer_cast<NominalModel>(b.real_model);
  d["real"] = std::const_pointer_cast<RealSystem>(b.real);
  d["policy"] = std::const_pointer_cast<MlpPolicy>(b.policy);
  d["training_references"] = std::const_pointer_cast<BoxReferenceSampler>(b.waypoints);
  d["test_references"] = std::const_pointer_cast<BoxReferenceSampler>(b.test_waypoints);
  d["task"] = task;
  d["trial"] = trial;
  d["learner_json"] = learner_settings_to_json(c.learner).dump();
  d["params"] = params;
  d["step_seconds"] = b.command_period;
  return d;
}

}  // namespace

void register_user_api(py::module_& m) {
  py::class_<NominalModel, std::shared_ptr<NominalModel>>(m, "NominalModel")
      .def_property_readonly("state_dim", &NominalModel::state_dim)
      .def_property_readonly("input_dim", &NominalModel::input_dim)
      .def("step", [](const NominalModel& f, const Vector& x, const Vector& u) {
        if (x.size() != f.state_dim() || u.size() != f.input_dim())
          throw InputError("step(x, u): wrong sizes");
        Vector y(f.state_dim());
        f.step(x, u, y);
        return y;
      }, py::arg("x"), py::arg("u"))
      .def("linearize", [](const NominalModel& f, const Vector& x, const Vector& u) {
        if (x.size() != f.state_dim() || u.size() != f.input_dim())
          throw InputError("linearize(x, u): wrong sizes");
        Vector y(f.state_dim());
        Matrix A(f.state_dim(), f.state_dim()), B(f.state_dim(), f.input_dim());
        f.linearize(x, u, y, A, B);
        return py::make_tuple(y, A, B);
      }, py::arg("x"), py::arg("u"));
  py::class_<GeneratedModel, NominalModel, std::shared_ptr<GeneratedModel>>(m, "GeneratedModel")
      .def(py::init<const std::string&, const std::string&, int, int>(), py::arg("library"),
           py::arg("name"), py::arg("state_dim"), py::arg("input_dim"));
  py::class_<LinearModel, NominalModel, std::shared_ptr<LinearModel>>(m, "LinearModel")
      .def(py::init<Matrix, Matrix, Vector>(), py::arg("A"), py::arg("B"), py::arg("c") = Vector());
  py::class_<PythonModel, NominalModel, std::shared_ptr<PythonModel>>(m, "PythonModel")
      .def(py::init<int, int, py::function, py::function>(), py::arg("state_dim"),
           py::arg("input_dim"), py::arg("step"), py::arg("linearize"));

  py::class_<MlpPolicy, std::shared_ptr<MlpPolicy>>(m, "MlpPolicy")
      .def(py::init<std::vector<int>, int, int, std::vector<int>>(), py::arg("layers"),
           py::arg("state_dim"), py::arg("reference_dim"), py::arg("reference_inputs"))
      .def_property_readonly("num_params", &MlpPolicy::num_params)
      .def_property_readonly("layers", &MlpPolicy::layers)
      .def_property_readonly("reference_inputs", &MlpPolicy::reference_inputs)
      .def("initial_parameters", [](const MlpPolicy& p, std::uint64_t seed) {
        Rng rng(seed, 0);
        return p.initial_parameters(rng);
      }, py::arg("seed"))
      .def("__call__", [](const MlpPolicy& p, const Vector& theta, const Vector& x, const Vector& ref) {
        if (theta.size() != p.num_params()) throw InputError("theta has the wrong size");
        return PolicyFunction(p, theta).call(x, ref);
      }, py::arg("theta"), py::arg("x"), py::arg("ref"))
      .def("save", [](const MlpPolicy& p, const std::string& path, const Vector& theta) {
        if (theta.size() != p.num_params()) throw InputError("theta has the wrong size");
        write_policy_file(path, p, theta);
      }, py::arg("path"), py::arg("theta"));
  py::class_<PolicyFunction>(m, "PolicyFunction")
      .def("__call__", &PolicyFunction::call, py::arg("x"), py::arg("ref"))
      .def_property_readonly("theta", &PolicyFunction::theta);

  py::class_<RealSystem, std::shared_ptr<RealSystem>>(m, "RealSystem")
      .def("rollout", [](const RealSystem& r, const MlpPolicy& p, const Vector& theta,
                         const Vector& x0, const Vector& ref, int horizon, std::uint64_t seed) {
        Trajectory t = r.rollout_seeded(p, theta, x0, ref, horizon, seed);
        if (!t.failure.empty()) throw std::runtime_error("rollout failed: " + t.failure);
        return py::make_tuple(Matrix(t.states.transpose()), Matrix(t.inputs.transpose()));
      }, py::arg("policy"), py::arg("theta"), py::arg("x0"), py::arg("ref"), py::arg("horizon"),
         py::arg("seed") = 0);
  py::class_<PythonRealSystem, RealSystem, std::shared_ptr<PythonRealSystem>>(m, "PythonRealSystem")
      .def(py::init<int, int, py::function, py::object>(), py::arg("state_dim"),
           py::arg("input_dim"), py::arg("rollout"), py::arg("failure_type"));
  py::class_<ModelRealSystem, RealSystem, std::shared_ptr<ModelRealSystem>>(m, "ModelRealSystem")
      .def(py::init<std::shared_ptr<const NominalModel>, double>(), py::arg("model"),
           py::arg("divergence_bound") = 1e6);
  py::class_<ExternalSystem, RealSystem, std::shared_ptr<ExternalSystem>>(m, "ExternalSystem")
      .def(py::init([](std::vector<std::string> command, double timeout,
                       std::shared_ptr<const MlpPolicy> policy, double startup_timeout,
                       std::string working_directory, int max_restarts, double shutdown_seconds,
                       int processes) {
             if (!policy) throw InputError("ExternalSystem: a policy is required");
             const int n = policy->state_dim(), mdim = policy->output_dim();
             ExternalProcessOptions o;
             o.startup_timeout_seconds = startup_timeout;
             o.working_directory = std::move(working_directory);
             o.max_restarts = max_restarts;
             o.shutdown_seconds = shutdown_seconds;
             o.processes = processes;
             return std::make_shared<ExternalSystem>(
                 std::move(command), timeout,
                 [policy](const Vector& th) { return policy_to_json(*policy, th); }, n, mdim,
                 nlohmann::json::object(), std::move(o));
           }),
           py::arg("command"), py::arg("timeout_seconds"), py::arg("policy"),
           py::arg("startup_timeout_seconds") = ExternalProcessOptions{}.startup_timeout_seconds,
           py::arg("working_directory") = ExternalProcessOptions{}.working_directory,
           py::arg("max_restarts") = ExternalProcessOptions{}.max_restarts,
           py::arg("shutdown_seconds") = ExternalProcessOptions{}.shutdown_seconds,
           py::arg("processes") = ExternalProcessOptions{}.processes);

  py::class_<ReferenceSampler, std::shared_ptr<ReferenceSampler>>(m, "ReferenceSampler")
      .def("sample", [](const ReferenceSampler& s, std::uint64_t seed) {
        Rng rng(seed, 0);
        return s.sample(rng);
      }, py::arg("seed"))
      .def("spread", &ReferenceSampler::spread);
  py::class_<BoxReferenceSampler, ReferenceSampler, std::shared_ptr<BoxReferenceSampler>>(
      m, "BoxReferenceSampler")
      .def(py::init<Vector, Vector>(), py::arg("lower"), py::arg("upper"));
  py::class_<PythonReferenceSampler, ReferenceSampler, std::shared_ptr<PythonReferenceSampler>>(
      m, "PythonReferenceSampler")
      .def(py::init<int, py::function, std::vector<Vector>>(), py::arg("state_dim"),
           py::arg("sample"), py::arg("spread") = std::vector<Vector>{});

  m.def("train_system", &train_system, py::arg("nominal"), py::arg("policy"), py::arg("real"),
        py::arg("horizon"), py::arg("initial_state"), py::arg("running_weight"),
        py::arg("terminal_weight"), py::arg("state_lower") = py::none(),
        py::arg("state_upper") = py::none(), py::arg("input_lower") = py::none(),
        py::arg("input_upper") = py::none(), py::arg("training_references"),
        py::arg("test_references"), py::arg("learner_json") = "{}", py::arg("updates") = 25,
        py::arg("batch_size") = 4, py::arg("sample_budget") = 0, py::arg("test_count") = 50,
        py::arg("max_consecutive_failures") = 6, py::arg("seed") = 0, py::arg("trials") = 1,
        py::arg("threads") = 2, py::arg("state_names") = std::vector<std::string>{},
        py::arg("input_names") = std::vector<std::string>{}, py::arg("step_seconds") = 1.0,
        py::arg("description_json") = "{}", py::arg("out"), py::arg("resume") = false,
        py::arg("quiet") = true, py::arg("on_evaluation") = nullptr, py::arg("export_qp") = "",
        "Trains an MLP policy on a user-defined system (hygipo.train_system).");
  m.def("quadcopter_problem", &quadcopter_problem, py::arg("config_path") = "",
        "The quadcopter benchmark of a config file as generic pieces for train_system.");
}
