// A nominal model compiled from generated C code: the CasADi code generator's calling
// convention (`casadi_real` = double, `casadi_int` = long long int), loaded from a shared
// library. The library holds two functions of (x, u) with dense outputs:
//   <name>_step(x, u) → x_next                 (n)
//   <name>_lin(x, u)  → x_next, A = ∂f/∂x, B = ∂f/∂u   (n, n×n, n×m; column-major)
// `hygipo.CasadiModel` (python/hygipo/system.py) writes and compiles such a library from a
// CasADi Function; a C++ user may point this class at one made by hand or by CasADi.
#pragma once

#include <memory>
#include <string>

#include "hygipo/interfaces.hpp"

namespace hygipo {

class GeneratedModel final : public NominalModel {
 public:
  /// Loads `library` (a path) and checks that both functions exist, take inputs of sizes
  /// n = state_dim and m = input_dim and return dense outputs of the sizes above; any
  /// mismatch is an InputError naming the function, the argument and both shapes.
  GeneratedModel(const std::string& library, const std::string& name, int state_dim,
                 int input_dim);
  ~GeneratedModel() override;
  GeneratedModel(const GeneratedModel&) = delete;
  GeneratedModel& operator=(const GeneratedModel&) = delete;

  int state_dim() const override { return n_; }
  int input_dim() const override { return m_; }
  /// A generated function that reports an error (non-zero return) yields NaN outputs, which
  /// the learner treats as numerical trouble (the step is rejected), never a crash.
  void step(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
            Eigen::Ref<Vector> x_next) const override;
  void linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                 Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A,
                 Eigen::Ref<Matrix> B) const override;

 private:
  struct Function;
  struct Library;
  std::unique_ptr<Library> library_;
  std::unique_ptr<Function> step_, lin_;
  int n_, m_;
};

}  // namespace hygipo
