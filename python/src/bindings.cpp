// Python bindings (module hygipo._core): the simulated systems, policy evaluation and files,
// the test protocol, the trainer (the CLI's own code path) and a batched simulator for
// vectorized environments. Arrays are float64 NumPy arrays; states follow the spec's order
// x = [p, R (row-major), v, ω].
#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <random>

#include "hygipo/policy_file.hpp"
#include "hygipo/commands.hpp"
#include "hygipo/blas.hpp"
#include "hygipo/experiment.hpp"
#include "hygipo/learner.hpp"
#include "hygipo/qp_export.hpp"
#include "hygipo/model_system.hpp"
#include "hygipo/quadcopter/benchmark.hpp"

namespace py = pybind11;
using namespace hygipo;
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

namespace {

quad::BenchmarkConfig config_or_default(const std::string& path) {
  return path.empty() ? quad::BenchmarkConfig{} : quad::load_config(path);
}

/// One quadcopter (f_A's parameters with mass and inertia scaled) and the benchmark's policy
/// and task, as configured by a config file (default: the spec).
class Simulator {
 public:
  Simulator(double mass_scale, double inertia_scale, const std::string& config_path)
      : cfg_(config_or_default(config_path)) {
    if (!(mass_scale > 0) || !(inertia_scale > 0))
      throw InputError("mass_scale and inertia_scale must be > 0");
    cfg_.real_mass_scale = mass_scale;
    cfg_.real_inertia_scale = inertia_scale;
    bench_ = quad::make_benchmark(cfg_);
  }
  /// x_{t+1} = f(x_t, v_cmd) (controller, zero-order hold, one RK4 step).
  Vector step(const Vector& x, const Vector& v_cmd) const {
    check_size(x, 18, "x");
    check_size(v_cmd, 3, "v_cmd");
    Vector next(18);
    bench_.real_model->step(x, v_cmd, next);
    return next;
  }
  /// The onboard controller's wrench (thrust [N], body torques [N m]) at state x for command
  /// v_cmd [m/s]: the Mellinger law of spec §2 with the config's controller settings, the very
  /// code f_A runs. A simulator that flies the controller itself (an adapter) calls this.
  Vector controller(const Vector& x, const Vector& v_cmd) const {
    const auto [xs, us] = controller_arguments(x, v_cmd);
    const auto wr = quad::mellinger<double>(cfg_.nominal.controller, cfg_.nominal.body.gravity, xs, us);
    Vector out(4);
    out << wr.thrust, wr.torque;
    return out;
  }
  /// The controller's set-point at state x for command v_cmd: [F_T (N), R_d row-major (9)], the
  /// desired attitude (body → world, yaw 0) that the torque law of `controller` tracks. An
  /// adapter hands it to a simulator's own attitude controller.
  Vector attitude_setpoint(const Vector& x, const Vector& v_cmd) const {
    const auto [xs, us] = controller_arguments(x, v_cmd);
    const auto sp =
        quad::mellinger_setpoint<double>(cfg_.nominal.controller, cfg_.nominal.body.gravity, xs, us);
    Vector out(10);
    out[0] = sp.thrust;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) out[1 + 3 * r + c] = sp.attitude(r, c);
    return out;
  }
  /// (states (N+1)×18, policy outputs (N+1)×3) from the spec's start state, as `hygipo rollout`.
  py::tuple rollout(const Vector& theta, const Vector& waypoint) const {
    check_theta(theta);
    check_size(waypoint, 3, "waypoint");
    const Vector ref = quad::waypoint_reference(waypoint);
    const Trajectory tr = bench_.real->rollout(*bench_.policy, theta, bench_.task.initial_state,
                                               ref, bench_.task.horizon);
    RowMatrix states = tr.states.transpose();
    RowMatrix outputs(tr.states.cols(), 3);
    auto data = bench_.policy->make_data();
    Vector u(3);
    for (Index t = 0; t < tr.states.cols(); ++t) {
      bench_.policy->evaluate(tr.states.col(t), ref, theta, *data, u);
      outputs.row(t) = u.transpose();
    }
    return py::make_tuple(states, outputs);
  }
  /// Cost J and terminal distance per waypoint (rows of `waypoints`, n×3).
  py::dict evaluate(const Vector& theta, const RowMatrix& waypoints) const {
    check_theta(theta);
    if (waypoints.cols() != 3) throw InputError("waypoints must be an n×3 array");
    Vector cost(waypoints.rows()), dist(waypoints.rows());
    for (Index i = 0; i < waypoints.rows(); ++i) {
      const Vector p = waypoints.row(i).transpose();
      const Trajectory tr = bench_.real->rollout(*bench_.policy, theta, bench_.task.initial_state,
                                                 quad::waypoint_reference(p), bench_.task.horizon);
      cost[i] = bench_.task.cost(tr);
      dist[i] = (tr.states.col(tr.states.cols() - 1).head<3>() - p).norm();
    }
    py::dict d;
    d["cost"] = cost;
    d["terminal_distance"] = dist;
    return d;
  }
  Vector policy_output(const Vector& theta, const Vector& x, const Vector& waypoint) const {
    check_theta(theta);
    check_size(x, 18, "x");
    check_size(waypoint, 3, "waypoint");
    auto data = bench_.policy->make_data();
    Vector u(3);
    bench_.policy->evaluate(x, quad::waypoint_reference(waypoint), theta, *data, u);
    return u;
  }
  Vector initial_parameters(std::uint64_t seed) const {
    Rng rng(seed, 0);  // the trainer's initialization stream for trial seed `seed`
    return bench_.policy->initial_parameters(rng);
  }
  /// The test waypoints of trial seed `seed` (the trainer's test stream), count×3.
  RowMatrix test_waypoints(std::uint64_t seed, int count) const {
    const TrialState s = initial_trial_state(0, seed, *bench_.policy, *bench_.test_waypoints, count,
                                            cfg_.learner.trust_region);
    RowMatrix w(count, 3);
    for (int i = 0; i < count; ++i) w.row(i) = s.test_references[i].head<3>().transpose();
    return w;
  }
  Vector start_state() const { return bench_.task.initial_state; }
  int horizon() const { return bench_.task.horizon; }
  double dt() const { return cfg_.nominal.dt * cfg_.command_substeps; }  // command period
  double controller_period() const { return cfg_.nominal.dt; }  // the onboard controller's step
  double command_limit() const { return cfg_.nominal.controller.command_limit; }
  double terminal_weight() const { return cfg_.task.terminal_position_weight; }
  double running_weight() const { return cfg_.task.running_position_weight; }
  RowMatrix waypoint_box() const {
    RowMatrix b(2, 3);
    b.row(0) = cfg_.task.waypoint_low.transpose();
    b.row(1) = cfg_.task.waypoint_high.transpose();
    return b;
  }
  void save_policy(const std::string& path, const Vector& theta) const {
    check_theta(theta);
    write_policy_file(path, *bench_.policy, theta);
  }
  const quad::BenchmarkConfig& config() const { return cfg_; }

