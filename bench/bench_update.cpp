// Benchmarks of one full HyGIPO update on the paper benchmark (4 rollouts × 400 steps, 1859
// parameters, state constraints on) and of its phases. Run: build/hygipo_bench
#include <benchmark/benchmark.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>
#include <string>

#include "hygipo/blas.hpp"
#include "hygipo/quadcopter/benchmark.hpp"
#include "hygipo/rng.hpp"

namespace {
using namespace hygipo;

struct Fixture {
  quad::BenchmarkConfig config;
  quad::Benchmark bench;
  Vector theta;
  std::vector<Trajectory> batch;
  explicit Fixture(int threads, const char* hessian_precision = "double") {
    config.learner.threads = threads;
    config.learner.hessian_precision = hessian_precision;
    if (const char* e = std::getenv("HYGIPO_BENCH_EPS")) config.learner.step_regularization = std::atof(e);
    config.trial.threads = threads;
    use_single_threaded_blas();
    bench = quad::make_benchmark(config);
    // A policy a few updates into training: start from the default init and take 3 updates so
    // the batch moves and constraints matter.
    Rng rng(0, 0), wrng(0, 1);
    theta = bench.policy->initial_parameters(rng);
    for (int i = 0; i < 4; ++i) {
      const Vector ref = bench.waypoints->sample(wrng);
      batch.push_back(bench.real->rollout(*bench.policy, theta, bench.task.initial_state, ref,
                                          bench.task.horizon));
    }
  }
};

/// The first update of a seed-0 training run (the learner itself taking the steps) whose QP
/// has state-constraint rows active, with the policy, batch and learner state (trust radius)
/// it starts from. `update` is its number (1-based).
UpdateProblem problem_of(const Fixture& f) {
  return UpdateProblem{f.bench.nominal, f.bench.policy, f.bench.task, f.config.learner, {}};
}

struct ConstrainedFixture : Fixture {
  double start_radius = 0;
  int update = 0;
  explicit ConstrainedFixture(int threads) : Fixture(threads) {
    Learner learner(problem_of(*this), 4);
    Rng wrng(0, 2);
    for (int u = 1; u <= 25; ++u) {
      batch.clear();
      for (int i = 0; i < 4; ++i)
        batch.push_back(bench.real->rollout(*bench.policy, theta, bench.task.initial_state,
                                            bench.waypoints->sample(wrng), bench.task.horizon));
      const double before = learner.trust_region().radius();
      Vector next = theta;
      const UpdateSummary rec = learner.update(batch, next);
      if (rec.final_attempt().qp_active_rows > 0) {
        start_radius = before;
        update = u;
        return;
      }
      theta = next;
    }
    throw std::runtime_error("no update with active rows in 25 updates");
  }
};

/// Per-phase times of the updates of one benchmark, reported as mean counters, and the last
/// update's QP counters.
struct PhaseTotals {
  double lin = 0, lifted = 0, build = 0, solve = 0, check = 0;
  void add(benchmark::State& state, const UpdateSummary& rec) {
    lin += rec.linearization_seconds;
    lifted += rec.lifted_seconds;
    build += rec.qp_build_seconds;
    solve += rec.qp_solve_seconds;
    check += rec.check_seconds;
    state.counters["qp_iter"] = rec.total_qp_iterations();
    state.counters["active_rows"] = rec.final_attempt().qp_active_rows;
    state.counters["active_bounds"] = rec.final_attempt().qp_active_bounds;
    state.counters["reopt"] = static_cast<double>(rec.attempts.size()) - 1;
    state.counters["ratio"] = rec.final_attempt().ratio;
  }
  void report(benchmark::State& state) const {
    const double it = static_cast<double>(state.iterations());
    state.counters["linearize_s"] = lin / it;
    state.counters["lifted_s"] = lifted / it;
    state.counters["qp_build_s"] = build / it;
    state.counters["qp_solve_s"] = solve / it;
    state.counters["tr_check_s"] = check / it;
  }
};

/// How the timed updates get their learner: a new one each (its workspace allocated and first
/// touched inside the update, as in a run's first update), or one learner made before the
/// loop and reused with its trust radius restored (its workspace warm, as in every later
/// update of a run). The reused learner must give the new learner's θ bit for bit.
enum class LearnerUse { Fresh, Reused };

void run_update_benchmark(benchmark::State& state, const Fixture& f, const double* start_radius,
                          LearnerUse use = LearnerUse::Fresh) {
  PhaseTotals phases;
  double rollout = 0;  // the batch's rollouts, one after another (not part of the update)
  std::vector<Trajectory> batch(4);
  auto roll_out = [&] {
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < 4; ++i)
      batch[i] = f.bench.real->rollout(*f.bench.policy, f.theta, f.bench.task.initial_state,
                                       f.batch[i].reference, f.bench.task.horizon);
    rollout += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  };
  std::unique_ptr<Learner> reused;
  double radius0 = 0;
  Vector theta_fresh;
  if (use == LearnerUse::Reused) {
    reused = std::make_unique<Learner>(problem_of(f), 4);
    if (start_radius) reused->trust_region().restore(*start_radius);
    radius0 = reused->trust_region().radius();
    // The reference step, from a new learner, and one untimed update to warm the workspace.
    Learner fresh(problem_of(f), 4);
    if (start_radius) fresh.trust_region().restore(*start_radius);
    roll_out();
    theta_fresh = f.theta;
    fresh.update(batch, theta_fresh);
    Vector theta = f.theta;
    reused->update(batch, theta);
    rollout = 0;
  }
  for (auto _ : state) {
    std::unique_ptr<Learner> made;
    Learner* learner = reused.get();
    if (learner) {
      learner->trust_region().restore(radius0);
    } else {
      made = std::make_unique<Learner>(problem_of(f), 4);
      if (start_radius) made->trust_region().restore(*start_radius);
      learner = made.get();
    }
    Vector theta = f.theta;
    roll_out();
    phases.add(state, learner->update(batch, theta));
    benchmark::DoNotOptimize(theta.data());
    if (reused && theta != theta_fresh) {
      state.SkipWithError("the reused learner's step differs from a new learner's");
      break;
    }
  }
  state.counters["rollout_s"] = rollout / static_cast<double>(state.iterations());
  phases.report(state);
}
void BM_FullUpdate(benchmark::State& state) {
  const Fixture f(static_cast<int>(state.range(0)));
  run_update_benchmark(state, f, nullptr);
}
BENCHMARK(BM_FullUpdate)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(3);

