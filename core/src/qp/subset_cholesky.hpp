// Cholesky factors for the QP solver (internal): the factor of a principal submatrix H_FF kept
// up to date as variables join and leave F, and the columns L⁻¹e_i of the full factor.
#pragma once

#include <vector>

#include "hygipo/types.hpp"

namespace hygipo::qp_detail {

/// A factorization from scratch replaces the updates when more than
/// max(kMinUpdateChanges, |F| / kUpdateChangesDivisor) indices join or leave F: each update
/// costs O(|F|²), the factorization |F|³/3, so beyond a few dozen changes the fresh
/// factorization is cheaper and carries no accumulated rounding.
constexpr Index kMinUpdateChanges = 4;
constexpr Index kUpdateChangesDivisor = 64;

/// Cholesky factor L of a principal submatrix H_FF, F an ordered subset of the variables. An
/// index leaves by a rank-one update of the trailing block (H_F'F' = L'L'ᵀ with L' = L without
/// row and column k, the trailing block absorbing column k below the diagonal) and joins by
/// bordering (appended last). Vectors and matrices in the L⁻¹-transformed space ("carried")
/// follow with the same rotations. Its storage is sized once per n and reused.
class SubsetCholesky {
 public:
  /// Starts a solve on H (borrowed until the next begin()) with F empty. Bordering fails when
  /// the new pivot² is at most pivot_tol · H_ii. Factorizations from scratch run on `threads`
  /// threads (cholesky_lower_in_place: the same factor for any count).
  void begin(const Matrix& H, double pivot_tol, int threads = 1);

  /// Factors H_FF from scratch for F in the given order; false if not positive definite.
  bool factor(const std::vector<Index>& free);
  /// F = all variables in order, with a factor of H computed elsewhere: borrowed (until the
  /// next begin(), factor() or assign_full()) and copied only when F first changes.
  void assign_full(const Matrix& L_full);
  /// Brings F to `target` (any order; is_free_target flags its members), by updates when few
  /// indices change and by a fresh factorization otherwise. False if H_FF is not positive
  /// definite.
  bool move_to(const std::vector<char>& is_free_target, const std::vector<Index>& target);
  /// Flops that move_to(is_free_target, target) would spend: |target|³/3 for a fresh
  /// factorization, or about max(|F|, |target|)² per index that joins or leaves.
  double move_flops(const std::vector<char>& is_free_target, const std::vector<Index>& target) const;

  Index size() const { return static_cast<Index>(free_.size()); }
  const std::vector<Index>& free() const { return free_; }
  Index pos(Index i) const { return pos_[i]; }
  auto lower() const {
    return active_factor().topLeftCorner(size(), size()).triangularView<Eigen::Lower>();
  }
  auto upper() const {
    return active_factor().topLeftCorner(size(), size()).transpose().triangularView<Eigen::Upper>();
  }
  /// v ← H_FF⁻¹ v.
  template <class V>
  void solve_in_place(V&& v) const {
    lower().solveInPlace(v);
    upper().solveInPlace(v);
  }

  /// Removes variable i from F. `carry` (rows = |F|, in F order) holds L⁻¹-transformed
  /// columns; they are rotated along and lose the row of i.
  void remove(Index i, Matrix* carry = nullptr, Index carry_cols = 0);

  /// Appends variable i to F. Returns false if H_FF would not be positive definite; on
  /// success border() = L⁻¹H_{F,i} (over the old F) and λ = √(H_ii − |l|²) describe the new
  /// last row of L, so that a carried column u = L⁻¹n extends by (n_i − lᵀu)/λ.
  bool append(Index i, double& lambda);
  /// l = L⁻¹H_{F,i} of the last append (valid until the next one).
  auto border() const { return border_.head(border_size_); }

 private:
  void set_free(const std::vector<Index>& free);
  /// The factor in use: the borrowed full one, or L_.
  const Matrix& active_factor() const { return borrowed_ ? *borrowed_ : L_; }
  /// Copies a borrowed factor into L_ before L_ is changed.
  void own();
  const Matrix* H_ = nullptr;
  double pivot_tol_ = 0;
  int threads_ = 1;
  Matrix L_;  // top-left |F|×|F|, lower triangle
  const Matrix* borrowed_ = nullptr;  // assign_full's factor while F is all variables
  std::vector<Index> free_;
  std::vector<Index> pos_;
  // Workspace.
  Vector rotated_;          // the column of the leaving index below the diagonal, as rotated
  Eigen::RowVectorXd carried_row_;  // the leaving index's row of `carry`, as rotated
  Vector border_;
  Index border_size_ = 0;
  std::vector<Index> leave_, join_, all_;
};

/// Columns L⁻¹e_i of the factor of the full H (H = LLᵀ), computed on demand by one blocked
/// triangular solve for all missing ones, and kept until the next begin().
class UnitSolves {
 public:
  /// Forgets all columns; L (borrowed until the next begin()) is the factor to use.
  void begin(const Matrix& L);
  void ensure(const std::vector<Index>& idx);
  auto col(Index i) const { return cols_.col(slot_[i]); }
  Index missing(const std::vector<Index>& idx) const {
    Index m = 0;
    for (Index i : idx) m += slot_[i] < 0;
    return m;
  }

 private:
  const Matrix* L_ = nullptr;
  std::vector<Index> slot_;
  Matrix cols_;  // the first used_ columns are in use; capacity grows by doubling
  Index used_ = 0;
  std::vector<Index> missing_;
};

/// Largest |H·H⁻¹ − I| entry on the checked columns for H⁻¹ to be used.
constexpr double kInverseResidualTol = 1e-8;

/// H⁻¹ = L⁻ᵀL⁻¹ of the full factor, for range-space solves whose Gram matrix N H⁻¹ Nᵀ is then a
/// gather of its entries (m³/3 for the factorization instead of n·m²/2 more for the product).
/// Forming it costs 2n³/3 flops, about as much as 15 range-space Gram products at n = 1859 and
/// |A| = 550, or 7 fresh factorizations of a 1300-variable H_FF, so it is formed only once the
/// box-pass steps since begin() have cost that much more than they would have with it (the
/// rent-or-buy rule: never more than twice the cheaper of the two in hindsight), and kept for
/// every later solve of the same factor (the trust-region loop's radii).
class InverseHessian {
 public:
  /// Forgets the inverse and the flops charged; L (borrowed) is the factor of H (borrowed) to
  /// invert.
  void begin(const Matrix& L, const Matrix& H);
  bool ready() const { return ready_; }
  /// Flops of forming H⁻¹ (dpotri).
  double cost() const;
  /// Records flops that a box-pass step spent beyond what it would have cost with H⁻¹; true
  /// when they have reached `after` · cost(), i.e. the inverse should be formed now
  /// (QpSettings::inverse_after), and it has not been tried before.
  bool charge(double flops, double after);
  /// Forms H⁻¹ (once per begin()); false, and not ready, if the factor is singular or H⁻¹ is
  /// not accurate: H·H⁻¹ must match I to kInverseResidualTol on the first, middle and last
  /// columns (otherwise, for H too ill-conditioned, the products with L⁻¹ stay in use).
  bool form();
  const Matrix& matrix() const { return inverse_; }

 private:
  const Matrix* L_ = nullptr;
  const Matrix* H_ = nullptr;
  Matrix inverse_;
  Vector residual_;
  bool ready_ = false, tried_ = false;
  double spent_ = 0;
};

}  // namespace hygipo::qp_detail
