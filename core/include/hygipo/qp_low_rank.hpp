// The update QP in its low-rank form, for when the cost has fewer rows than the policy has
// parameters:
//     min ½ zᵀ(D + AᵀA)z + gᵀz   s.t.   lb ≤ z ≤ ub,   lo ≤ C z ≤ hi (row blocks),
// with D diagonal positive (the damping) and A the m stacked, weighted cost rows (m ≪ n). H is
// never formed: memory is O(m·n), not O(n²).
//
// Method (docs/algorithm.md, "Low-rank form"). With y = Az and a working set W of rows held as
// equalities C_W z = t_W, the Lagrangian dual in (ν, κ) ∈ R^m × R^|W| is
//     φ(ν, κ) = −½|ν|² − κᵀt + min_{lb≤z≤ub} [½ zᵀDz + (g + Aᵀν + C_Wᵀκ)ᵀz],
// whose inner minimiser is z(ν, κ) = clip(−(g + Aᵀν + C_Wᵀκ) ⊘ d, lb, ub) coordinate by
// coordinate. φ is concave, piecewise quadratic and C¹, with ∇φ = (Az − ν, C_W z − t) and
// generalized Hessian −(diag(I, 0) + E_F D_F⁻¹ E_Fᵀ), E = [A; C_W], F the unclipped coordinates.
// A semismooth Newton method with an Armijo line search along the projected arc (κ is
// sign-constrained: σ_r κ_r ≥ 0) maximizes it. Its Newton systems are factored in the rows'
// space ((m + |W|)², A_F D_F⁻¹ A_Fᵀ updated with the columns that joined or left F; by default
// that block and its factor in float32, QpSettings::low_rank_newton_precision) or, when
// |F| ≤ m/2, in the free coordinates' space (M = I + UᵀU, Woodbury). In ν, φ is strongly
// concave (modulus 1), so the iteration converges globally, and once F is right one full step
// is exact. An outer loop adds the most violated rows (peaks of their runs) to W until z is a
// KKT point of the full problem.
#pragma once

#include <memory>
#include <vector>

#include "hygipo/qp.hpp"

namespace hygipo {

/// Solves the low-rank QP for several boxes after one setup (each solve after the first starts
/// from the previous solve's ν, κ and working rows). Borrowing as QpSolver: A, d and g must stay
/// alive and unchanged until the next setup().
class LowRankQpSolver {
 public:
  LowRankQpSolver();
  ~LowRankQpSolver();
  LowRankQpSolver(const LowRankQpSolver&) = delete;
  LowRankQpSolver& operator=(const LowRankQpSolver&) = delete;

  /// H = diag(d) + AᵀA (A: m × n, d > 0), gradient g; forgets the previous warm start.
  /// `threads` OpenMP threads share the products with A (results do not depend on it).
  void setup(const Matrix& A, const Vector& d, const Vector& g, int threads = 1);
  /// As QpSolver::solve. `settings` supplies max_iterations (Newton iterations over all
  /// rounds), dual_tol (stopping test on ∇φ), row_violation_tol and box_violation_tol.
  void solve(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
             const QpSettings& settings, QpResult& out);
  QpResult solve(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
                 const QpSettings& settings);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace hygipo