/// The constrained fixture's update (which update of its run it is, as a counter).
void run_constrained_benchmark(benchmark::State& state, LearnerUse use) {
  const ConstrainedFixture f(static_cast<int>(state.range(0)));
  run_update_benchmark(state, f, &f.start_radius, use);
  state.counters["update"] = f.update;
}

/// The first update of a training run with state-constraint rows active in the QP.
void BM_FullUpdateConstrained(benchmark::State& state) {
  run_constrained_benchmark(state, LearnerUse::Fresh);
}
BENCHMARK(BM_FullUpdateConstrained)
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);

/// The two fixtures with one learner reused across the timed updates (LearnerUse::Reused):
/// the update of a run after its first, whose workspace is allocated and warm; one run gives
/// the ratio against the new-learner times above.
void BM_FullUpdateReusedLearner(benchmark::State& state) {
  const Fixture f(static_cast<int>(state.range(0)));
  run_update_benchmark(state, f, nullptr, LearnerUse::Reused);
}
BENCHMARK(BM_FullUpdateReusedLearner)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(3);
void BM_FullUpdateConstrainedReusedLearner(benchmark::State& state) {
  run_constrained_benchmark(state, LearnerUse::Reused);
}
BENCHMARK(BM_FullUpdateConstrainedReusedLearner)
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);

/// The lifted recursion alone on one rollout of the paper fixture (400 steps, 1859 parameters,
/// the task's rows), workspace and outputs reused as in training, one thread; argument 0 =
/// the blocked kernel, 1 = the reference Eigen products, so one run gives their ratio.
void BM_LiftedRecursion(benchmark::State& state) {
  const Fixture f(1);
  const RecursionKernel kernel = state.range(0) == 0 ? RecursionKernel::blocked : RecursionKernel::reference;
  const Linearizer linearizer(*f.bench.nominal, *f.bench.policy, SensitivityRows::for_task(f.bench.task), kernel);
  LinearizationWorkspace ws(*f.bench.nominal, *f.bench.policy);
  LiftedSensitivities lifted;
  Matrix residuals;
  linearizer.compute(f.batch[0], f.theta, ws, lifted, residuals);
  double jacobians = 0, recursion = 0;
  for (auto _ : state) {
    const LinearizationTimings t = linearizer.compute(f.batch[0], f.theta, ws, lifted, residuals);
    jacobians += t.jacobians_seconds;
    recursion += t.recursion_seconds;
    benchmark::DoNotOptimize(lifted.cost_theta.data());
  }
  const double it = static_cast<double>(state.iterations());
  state.counters["blocked"] = linearizer.uses_blocked_kernel();
  state.counters["jacobians_s"] = jacobians / it;
  state.counters["recursion_s"] = recursion / it;
}
BENCHMARK(BM_LiftedRecursion)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(2);

