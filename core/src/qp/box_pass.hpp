// The box pass of the QP solver (internal): a primal-dual active-set method on the bounds with
// the working-set rows as inequalities.
#pragma once

#include <cstdint>
#include <vector>

#include "hygipo/qp.hpp"
#include "nonnegative_qp.hpp"
#include "subset_cholesky.hpp"

namespace hygipo::qp_detail {

/// mean(diag H) is floored here before dividing by it (H = 0 would otherwise give c = ∞).
constexpr double kDiagonalMeanFloor = 1e-300;

/// Storage of the PDAS iterations, kept between calls (capacity n).
struct BoxPassWorkspace {
  Vector mu, z_fixed, hz_fixed, z_free;
  /// The z_fixed that hz_fixed = H_·A z_A was last brought up to date with (within one call),
  /// and H_·F z_F of the current iterate.
  Vector hz_fixed_at, hz_free;
  // Buffers whose used part changes size every iteration; they only grow (Eigen would
  // reallocate a matrix on every size change).
  Matrix Ve;          ///< L⁻¹Eᵀ (n × nw)
  Matrix V, S, Z, Ef; ///< range-space V = L⁻¹Nᵀ, its Gram matrix; null-space Z and E_F
  Matrix HiEt;        ///< H⁻¹Eᵀ (n × nw), for range-space solves through H⁻¹
  /// Leading columns of Ve and HiEt that hold the current rows of E. The block phase only
  /// appends rows, so the columns persist across its rounds; a call computes the missing ones.
  Index ve_cols = 0, hiet_cols = 0;
  void forget_row_columns() { ve_cols = hiet_cols = 0; }
  /// Row j of E was negated (it holds its other bound now): so are its columns, exactly.
  void negate_row_column(Index j) {
    if (j < ve_cols) Ve.col(j) = -Ve.col(j);
    if (j < hiet_cols) HiEt.col(j) = -HiEt.col(j);
  }
  Vector rhs, lambda, shift, r2, schur_rhs;
  /// The rows' multipliers y ≥ 0 of each iteration (the rows as inequalities): their Schur
  /// complement, its right-hand side and the small QP (NonnegativeQp).
  Matrix row_schur;
  Vector row_rhs, row_y;
  NonnegativeQp row_qp;
  std::vector<int> next;
  /// Fingerprints of the active sets already tried in this call (cycle detection).
  std::vector<std::uint64_t> seen;
  Vector pn_r, pn_d, pn_z, pn_hz, pn_dir;  ///< projected Newton: gradient, step, trial point, H·z
  std::vector<char> is_free;
  std::vector<Index> free_sorted, fixed_idx;
};

/// What the PDAS iterations need besides H and g.
struct PdasContext {
  const Matrix& L_full;        ///< H = LLᵀ
  const Vector& z_unconstrained;  ///< −H⁻¹g
  SubsetCholesky& chol;        ///< factor of H_FF (null-space solves)
  UnitSolves& units;           ///< L⁻¹e_i (range-space solves)
  InverseHessian& inverse;     ///< H⁻¹ (range-space solves once it pays for itself)
  BoxPassWorkspace& ws;
  /// Threads of the Gram products (syrk_lower_add), bitwise the same for any count.
  int threads = 1;
  bool used_inverse = false;   ///< set when a range-space step used H⁻¹
};

/// Primal-dual active-set method (Hintermüller, Ito & Kunisch 2002) for the box problem with
/// working rows,  min ½zᵀHz + gᵀz  s.t.  lb ≤ z ≤ ub,  E z ≤ e.
/// With μ = −(Hz + g + Eᵀy), index i is active at ub when z_i + cμ_i > ub_i (at lb when < lb_i);
/// each iteration solves the problem with the active bounds A at equality and the rows as
/// inequalities: the rows' multipliers y ≥ 0 minimize ½yᵀSy − bᵀy (a small QP, NonnegativeQp)
/// with S the rows' Schur complement after the bounds are eliminated, so the rows' signs are
/// decided at every iteration together with the bounds (where all y > 0 this is the equality
/// solve N z = b with N = [e_iᵀ (i ∈ A); E]). Each iteration's linear algebra takes whichever
/// way is cheaper:
///  - null space: the Cholesky factor of H_FF (updated when F changes little), z_F from
///    H_FF z_F = −g_F − H_FA z_A and the rows through S = E_F H_FF⁻¹ E_Fᵀ;
///  - range space: the factor of the full H, V = L⁻¹Nᵀ, λ = (VᵀV)⁻¹(N z_u − b) and
///    z = z_u − L⁻ᵀVλ with z_u the unconstrained minimiser; λ holds μ_A and y, and S is the
///    trailing block of VᵀV's factor (bounds ordered first). Once H⁻¹ is formed
///    (InverseHessian's rule), VᵀV = N H⁻¹ Nᵀ is gathered from it and z = z_u − H⁻¹Nᵀλ.
/// A fixed point satisfies the KKT conditions. `active` holds σ per variable (+1 ub, −1 lb,
/// 0 free). PDAS converges in finitely many steps when H is an M-matrix; for the update's dense H
/// it usually settles in 2–20 iterations but may also cycle, so the iterations stop when an
/// active set repeats (compared by a 64-bit fingerprint) rather than after a small fixed count.
/// Without rows (E empty) a repeat starts projected_newton once, whose final active set PDAS
/// then solves and checks; PDAS alone fails on most problems with H of low rank and most bounds
/// active (fewer cost rows than parameters).
/// Returns why it stopped short of a fixed point: the active set repeated or did not settle within
/// pdas_max_iter, the rows cannot be met with the fixed variables (a KKT system singular by
/// box_pass_pivot_tol, or no free variable left), H_FF not positive definite, or a non-finite
/// iterate. `settings` supplies pdas_max_iter, pdas_dual_scale and box_pass_pivot_tol.
/// Projected Newton (Bertsekas 1982) for the box problem alone, min ½zᵀHz + gᵀz s.t.
/// lb ≤ z ≤ ub, as the box pass's globalization: from a feasible z it takes Newton steps on the
/// variables not ε-active (those at a bound whose gradient points outward), scaled gradient
/// steps on the rest, and projects each trial point on the box under an Armijo test on the
/// objective, so every iteration decreases it. Returns with `active` the variables at a bound
/// when an iteration leaves them unchanged and takes the full Newton step, or after
/// pdas_max_iter iterations; the caller then solves that active set exactly. Fails when H_FF
/// is not positive definite or an iterate is not finite.
QpFailure projected_newton(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                           Vector& z, std::vector<int>& active, const QpSettings& settings,
                           PdasContext& ctx, int& iterations);

QpFailure pdas(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
               const Eigen::Ref<const Matrix>& E, const Eigen::Ref<const Vector>& e, Vector& z,
               Eigen::Ref<Vector> y, std::vector<int>& active,
               const QpSettings& settings, PdasContext& ctx, int& iterations);

}  // namespace hygipo::qp_detail