  /// One learner update (the CLI's code) on a batch flown on the real system with θ to the given
  /// waypoints (B × 3), `threads` threads: the new θ, the update's phase times [s], the batch
  /// (states (N+1)×18 and raw outputs N×3 per rollout) and the first attempt's QP as the
  /// learner solved it — min ½zᵀHz + gᵀz s.t. lower ≤ z ≤ upper, lo ≤ C z ≤ hi — with its
  /// solution and objective. For references that time or re-solve the same update.
  /// `warm`: the learner first runs the same update once (its workspace allocated and touched,
  /// as in every update of a run after the first) and its trust radius is restored, so the
  /// reported update solves the same QP as a new learner's.
  py::dict update(const Vector& theta, const RowMatrix& waypoints, int threads, bool warm) const {
    check_theta(theta);
    if (waypoints.cols() != 3 || waypoints.rows() < 1)
      throw InputError("waypoints must be a B × 3 array with B ≥ 1");
    if (threads < 1) throw InputError("threads must be >= 1");
    quad::BenchmarkConfig cfg = cfg_;
    cfg.learner.threads = cfg.trial.threads = threads;
    use_single_threaded_blas();
    const int b = static_cast<int>(waypoints.rows());
    std::vector<Trajectory> batch;
    for (int i = 0; i < b; ++i)
      batch.push_back(bench_.real->rollout(*bench_.policy, theta, bench_.task.initial_state,
                                           quad::waypoint_reference(waypoints.row(i).transpose()),
                                           bench_.task.horizon));
    Learner learner(UpdateProblem{bench_.nominal, bench_.policy, bench_.task, cfg.learner, {}}, b);
    if (warm) {
      const double radius0 = learner.trust_region().radius();
      Vector warmed = theta;
      learner.update(batch, warmed);
      learner.trust_region().restore(radius0);
    }
    py::dict qp;
    learner.set_qp_observer([&](const QpSnapshot& q) {
      if (q.attempt != 0) return;
      io::StackedRows stacked = io::stack_rows(q.rows, q.hessian.cols());
      Matrix H = q.hessian.selfadjointView<Eigen::Lower>();
      qp["H"] = H;
      qp["g"] = q.gradient;
      qp["lower"] = q.lower;
      qp["upper"] = q.upper;
      qp["C"] = std::move(stacked.C);
      qp["lo"] = std::move(stacked.lo);
      qp["hi"] = std::move(stacked.hi);
      qp["z"] = q.result.z;
      qp["objective"] = q.result.objective;
      qp["status"] = to_string(q.result.status);
      qp["setup_seconds"] = q.setup_seconds;
      qp["solve_seconds"] = q.solve_seconds;
    });
    Vector next = theta;
    const UpdateSummary u = learner.update(batch, next);
    py::list states, outputs;
    for (const Trajectory& tr : batch) {
      states.append(RowMatrix(tr.states.transpose()));
      outputs.append(RowMatrix(tr.inputs.transpose()));
    }
    py::dict seconds;
    seconds["total"] = u.total_seconds;
    seconds["linearization"] = u.linearization_seconds;
    seconds["lifted"] = u.lifted_seconds;
    seconds["qp_build"] = u.qp_build_seconds;
    seconds["qp_solve"] = u.qp_solve_seconds;
    seconds["check"] = u.check_seconds;
    py::dict out;
    out["theta"] = next;
    out["outcome"] = std::string(to_string(u.outcome));
    out["attempts"] = static_cast<int>(u.attempts.size());
    out["seconds"] = seconds;
    out["states"] = states;
    out["outputs"] = outputs;
    out["qp"] = qp;
    return out;
  }