/// f_A's linearization alone (x_next, A, B of the quadcopter's RK4 step by forward-mode AD)
/// at 256 states of a training rollout, argument = command substeps (1: paper_sim's f_A, 4:
/// paper_hardware's HeldInputModel, which composes 4 substep Jacobians). `s_per_call` is
/// the time of one linearize call.
void BM_NominalLinearize(benchmark::State& state) {
  quad::BenchmarkConfig config;
  config.command_substeps = static_cast<int>(state.range(0));
  const quad::Benchmark bench = quad::make_benchmark(config);
  Rng rng(0, 0), wrng(0, 1);
  const Vector theta = bench.policy->initial_parameters(rng);
  const Trajectory tr = bench.real->rollout(*bench.policy, theta, bench.task.initial_state,
                                            bench.waypoints->sample(wrng), bench.task.horizon);
  const NominalModel& fa = *bench.nominal;
  const int n = fa.state_dim(), m = fa.input_dim();
  const Index points = std::min<Index>(256, tr.inputs.cols());
  Vector x_next(n);
  Matrix A(n, n), B(n, m);
  double sink = 0;
  for (auto _ : state) {
    for (Index t = 0; t < points; ++t) {
      fa.linearize(tr.states.col(t), tr.inputs.col(t), x_next, A, B);
      sink += A(0, 0) + B(n - 1, m - 1);
    }
    benchmark::DoNotOptimize(sink);
  }
  state.counters["s_per_call"] = benchmark::Counter(
      static_cast<double>(points) * static_cast<double>(state.iterations()),
      benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}
BENCHMARK(BM_NominalLinearize)
    ->Arg(1)
    ->Arg(4)
    ->Unit(benchmark::kMicrosecond)
    ->UseRealTime()
    ->MinTime(1);

/// The dense form's two k × k kernels alone at the paper's size, as floors for the update's
/// QP build and setup: H = AᵀA over the batch's 4 · 400 · 3 = 4800 cost rows (syrk_lower_add,
/// k = 1859, `gflops` = k²·rows / time) and the Cholesky factor of that H (plus I), with 1 and
/// 2 threads. Random entries: the flop count does not depend on them.
void BM_CostHessianSyrk(benchmark::State& state) {
  use_single_threaded_blas();
  const int threads = static_cast<int>(state.range(0));
  const Index rows = 4800, k = 1859;
  Rng rng(0, 7);
  const Matrix A = Matrix::NullaryExpr(rows, k, [&] { return rng.uniform(-1.0, 1.0); });
  Matrix H(k, k);
  for (auto _ : state) {
    H.setZero();
    syrk_lower_add(A, 1.0, H, threads);
    benchmark::DoNotOptimize(H.data());
  }
  state.counters["gflops"] = benchmark::Counter(
      static_cast<double>(k) * static_cast<double>(k) * static_cast<double>(rows) / 1e9 *
          static_cast<double>(state.iterations()),
      benchmark::Counter::kIsRate);
}
BENCHMARK(BM_CostHessianSyrk)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(2);
void BM_HessianCholesky(benchmark::State& state) {
  use_single_threaded_blas();
  const int threads = static_cast<int>(state.range(0));
  const Index rows = 4800, k = 1859;
  Rng rng(0, 7);
  const Matrix A = Matrix::NullaryExpr(rows, k, [&] { return rng.uniform(-1.0, 1.0); });
  Matrix H0 = Matrix::Identity(k, k);
  syrk_lower_add(A, 1.0, H0, threads);
  Matrix H(k, k);
  for (auto _ : state) {
    state.PauseTiming();
    H = H0;
    state.ResumeTiming();
    if (!cholesky_lower_in_place(H.data(), k, H.outerStride(), threads)) {
      state.SkipWithError("not positive definite");
      break;
    }
    benchmark::DoNotOptimize(H.data());
  }
}
BENCHMARK(BM_HessianCholesky)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(2);

/// The same two fixtures with `learner.hessian_precision` "single" (the float32 cost Hessian),
/// so that one run gives the ratio against the double ones above. The constrained fixture's
/// update is chosen by the double learner, so both time the same update.
void BM_FullUpdateSingleHessian(benchmark::State& state) {
  const Fixture f(static_cast<int>(state.range(0)), "single");
  run_update_benchmark(state, f, nullptr);
}
BENCHMARK(BM_FullUpdateSingleHessian)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(3);
void BM_FullUpdateConstrainedSingleHessian(benchmark::State& state) {
  ConstrainedFixture f(static_cast<int>(state.range(0)));
  f.config.learner.hessian_precision = "single";
  run_update_benchmark(state, f, &f.start_radius);
  state.counters["update"] = f.update;
}
BENCHMARK(BM_FullUpdateConstrainedSingleHessian)
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime()
    ->MinTime(3);

/// Peak resident memory since the last reset_peak_memory(), bytes (Linux: VmHWM).
double peak_memory_bytes() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmHWM:", 0) == 0) return 1024.0 * std::stod(line.substr(6));
  return std::nan("");
}
void reset_peak_memory() { std::ofstream("/proc/self/clear_refs") << "5"; }

