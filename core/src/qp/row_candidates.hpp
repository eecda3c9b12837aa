// Row constraints of the QP solver (internal): the constraint handle and the candidate rows
// checked at every iteration.
#pragma once

#include <algorithm>
#include <utility>
#include <vector>

#include "../parallel.hpp"
#include "hygipo/qp.hpp"

namespace hygipo::qp_detail {

/// Row norms are floored here before dividing by them (an all-zero row cannot be violated
/// beyond the tolerance, but its ratio must stay finite).
constexpr double kRowNormFloor = 1e-300;
/// Rows of candidate storage allocated at the first candidate (doubled when full).
constexpr Index kInitialCandidateCapacity = 16;
/// A full check evaluates all rows of a block (and moves its reference point there) when the
/// segments of rows it cannot skip cover more than this fraction of them.
constexpr double kRecheckFraction = 0.5;
/// Rows to re-evaluate that are fewer than this many rows apart share a segment (8 doubles
/// are one cache line of a column).
constexpr Index kSegmentGap = 8;
/// Rows per chunk of a block's first evaluation, which also sums the row norms: a multiple of
/// every SIMD width. At the paper's k (1859), 128 rows are 1.9 MB, in cache between the
/// product and the sums; fewer rows make the product's column-wise reads too short (32 rows
/// were slower than no chunks at all), more fall out of cache (docs/benchmarks.md, session 23).
constexpr Index kNormChunkRows = 128;
/// Violated rows (the most violated candidates first) that join a working set per round, in
/// the dense form's block phase and in the low-rank form. Both decide the working rows' signs
/// jointly at every iteration, so rows may join in groups.
constexpr int kRowsPerRound = 8;

/// A constraint sign·(a·z) ≤ sign·bound: a row of a block (block ≥ 0) or the bound of
/// variable `index` (block = −1); sign +1 for the upper side, −1 for the lower side.
struct Constraint {
  int block;
  Index index;
  int sign;
};

/// Whether `value` = C_r z of the row that c holds on its side c.sign lies beyond the row's
/// other bound by more than tol. Working rows hold one side and the row checks skip them, so
/// both forms test their working rows' other side with this.
inline bool passes_other_bound(const RowBlock& blk, const Constraint& c, double value, double tol) {
  return c.sign > 0 ? value < blk.lo[c.index] - tol : value > blk.hi[c.index] + tol;
}

/// Rows checked at every iteration: the peaks of the runs of violated rows seen at full checks.
/// A full check evaluates all rows (one matrix product per block); between full checks only
/// the candidates are evaluated. Storage is kept across begin() calls.
///
/// A full check skips the rows that cannot be violated. Each block keeps the values v₀ = C z₀
/// of its last complete evaluation (from this begin() on) and its row norms |C_r|₂ (from this
/// begin() on, or from the block's RowNormCache, which the first evaluation fills). By
/// Cauchy–Schwarz, C_r z ≤ C_r z₀ + |C_r|₂ |z − z₀|₂ (and likewise below), so a row whose
/// violation at z₀ plus |C_r|₂ (|z − z₀|₂ + roundoff of both evaluations) is within the
/// tolerance is not violated at z. The other rows are evaluated by one pass over the block's
/// contiguous segments of rows that hold them (one product each), or, when the segments cover
/// more than kRecheckFraction of the rows, all rows by one product, which becomes the new z₀.
class RowCandidates {
 public:
  /// Starts with no candidates for `blocks` (borrowed until the next begin()), n variables.
  void begin(const std::vector<RowBlock>& blocks, Index n);

  /// Threads of the full checks: the blocks are evaluated in parallel, each by the same code
  /// as on one thread, so the results do not depend on the count.
  void set_threads(int threads) { threads_ = std::max(1, threads); }

  /// The candidate (not excluded) most violated per unit row norm beyond `best`; updates best.
  template <class Excluded>
  bool most_violated(const Vector& z, double tol, const Excluded& excluded, double& best,
                     Constraint& out) {
    if (cand_.empty()) return false;
    bool found = false;
    const auto k = static_cast<Index>(cand_.size());
    auto values = values_.head(k);
    values.noalias() = rows_.topRows(k) * z;
    for (size_t c = 0; c < cand_.size(); ++c) {
      const auto [b, row] = cand_[c];
      if (excluded(b, row)) continue;
      const RowBlock& blk = (*blocks_)[b];
      const double up = values[static_cast<Index>(c)] - blk.hi[row];
      const double down = blk.lo[row] - values[static_cast<Index>(c)];
      if (up > tol && up / norm_[c] > best) best = up / norm_[c], out = {b, row, 1}, found = true;
      if (down > tol && down / norm_[c] > best)
        best = down / norm_[c], out = {b, row, -1}, found = true;
    }
    return found;
  }

  /// max(0, max_r max(C_r z − hi_r, lo_r − C_r z)) over all rows of all blocks, evaluating only
  /// the rows that the full checks' bound cannot place at or below 0.
  double max_violation(const Vector& z);

  /// Evaluates every row at z; the peak of each run of violated (not excluded) rows becomes a
  /// candidate. True when no such row is violated.
  template <class Excluded>
  bool full_check(const Vector& z, double tol, const Excluded& excluded) {
    evaluate_blocks(z, tol);
    bool clean = true;
    for (size_t b = 0; b < blocks_->size(); ++b) {
      const RowBlock& blk = (*blocks_)[b];
      const Index m = blk.lo.size();
      if (m == 0) continue;
      auto viol = reference_[b].violation.head(m);
      for (Index r = 0; r < m; ++r) {
        if (excluded(static_cast<int>(b), r)) viol[r] = 0.0;
        if (viol[r] > tol) clean = false;
      }
      const Index stride = blk.stride > 0 ? blk.stride : m;
      for (Index c = 0; c < stride; ++c) {
        Index best = -1;
        for (Index r = c;; r += stride) {
          const bool on = r < m && viol[r] > tol;
          if (on && (best < 0 || viol[r] > viol[best])) best = r;
          if ((!on || blk.stride <= 0) && best >= 0) {
            if (!in_cand_[b][best]) add(static_cast<int>(b), best);
            best = -1;
          }
          if (r >= m) break;
        }
      }
    }
    return clean;
  }

 private:
  /// A block's last complete evaluation: values v₀ = C z₀ at `at` = z₀, and its row norms;
  /// and the block's buffers of a check (violations, re-evaluated segments and their values).
  struct Reference {
    Vector values, at, norms;
    double at_norm = 0;
    bool valid = false, has_norms = false;
    Vector violation;        // the violations at the last check
    Vector segment_values;   // row values on the re-evaluated segments (indexed by row)
    std::vector<std::pair<Index, Index>> segments;
  };
  void add(int b, Index row);
  /// Block b's row violations max(C_r z − hi_r, lo_r − C_r z) at z into its `violation`, with 0
  /// for the rows that cannot exceed `tol` (not evaluated).
  void violations(size_t b, const Vector& z, double tol);
  /// violations() of every block, the blocks spread over the threads.
  void evaluate_blocks(const Vector& z, double tol);

  std::vector<Reference> reference_;
  int threads_ = 1;

  const std::vector<RowBlock>* blocks_ = nullptr;
  Index n_ = 0;
  std::vector<std::vector<char>> in_cand_;
  std::vector<std::pair<int, Index>> cand_;
  RowMatrix rows_;  // the first |cand_| rows are the candidates; capacity grows by doubling
  std::vector<double> norm_;
  Vector values_;  // candidate row values
};

}  // namespace hygipo::qp_detail
