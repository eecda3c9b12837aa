// Time of one f_A call (step, linearize) of the quadcopter: the native templated model with
// forward-mode AD (QuadModel) against CasADi-generated code loaded by GeneratedModel — in C++,
// without the Python call overhead. The library comes from hygipo.quadcopter_casadi (see
// bench/casadi_vs_native.py, which builds and runs this with --calls).
//
//   f_a_calls LIBRARY NAME [CALLS]
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <vector>

#include "hygipo/generated_model.hpp"
#include "hygipo/quadcopter/benchmark.hpp"

using namespace hygipo;

namespace {

/// Best of 5 repetitions of `calls` calls, in µs per call; the sum of outputs defeats dead-code
/// elimination.
template <class F>
double per_call_us(int calls, F&& f) {
  double best = 1e300;
  for (int rep = 0; rep < 5; ++rep) {
    const auto t0 = std::chrono::steady_clock::now();
    for (int k = 0; k < calls; ++k) f(k);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    best = std::min(best, 1e6 * s / calls);
  }
  return best;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s LIBRARY NAME [CALLS]\n", argv[0]);
    return 2;
  }
  const int calls = argc > 3 ? std::atoi(argv[3]) : 20000;
  const quad::Benchmark b = quad::make_benchmark(quad::BenchmarkConfig{});
  const GeneratedModel gen(argv[1], argv[2], 18, 3);
  // 64 hover-like states (R = I, random p, v, ω) and commands inside the clamp.
  std::mt19937_64 rng(0);
  std::uniform_real_distribution<double> U(-0.5, 0.5);
  std::vector<Vector> xs, us;
  for (int i = 0; i < 64; ++i) {
    Vector x = quad::hover_state(Eigen::Vector3d(U(rng) + 0.5, U(rng) + 0.5, U(rng) + 0.6));
    for (int j = 12; j < 18; ++j) x[j] = U(rng);
    xs.push_back(x);
    us.push_back(Vector::NullaryExpr(3, [&](Index) { return 2 * U(rng); }));
  }
  Vector y(18);
  Matrix A(18, 18), B(18, 3);
  double sink = 0;
  const NominalModel* models[2] = {b.nominal.get(), &gen};
  const char* names[2] = {"native AD", "CasADi generated"};
  for (int i = 0; i < 2; ++i) {
    const NominalModel& f = *models[i];
    const double step = per_call_us(calls, [&](int k) {
      f.step(xs[k & 63], us[k & 63], y);
      sink += y[0];
    });
    const double lin = per_call_us(calls, [&](int k) {
      f.linearize(xs[k & 63], us[k & 63], y, A, B);
      sink += A(0, 0) + B(17, 2);
    });
    std::printf("%-18s step %7.3f µs   linearize %7.3f µs\n", names[i], step, lin);
  }
  std::printf("(checksum %.3e)\n", sink);
  return 0;
}
