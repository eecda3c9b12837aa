// The QP solver's settings, names and facade: setup() factors H, solve() runs the block phase
// (qp/block_phase.*, with the box pass qp/box_pass.*) when much of the box is active and the
// exact dual active-set phase (qp/dual_active_set.*) otherwise or after it.
#include "hygipo/qp.hpp"

#include "hygipo/blas.hpp"
#include "hygipo/settings_fields.hpp"

#include <Eigen/Cholesky>
#include <algorithm>

#include "qp/block_phase.hpp"
#include "qp/dual_active_set.hpp"
#include "qp/row_candidates.hpp"
#include "qp/subset_cholesky.hpp"
#include "symmetric_passes.hpp"

namespace hygipo {

void QpSettings::validate() const {
  fields::check(qp_fields(), *this);  // every rule is a single field's range
}

std::string to_string(QpStatus s) {
  switch (s) {
    case QpStatus::Solved: return "solved";
    case QpStatus::MaxIterations: return "max_iterations";
    case QpStatus::Infeasible: return "infeasible";
    case QpStatus::NotFinite: return "not_finite";
    case QpStatus::Failed: return "failed";
  }
  return "unknown";
}

std::string to_string(QpFailure f) {
  switch (f) {
    case QpFailure::None: return "none";
    case QpFailure::NonFiniteData: return "non_finite_data";
    case QpFailure::NotPositiveDefinite: return "not_positive_definite";
    case QpFailure::ReducedNotPositiveDefinite: return "reduced_not_positive_definite";
    case QpFailure::NonFiniteIterate: return "non_finite_iterate";
    case QpFailure::IterationLimit: return "iteration_limit";
    case QpFailure::InfeasibleConstraints: return "infeasible_constraints";
    case QpFailure::BoxPassNoConvergence: return "box_pass_no_convergence";
    case QpFailure::BoxPassCycle: return "box_pass_cycle";
    case QpFailure::DependentConstraints: return "dependent_constraints";
    case QpFailure::RowsWithoutFreeVariables: return "rows_without_free_variables";
    case QpFailure::BlockRoundLimit: return "block_round_limit";
    case QpFailure::DualLineSearch: return "dual_line_search";
  }
  return "unknown";
}

QpStatus status_of(QpFailure f) {
  switch (f) {
    case QpFailure::None: return QpStatus::Solved;
    case QpFailure::IterationLimit: return QpStatus::MaxIterations;
    case QpFailure::InfeasibleConstraints: return QpStatus::Infeasible;
    case QpFailure::NonFiniteData:
    case QpFailure::NonFiniteIterate: return QpStatus::NotFinite;
    default: return QpStatus::Failed;
  }
}

using namespace qp_detail;

namespace {
/// dst's lower triangle ← src's (dst sized n × n, no reallocation after the first call), column
/// chunk by column chunk, each chunk of src also checked for finiteness (both triangles) while
/// it is in cache: the factor's strict upper triangle is never read. False (dst then unspecified) when src is not finite.
/// `chunk_finite` is the caller's storage for the chunks' verdicts.
bool copy_lower_if_finite(const Matrix& src, Matrix& dst, int threads,
                          std::vector<char>& chunk_finite) {
  const Index n = src.rows();
  if (dst.rows() != n || dst.cols() != n) dst.resize(n, n);
  chunk_finite.assign(static_cast<size_t>(n / detail::kSymmetricPassChunk + 1), 1);
  detail::for_column_chunks(n, threads, [&](Index j0, Index j1) {
    bool ok = src.middleCols(j0, j1 - j0).allFinite();
    for (Index j = j0; j < j1; ++j) dst.col(j).tail(n - j) = src.col(j).tail(n - j);
    chunk_finite[static_cast<size_t>(j0 / detail::kSymmetricPassChunk)] = ok;
  });
  return std::all_of(chunk_finite.begin(), chunk_finite.end(), [](char c) { return c != 0; });
}
}  // namespace

struct QpSolver::Impl {
  const Matrix* H = nullptr;  // borrowed from setup()
  const Vector* g = nullptr;
  Matrix factor;              // H = LLᵀ: L is the lower triangle (cholesky_lower_in_place)
  bool finite = false, factored = false;
  Vector z_unconstrained;     // −H⁻¹g
  WarmStart warm;
  // Workspace of solve(), kept between calls.
  SubsetCholesky chol;
  UnitSolves units;        // L⁻¹e_i and H⁻¹ of this setup's factor, for every solve after it
  InverseHessian inverse;
  BlockPhaseWorkspace block_workspace;
  BlockState last;
  DualActiveSetWorkspace exact_workspace;
  Vector exact_z, gradient;
  std::vector<int> no_fixed;
  std::vector<Constraint> no_rows;
  Vector no_multipliers;
  std::vector<char> is_free;
  std::vector<Index> free_sorted;
  std::vector<char> chunk_finite;  // setup's finiteness verdict per column chunk of H
  int threads = 1;                 // setup()'s: the factorizations and products of every solve