 private:
  static void check_size(const Vector& v, Index n, const char* what) {
    if (v.size() != n)
      throw InputError(std::string(what) + " must have " + std::to_string(n) + " entries, got " +
                       std::to_string(v.size()));
  }
  static std::pair<Eigen::Matrix<double, 18, 1>, Eigen::Vector3d> controller_arguments(
      const Vector& x, const Vector& v_cmd) {
    check_size(x, 18, "x");
    check_size(v_cmd, 3, "v_cmd");
    return {x, v_cmd};
  }
  void check_theta(const Vector& theta) const {
    check_size(theta, bench_.policy->num_params(), "theta");
  }
  quad::BenchmarkConfig cfg_;
  quad::Benchmark bench_;
};

/// n independent quadcopters stepped together (one call, GIL released): the engine of the
/// vectorized environment. Each has its own state, waypoint, step count and mass/inertia scale.
/// Reward of a step from x_t: −w|p_t − p_ref|², plus −W|p_N − p_ref|² on the step that reaches
/// t = N (so that −Σ rewards = J); the episode ends there.
class BatchSimulator {
 public:
  BatchSimulator(int n, const std::string& config_path) : cfg_(config_or_default(config_path)) {
    if (n < 1) throw InputError("num_envs must be >= 1");
    cfg_.validate();
    const quad::Benchmark b = quad::make_benchmark(cfg_);
    start_ = b.task.initial_state;
    horizon_ = b.task.horizon;
    dyn_.assign(n, quad::QuadDynamics{cfg_.nominal});
    x_ = RowMatrix(n, 18);
    ref_ = RowMatrix::Zero(n, 3);
    t_.assign(n, 0);
    for (int i = 0; i < n; ++i) x_.row(i) = start_.transpose();
  }
  int num_envs() const { return static_cast<int>(dyn_.size()); }
  /// Resets env i to the start state with a waypoint and f's mass/inertia scale factors.
  void reset(int i, const Vector& waypoint, double mass_scale, double inertia_scale) {
    check(i);
    if (waypoint.size() != 3) throw InputError("waypoint must have 3 entries");
    if (!(mass_scale > 0) || !(inertia_scale > 0))
      throw InputError("mass_scale and inertia_scale must be > 0");
    quad::QuadDynamics d{cfg_.nominal};
    d.params.body.mass *= mass_scale;
    d.params.body.inertia *= inertia_scale;
    dyn_[i] = d;
    x_.row(i) = start_.transpose();
    ref_.row(i) = waypoint.transpose();
    t_[i] = 0;
  }
  /// Steps every env with its row of `actions` (velocity commands, n×3). Returns (rewards,
  /// done) and leaves the new states in states(); done envs must be reset before stepping on.
  py::tuple step(const RowMatrix& actions) {
    const int n = num_envs();
    if (actions.rows() != n || actions.cols() != 3)
      throw InputError("actions must be an array of shape (" + std::to_string(n) + ", 3)");
    Vector rewards(n);
    std::vector<bool> done(n);
    bool bad = false;
    {
      py::gil_scoped_release release;
      for (int i = 0; i < n; ++i) {
        if (t_[i] >= horizon_) {
          bad = true;
          continue;
        }
        using V18 = Eigen::Matrix<double, 18, 1>;
        const V18 x = x_.row(i).transpose();
        const Eigen::Vector3d u = actions.row(i).transpose();
        const Eigen::Vector3d p_ref = ref_.row(i).transpose();
        double r = -cfg_.task.running_position_weight * (x.head<3>() - p_ref).squaredNorm();
        V18 next = x;
        for (int k = 0; k < cfg_.command_substeps; ++k) next = dyn_[i].step<double>(next, u);
        x_.row(i) = next.transpose();
        ++t_[i];
        done[i] = t_[i] >= horizon_;
        if (done[i]) r -= cfg_.task.terminal_position_weight * (next.head<3>() - p_ref).squaredNorm();
        rewards[i] = r;
      }
    }
    if (bad) throw InputError("step() on an env whose episode has ended: reset it first");
    return py::make_tuple(rewards, done);
  }
  /// Observations [x (18), p_ref (3)] of all envs, n×21.
  RowMatrix observations() const {
    RowMatrix o(num_envs(), 21);
    o.leftCols(18) = x_;
    o.rightCols(3) = ref_;
    return o;
  }
  const RowMatrix& states() const { return x_; }
  std::vector<int> steps() const { return t_; }
  int horizon() const { return horizon_; }

