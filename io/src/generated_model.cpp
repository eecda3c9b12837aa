#include "hygipo/generated_model.hpp"

#include <dlfcn.h>

#include <limits>
#include <vector>

#include "hygipo/types.hpp"

namespace hygipo {

namespace {
using casadi_int = long long int;
using EvalFn = int (*)(const double**, double**, casadi_int*, double*, int);
using WorkFn = int (*)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);
using CountFn = casadi_int (*)();
using SparsityFn = const casadi_int* (*)(casadi_int);
using RefFn = void (*)();
using CheckoutFn = int (*)();
using ReleaseFn = void (*)(int);
}  // namespace

struct GeneratedModel::Library {
  void* handle = nullptr;
  std::string path;
  ~Library() {
    if (handle) dlclose(handle);
  }
  void* symbol(const std::string& name, bool required) const {
    void* s = dlsym(handle, name.c_str());
    if (!s && required)
      throw InputError("nominal model library " + path + ": no function " + name +
                       " (expected the CasADi code generator's C API; see docs/your_system.md)");
    return s;
  }
};

/// One generated function: its entry points and work sizes. The work arrays are per thread
/// (the generated code keeps no state between calls except in `mem`, checked out per call).
struct GeneratedModel::Function {
  std::string name;
  EvalFn eval = nullptr;
  CheckoutFn checkout = nullptr;
  ReleaseFn release = nullptr;
  RefFn decref = nullptr;
  casadi_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0;

  Function(const Library& lib, const std::string& fn, const std::vector<std::pair<int, int>>& in,
           const std::vector<std::pair<int, int>>& out)
      : name(fn) {
    eval = reinterpret_cast<EvalFn>(lib.symbol(fn, true));
    auto work = reinterpret_cast<WorkFn>(lib.symbol(fn + "_work", true));
    auto n_in = reinterpret_cast<CountFn>(lib.symbol(fn + "_n_in", true));
    auto n_out = reinterpret_cast<CountFn>(lib.symbol(fn + "_n_out", true));
    auto sp_in = reinterpret_cast<SparsityFn>(lib.symbol(fn + "_sparsity_in", true));
    auto sp_out = reinterpret_cast<SparsityFn>(lib.symbol(fn + "_sparsity_out", true));
    checkout = reinterpret_cast<CheckoutFn>(lib.symbol(fn + "_checkout", false));
    release = reinterpret_cast<ReleaseFn>(lib.symbol(fn + "_release", false));
    if (auto incref = reinterpret_cast<RefFn>(lib.symbol(fn + "_incref", false))) incref();
    decref = reinterpret_cast<RefFn>(lib.symbol(fn + "_decref", false));
    const std::string where = "nominal model library " + lib.path + ", function " + fn;
    if (n_in() != static_cast<casadi_int>(in.size()) || n_out() != static_cast<casadi_int>(out.size()))
      throw InputError(where + ": has " + std::to_string(n_in()) + " inputs and " +
                       std::to_string(n_out()) + " outputs, expected " + std::to_string(in.size()) +
                       " and " + std::to_string(out.size()));
    // Sparsity pattern: {rows, cols, colind[cols + 1], row[nnz]}; dense means nnz = rows·cols.
    auto check = [&](const casadi_int* sp, std::pair<int, int> shape, const std::string& what) {
      const casadi_int rows = sp[0], cols = sp[1], nnz = sp[2 + cols];
      const std::string want = std::to_string(shape.first) + "×" + std::to_string(shape.second);
      const std::string got = std::to_string(rows) + "×" + std::to_string(cols);
      if (rows != shape.first || cols != shape.second)
        throw InputError(where + ": " + what + " is " + got + ", expected " + want);
      if (nnz != rows * cols)
        throw InputError(where + ": " + what + " is sparse (" + std::to_string(nnz) + " of " +
                         std::to_string(rows * cols) +
                         " entries stored); densify the outputs (casadi.densify) before generating");
    };
    for (size_t i = 0; i < in.size(); ++i) check(sp_in(i), in[i], "input " + std::to_string(i));
    for (size_t i = 0; i < out.size(); ++i) check(sp_out(i), out[i], "output " + std::to_string(i));
    if (work(&sz_arg, &sz_res, &sz_iw, &sz_w) != 0)
      throw InputError(where + ": its _work function reported an error");
  }
  ~Function() {
    if (decref) decref();
  }

  /// Evaluates with per-thread work arrays; false when the generated code reports an error.
  bool operator()(const double* const* args, double* const* res, int n_args, int n_res) const {
    thread_local std::vector<const double*> arg;
    thread_local std::vector<double*> out;
    thread_local std::vector<casadi_int> iw;
    thread_local std::vector<double> w;
    if (arg.size() < static_cast<size_t>(sz_arg)) arg.resize(sz_arg);
    if (out.size() < static_cast<size_t>(sz_res)) out.resize(sz_res);
    if (iw.size() < static_cast<size_t>(sz_iw)) iw.resize(sz_iw);
    if (w.size() < static_cast<size_t>(sz_w)) w.resize(sz_w);
    for (int i = 0; i < n_args; ++i) arg[i] = args[i];
    for (int i = 0; i < n_res; ++i) out[i] = res[i];
    const int mem = checkout ? checkout() : 0;
    const int status = eval(arg.data(), out.data(), iw.data(), w.data(), mem);
    if (release) release(mem);
    return status == 0;
  }
};

GeneratedModel::GeneratedModel(const std::string& library, const std::string& name,
                               int state_dim, int input_dim)
    : library_(std::make_unique<Library>()), n_(state_dim), m_(input_dim) {
  if (state_dim < 1 || input_dim < 1)
    throw InputError("GeneratedModel: state_dim and input_dim must be positive");
  library_->path = library;
  library_->handle = dlopen(library.c_str(), RTLD_NOW | RTLD_LOCAL);
  if (!library_->handle) {
    const char* e = dlerror();
    throw InputError("nominal model library " + library + ": cannot load (" +
                     (e ? std::string(e) : "unknown error") + ")");
  }
  const std::pair<int, int> x{n_, 1}, u{m_, 1};
  step_ = std::make_unique<Function>(*library_, name + "_step", std::vector{x, u}, std::vector{x});
  lin_ = std::make_unique<Function>(*library_, name + "_lin", std::vector{x, u},
                                    std::vector{x, std::pair{n_, n_}, std::pair{n_, m_}});
}

GeneratedModel::~GeneratedModel() {
  step_.reset();
  lin_.reset();
}

void GeneratedModel::step(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                          Eigen::Ref<Vector> x_next) const {
  // Ref<const Vector> and Ref<Vector> of a vector are contiguous (inner stride 1).
  const double* args[2] = {x.data(), u.data()};
  double* res[1] = {x_next.data()};
  if (!(*step_)(args, res, 2, 1)) x_next.setConstant(std::numeric_limits<double>::quiet_NaN());
}

void GeneratedModel::linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                               Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                               Eigen::Ref<Matrix> B) const {
  const double* args[2] = {x.data(), u.data()};
  // A and B may be blocks with an outer stride; the generated code writes dense column-major.
  thread_local Matrix a, b;
  a.resize(n_, n_);
  b.resize(n_, m_);
  double* res[3] = {x_next.data(), a.data(), b.data()};
  if (!(*lin_)(args, res, 2, 3)) {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    x_next.setConstant(nan);
    a.setConstant(nan);
    b.setConstant(nan);
  }
  A = a;
  B = b;
}

}  // namespace hygipo