  void setup(const Matrix& H_, const Vector& g_, int thread_count) {
    threads = thread_count;
    H = &H_;
    g = &g_;
    warm.valid = false;
    block_workspace.candidates.set_threads(threads);
    exact_workspace.candidates.set_threads(threads);
    factored = false;
    finite = g_.allFinite() && copy_lower_if_finite(H_, factor, threads, chunk_finite);
    if (!finite) return;
    factored = cholesky_lower_in_place(factor.data(), factor.rows(), factor.outerStride(), threads);
    if (factored) {
      // z_u = −(LLᵀ)⁻¹g = −L⁻ᵀ(L⁻¹g), solved in place.
      z_unconstrained = g_;
      factor.triangularView<Eigen::Lower>().solveInPlace(z_unconstrained);
      factor.triangularView<Eigen::Lower>().adjoint().solveInPlace(z_unconstrained);
      z_unconstrained = -z_unconstrained;
    }
    factored = factored && z_unconstrained.allFinite();
    units.begin(factor);
    inverse.begin(factor, H_);
  }
  const Matrix& L() const { return factor; }
  void solve(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
             const QpSettings& settings, QpResult& res);
};

QpSolver::QpSolver() : impl_(std::make_unique<Impl>()) {}

QpSolver::QpSolver(Index n) : QpSolver() {
  impl_->factor.resize(n, n);
  impl_->z_unconstrained.resize(n);
}

QpSolver::QpSolver(const Matrix& H, const Vector& g) : QpSolver() { setup(H, g, 1); }

QpSolver::~QpSolver() = default;

void QpSolver::setup(const Matrix& H, const Vector& g, int threads) {
  impl_->setup(H, g, std::max(1, threads));
}

bool QpSolver::factored() const { return impl_->finite && impl_->factored; }

QpResult QpSolver::solve(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
                         const QpSettings& settings) {
  QpResult res;
  solve(lb, ub, blocks, settings, res);
  return res;
}

void QpSolver::solve(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
                     const QpSettings& settings, QpResult& out) {
  if (!impl_->H) throw std::logic_error("QpSolver::solve called before setup");
  impl_->solve(lb, ub, blocks, settings, out);
}

void QpSolver::Impl::solve(const Vector& lb, const Vector& ub, const std::vector<RowBlock>& blocks,
                           const QpSettings& settings, QpResult& res) {
  const Matrix& H = *this->H;
  const Vector& g = *this->g;
  const Index n = H.rows();
  res.status = QpStatus::Failed;
  res.failure = QpFailure::None;
  res.block_phase_exit = QpFailure::None;
  res.objective = 0;
  res.iterations = res.active_rows = res.active_bounds = res.row_checks = 0;
  res.used_box_pass = res.used_inverse = res.used_double_newton = false;
  res.max_row_violation = res.max_box_violation = 0;
  res.row_duals.resize(blocks.size());
  for (size_t b = 0; b < blocks.size(); ++b) res.row_duals[b].setZero(blocks[b].lo.size());
  res.box_duals.setZero(n);
  res.z.setZero(n);
  const auto fail = [&res](QpFailure reason) {
    res.failure = reason;
    res.status = status_of(reason);
  };
  if (!finite) return fail(QpFailure::NonFiniteData);
  if (!factored) return fail(QpFailure::NotPositiveDefinite);
  Index outside = 0;
  for (Index i = 0; i < n; ++i)
    outside += z_unconstrained[i] > ub[i] || z_unconstrained[i] < lb[i];

  chol.begin(H, settings.factor_pivot_tol, threads);
  last.valid = false;
  if (settings.max_block_rounds > 0 &&
      static_cast<double>(outside) > settings.box_pass_fraction * static_cast<double>(n)) {
    res.used_box_pass = true;
    // From the previous solve's active sets if there is one, else (or if that fails before its
    // first restricted KKT point) cold.
    const BlockPhaseInput in{&H, &g, &L(), &z_unconstrained, &units, &inverse, threads};
    QpFailure exit = QpFailure::BlockRoundLimit;
    if (warm.valid)
      exit = block_phase(in, &warm, lb, ub, blocks, settings, chol, block_workspace, last, res);
    // A warm block phase that failed after reaching a restricted KKT point hands that point to
    // the exact phase: a cold block phase would add the same rows again (and, on the
    // exported QPs where this happened, failed at the same row).
    if (!warm.valid || (exit != QpFailure::None && !last.valid)) {
      last.valid = false;
      exit = block_phase(in, nullptr, lb, ub, blocks, settings, chol, block_workspace, last, res);
    }
    if (exit == QpFailure::None) {
      remember(warm, res, lb, ub);
      return;
    }
    res.block_phase_exit = exit;
  }
  // Exact phase: from the block phase's last restricted KKT point, or from the unconstrained
  // minimiser.
  Vector& z = exact_z;
  const std::vector<int>* fixed = &no_fixed;
  const std::vector<Constraint>* rows = &no_rows;
  no_fixed.assign(static_cast<size_t>(n), 0);
  if (last.valid) {
    z = last.z;
    fixed = &last.active;
    rows = &last.rows;
    is_free.resize(static_cast<size_t>(n));
    free_sorted.clear();
    free_sorted.reserve(static_cast<size_t>(n));
    for (Index i = 0; i < n; ++i)
      if ((is_free[i] = last.active[i] == 0)) free_sorted.push_back(i);
    if (!chol.move_to(is_free, free_sorted)) return fail(QpFailure::ReducedNotPositiveDefinite);
  } else {
    z = z_unconstrained;
    if (chol.size() != n) chol.assign_full(L());
  }
  const auto u = last.valid ? last.y.head(static_cast<Index>(last.rows.size()))
                            : no_multipliers.head(0);
  DualActiveSet das(H, g, lb, ub, blocks, settings, *fixed, chol, z, *rows, u, exact_workspace);
  int budget = settings.max_iterations;
  // z is the minimiser on the free variables either way: the block phase's restricted KKT
  // point, or z_u with nothing fixed (the reduced minimiser would be z_u again, bit for bit:
  // the same triangular solves of the same factor).
  const QpFailure failure = das.run(/*z_is_minimiser=*/true, budget, res.row_checks);
  res.iterations += settings.max_iterations - std::max(budget, 0);
  fail(failure);
  if (failure != QpFailure::None) {
    if (z.allFinite())
      res.z = z.cwiseMax(lb).cwiseMin(ub);
    else
      res.z.setZero();
    return;
  }
  // Duals: rows of W enter with y = sign·u; the box duals close the Lagrangian on A.
  Vector& hz = block_workspace.objective.hz;
  hz.noalias() = H * z;
  Vector& grad = gradient;
  grad = hz;
  grad += g;
  for (size_t j = 0; j < das.active_rows().size(); ++j) {
    const Constraint& c = das.active_rows()[j];
    const double y = c.sign * das.row_multipliers()[static_cast<Index>(j)];
    grad.noalias() += y * blocks[c.block].rows->row(c.index).transpose();
    res.row_duals[c.block][c.index] = y;
  }
  res.active_rows = static_cast<int>(das.active_rows().size());
  for (Index i = 0; i < n; ++i)
    if (das.fixed()[i] != 0) {
      res.box_duals[i] = -grad[i];
      ++res.active_bounds;
    }
  res.z = z;
  fill_objective_and_violations(hz, g, lb, ub, exact_workspace.candidates, res);
  remember(warm, res, lb, ub);
}


QpResult solve_qp(const Matrix& H, const Vector& g, const Vector& lb, const Vector& ub,
                  const std::vector<RowBlock>& blocks, const QpSettings& settings) {
  QpSolver solver(H, g);
  return solver.solve(lb, ub, blocks, settings);
}

}  // namespace hygipo