/// learner.qp_form of the scaling cases (`--qp-form=auto|dense|low_rank`).
std::string g_scaling_qp_form = "auto";
/// `--reused-learner`: the scaling cases time an update of a learner that has made one update
/// of the same batch before (its workspace allocated and warm, LearnerUse::Reused), and check
/// that it takes the new learner's step.
bool g_scaling_reused_learner = false;

/// Cost growth (issue 13 #4): one update of the first-update fixture with hidden layers
/// {h, h}, batch b and horizon N (args h, b, N), 2 threads; `peak_GB` is the process's peak
/// resident memory during fixture and update; `low_rank` 1 when the low-rank QP form ran.
void BM_ScalingUpdate(benchmark::State& state) {
  reset_peak_memory();
  const int h = static_cast<int>(state.range(0)), b = static_cast<int>(state.range(1));
  const int horizon = static_cast<int>(state.range(2));
  quad::BenchmarkConfig config;
  config.hidden_layers = {h, h};
  config.task.horizon = horizon;
  config.learner.threads = config.trial.threads = 2;
  config.learner.qp_form = g_scaling_qp_form;
  use_single_threaded_blas();
  const quad::Benchmark bench = quad::make_benchmark(config);
  Rng rng(0, 0), wrng(0, 1);
  const Vector theta0 = bench.policy->initial_parameters(rng);
  std::vector<Trajectory> batch;
  for (int i = 0; i < b; ++i)
    batch.push_back(bench.real->rollout(*bench.policy, theta0, bench.task.initial_state,
                                        bench.waypoints->sample(wrng), bench.task.horizon));
  PhaseTotals phases;
  bool low_rank = false;
  const UpdateProblem problem{bench.nominal, bench.policy, bench.task, config.learner, {}};
  for (auto _ : state) {
    if (g_scaling_reused_learner) state.PauseTiming();
    Learner learner(problem, b);
    Vector theta_first;
    if (g_scaling_reused_learner) {
      const double radius0 = learner.trust_region().radius();
      theta_first = theta0;
      learner.update(batch, theta_first);
      learner.trust_region().restore(radius0);
      state.ResumeTiming();
    }
    Vector theta = theta0;
    const UpdateSummary summary = learner.update(batch, theta);
    low_rank = summary.low_rank_qp;
    phases.add(state, summary);
    benchmark::DoNotOptimize(theta.data());
    if (g_scaling_reused_learner && theta != theta_first)
      state.SkipWithError("the reused learner's step differs from its first");
  }
  phases.report(state);
  state.counters["params"] = bench.policy->num_params();
  state.counters["peak_GB"] = peak_memory_bytes() / 1e9;
  state.counters["low_rank"] = low_rank;
}

}  // namespace

/// The scaling cases (up to 19 715 parameters, minutes each) run only with `--scaling`, so that
/// a plain `hygipo_bench` stays the quick per-commit comparison of the paper's update.
int main(int argc, char** argv) {
  bool scaling = false;
  int kept = 1;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg == "--scaling") {
      scaling = true;
    } else if (arg == "--reused-learner") {
      g_scaling_reused_learner = true;
    } else if (arg.rfind("--qp-form=", 0) == 0) {
      g_scaling_qp_form = arg.substr(10);
      if (g_scaling_qp_form != "auto" && g_scaling_qp_form != "dense" && g_scaling_qp_form != "low_rank") {
        std::fprintf(stderr, "--qp-form must be auto, dense or low_rank, got \"%s\"\n", g_scaling_qp_form.c_str());
        return 2;
      }
    } else {
      argv[kept++] = argv[i];
    }
  }
  argc = kept;
  if (scaling)
    benchmark::RegisterBenchmark("BM_ScalingUpdate", BM_ScalingUpdate)
        ->ArgsProduct({{32, 64, 128}, {4, 16}, {100, 400}})
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime()
        ->Iterations(1);
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
