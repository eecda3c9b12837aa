// The exact phase of the QP solver (internal): the Goldfarb–Idnani dual active-set method with
// the active bounds eliminated.
#pragma once

#include <Eigen/Cholesky>
#include <memory>
#include <vector>

#include "hygipo/qp.hpp"
#include "row_candidates.hpp"
#include "subset_cholesky.hpp"

namespace hygipo::qp_detail {

/// Initial column capacity of U = L⁻¹N (doubled when more rows are active).
constexpr Index kInitialRowCapacity = 8;

/// Goldfarb–Idnani dual active-set method with the active bounds eliminated.
///
/// The variables split into fixed ones A (at a bound, σ_i = ±1) and free ones F. With
/// H_FF = LLᵀ (updated as variables move between A and F) and the active rows W with signed
/// normals N (restricted to F), U = L⁻¹N. Adding a violated constraint p with normal n_p and
/// w = L⁻¹n_p, raising its multiplier by t moves
///   z_F ← z_F − t L⁻ᵀ(I − U S⁻¹Uᵀ)w,   u_W ← u_W − t S⁻¹Uᵀw,   S = UᵀU,
/// keeping A and W at equality and lowering n_pᵀz at rate |(I − US⁻¹Uᵀ)w|². The multipliers
/// of A are implicit, u_i = −σ_i ∂_iℒ. The step stops where the first multiplier (of W or A)
/// reaches 0 — that constraint leaves: a row leaves W, a bound's variable joins F — or where p
/// is satisfied: a row joins W, a bound's variable joins A. Every iterate minimizes the
/// objective subject to its active set with all multipliers ≥ 0, so when no constraint is
/// violated the KKT conditions hold (Goldfarb & Idnani 1983).
///
/// The method's storage lives in a DualActiveSetWorkspace that outlives it, so that a solve
/// after the first at the same size reuses it.
struct DualActiveSetWorkspace {
  /// Starts a solve with n variables and the rows of `blocks`.
  void begin(Index n, const std::vector<RowBlock>& blocks, Index initial_rows);
  /// The LDLᵀ factorization of the q×q Gram matrix UᵀU and its storage, one per q met so far
  /// (the factorization keeps its storage only while its size stays the same).
  struct Gram {
    /// Storage for a q × q Gram matrix and its factorization, sized here (constructing the
    /// factorization in place: assigning a sized Eigen::LDLT copies its unset status).
    explicit Gram(Index q) : product(q, q), ldlt(q) {}
    Matrix product;
    Eigen::LDLT<Matrix> ldlt;
  };
  Gram& gram(Index q);

  std::vector<int> sigma;       // per variable: +1 fixed at ub, −1 at lb, 0 free
  Matrix U;                     // top-left |F|×|W|: L⁻¹N; column capacity doubles
  std::vector<Constraint> rows;  // W
  Vector u;                     // head |W|: multipliers of W
  Vector grad;                  // ∂ℒ, valid on the fixed variables
  std::vector<std::vector<char>> row_sign;  // sign of each row in W, 0 outside
  RowCandidates candidates;
  // Per-step vectors (capacity n, or |W| for the row quantities).
  Vector w, w_perp, dz_free, dz_full, rate, z_fixed, hz, reduced_rhs;
  Vector du, correction, gram_rhs, gram_solution;
  /// Top-left |W| × n: the signed normals of W's rows, row j for W's row j (column i holds
  /// every normal's entry i contiguously; row capacity doubles with U's).
  Matrix normals_t;
  /// (H dz)_i for every i, and the normal of the constraint being added (rows only), full n.
  Vector hdz_all, added_normal;
  std::vector<Index> fixed_idx, release;
  std::vector<std::unique_ptr<Gram>> grams;
  Vector gemm_packed_lhs, gemm_packed_rhs;  // packing buffers of the Gram product (aligned)
};

class DualActiveSet {
 public:
  /// Starts from z with `fixed` (σ per variable, 0 = free; chol factors H_FF) and the active
  /// rows `rows` with multipliers `u`. If `z_is_minimiser`, z minimises the objective subject
  /// to that active set with all multipliers ≥ 0 (a KKT point of the problem restricted to
  /// it); otherwise `rows` must be empty and z_F is computed.
  DualActiveSet(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                const std::vector<RowBlock>& blocks, const QpSettings& settings,
                const std::vector<int>& fixed, SubsetCholesky& chol, Vector& z,
                const std::vector<Constraint>& rows, const Eigen::Ref<const Vector>& u,
                DualActiveSetWorkspace& workspace);

  QpFailure run(bool z_is_minimiser, int& iterations, int& row_checks);

  const std::vector<Constraint>& active_rows() const { return rows_; }
  auto row_multipliers() const { return u_.head(q_()); }
  const std::vector<int>& fixed() const { return sigma_; }

 private:
  Index nf_() const { return chol_.size(); }
  Index q_() const { return static_cast<Index>(rows_.size()); }

  /// z_F = H_FF⁻¹(−g_F − H_FA z_A) (no active rows).
  bool set_reduced_minimiser();

  double normal_entry(const Constraint& c, Index i) const;

  /// The normal of c restricted to F (in F order) into w_.head(|F|).
  void normal_on_free(const Constraint& c);

  double violation(const Constraint& c) const;

  /// The most violated bound of a free variable or candidate row (rows measured per unit
  /// Euclidean norm). False when none is violated beyond the tolerances.
  bool most_violated(Constraint& p);

  bool full_row_check(int& row_checks);

  /// Frees fixed variable i (appended to F), extending U and the transformed normal w of p.
  bool free_variable(Index i, const Constraint& p);

  void fix_variable(Index i, int sign);

  void remove_row(Index j);

  /// Row j of the workspace's normals_t ← W's row c's signed normal (grows the capacity).
  void set_normal_row(Index j, const Constraint& c);

  /// ∂ℒ = Hz + g + Σ_W u_w n_w at the current point (kept for the fixed variables between
  /// steps by adding t·rate).
  void set_lagrangian_gradient();

  /// Adds violated constraint p, releasing constraints on the way. None = p joined.
  QpFailure add(const Constraint& p, int& iterations);

  const Matrix& H_;
  const Vector& g_;
  const Vector& lb_;
  const Vector& ub_;
  const std::vector<RowBlock>& blocks_;
  const QpSettings& s_;
  DualActiveSetWorkspace& ws_;
  std::vector<int>& sigma_;  // per variable: +1 fixed at ub, −1 at lb, 0 free
  SubsetCholesky& chol_;     // factor of H_FF
  Vector& z_;
  Index n_;
  Matrix& U_;                      // top-left |F|×|W|: L⁻¹N
  std::vector<Constraint>& rows_;  // W
  Vector& u_;                      // head |W|: multipliers of W
  Vector& grad_;                   // ∂ℒ, valid on the fixed variables
  std::vector<std::vector<char>>& row_sign_;  // sign of each row in W, 0 outside
  RowCandidates& cand_;
  Vector& w_;  // head |F|: L⁻¹n_p of the constraint being added
};

}  // namespace hygipo::qp_detail