 private:
  void check(int i) const {
    if (i < 0 || i >= num_envs()) throw InputError("env index out of range");
  }
  quad::BenchmarkConfig cfg_;
  Vector start_;
  int horizon_ = 0;
  std::vector<quad::QuadDynamics> dyn_;
  RowMatrix x_, ref_;
  std::vector<int> t_;
};

int train_entry(const std::string& config_path, const std::string& out_dir,
                const std::string& resume_dir, long long seed, int threads, int trials,
                int updates, const std::vector<std::string>& overrides, bool quiet,
                bool no_plots, int concurrent_trials) {
  app::TrainOptions o;
  o.config_path = config_path;
  o.out_dir = out_dir;
  o.resume_dir = resume_dir;
  o.seed = seed;
  o.threads = threads;
  o.trials = trials;
  o.updates = updates;
  o.overrides = overrides;
  o.quiet = quiet;
  o.no_plots = no_plots;
  o.concurrent_trials = concurrent_trials;
  py::gil_scoped_release release;
  return app::run_train(o);
}

}  // namespace

void register_user_api(py::module_& m);  // user_bindings.cpp
void register_qp_api(py::module_& m);    // qp_bindings.cpp

PYBIND11_MODULE(_core, m) {
  m.doc() = "hygipo C++ core: simulators, policy, test protocol, trainer";
  py::register_exception<InputError>(m, "InputError", PyExc_ValueError);

  py::class_<Simulator>(m, "Simulator")
      .def(py::init<double, double, const std::string&>(), py::arg("mass_scale") = 1.2,
           py::arg("inertia_scale") = 0.8, py::arg("config") = "")
      .def("step", &Simulator::step, py::arg("x"), py::arg("v_cmd"))
      .def("controller", &Simulator::controller, py::arg("x"), py::arg("v_cmd"))
      .def("attitude_setpoint", &Simulator::attitude_setpoint, py::arg("x"), py::arg("v_cmd"))
      .def("rollout", &Simulator::rollout, py::arg("theta"), py::arg("waypoint"))
      .def("evaluate", &Simulator::evaluate, py::arg("theta"), py::arg("waypoints"))
      .def("policy_output", &Simulator::policy_output, py::arg("theta"), py::arg("x"),
           py::arg("waypoint"))
      .def("initial_parameters", &Simulator::initial_parameters, py::arg("seed"))
      .def("test_waypoints", &Simulator::test_waypoints, py::arg("seed"), py::arg("count") = 50)
      .def("save_policy", &Simulator::save_policy, py::arg("path"), py::arg("theta"))
      .def_property_readonly("start_state", &Simulator::start_state)
      .def_property_readonly("horizon", &Simulator::horizon)
      .def_property_readonly("dt", &Simulator::dt)
      .def_property_readonly("controller_period", &Simulator::controller_period)
      .def_property_readonly("command_limit", &Simulator::command_limit)
      .def_property_readonly("running_weight", &Simulator::running_weight)
      .def_property_readonly("terminal_weight", &Simulator::terminal_weight)
      .def_property_readonly("waypoint_box", &Simulator::waypoint_box)
      .def("update", &Simulator::update, py::arg("theta"), py::arg("waypoints"),
           py::arg("threads") = 2, py::arg("warm") = false);

  py::class_<BatchSimulator>(m, "BatchSimulator")
      .def(py::init<int, const std::string&>(), py::arg("num_envs"), py::arg("config") = "")
      .def_property_readonly("num_envs", &BatchSimulator::num_envs)
      .def_property_readonly("horizon", &BatchSimulator::horizon)
      .def("reset", &BatchSimulator::reset, py::arg("index"), py::arg("waypoint"),
           py::arg("mass_scale") = 1.0, py::arg("inertia_scale") = 1.0)
      .def("step", &BatchSimulator::step, py::arg("actions"))
      .def("observations", &BatchSimulator::observations)
      .def("states", &BatchSimulator::states)
      .def("steps", &BatchSimulator::steps);

  m.def("load_policy", [](const std::string& path) {
    const PolicyFile pf = read_policy_file(path);
    return py::make_tuple(pf.theta, pf.layers);
  }, py::arg("path"), "Reads a hygipo-policy JSON file: (theta, layers).");
  m.def("run_train", &train_entry, py::arg("config") = "", py::arg("out") = "",
        py::arg("resume") = "", py::arg("seed") = -1, py::arg("threads") = 0,
        py::arg("trials") = 0, py::arg("updates") = -1,
        py::arg("overrides") = std::vector<std::string>{}, py::arg("quiet") = true,
        py::arg("no_plots") = true, py::arg("concurrent_trials") = 0,
        "The CLI's `hygipo train` (same code path).");
  register_user_api(m);
  register_qp_api(m);
}
