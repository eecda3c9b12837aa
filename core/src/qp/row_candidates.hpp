// Row constraints of the QP solver (internal): the constraint handle and the candidate rows
// checked at every iteration.
#pragma once

#include <algorithm>
#include <utility>
#include <vector>

#include "hygipo/qp.hpp"

namespace hygipo::qp_detail {

/// Row norms are floored here before dividing by them (an all-zero row cannot be violated
/// beyond the tolerance, but its ratio must stay finite).
constexpr double kRowNormFloor = 1e-300;
/// Rows of candidate storage allocated at the first candidate (doubled when full).
constexpr Index kInitialCandidateCapacity = 16;

/// A constraint sign·(a·z) ≤ sign·bound: a row of a block (block ≥ 0) or the bound of
/// variable `index` (block = −1); sign +1 for the upper side, −1 for the lower side.
struct Constraint {
  int block;
  Index index;
  int sign;
};

/// Rows checked at every iteration: the peaks of the runs of violated rows seen at full checks.
/// A full check evaluates all rows (one matrix product per block); between full checks only
/// the candidates are evaluated. Storage is kept across begin() calls.
class RowCandidates {
 public:
  /// Starts with no candidates for `blocks` (borrowed until the next begin()), n variables.
  void begin(const std::vector<RowBlock>& blocks, Index n);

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

  /// Evaluates every row at z; the peak of each run of violated (not excluded) rows becomes a
  /// candidate. True when no such row is violated.
  template <class Excluded>
  bool full_check(const Vector& z, double tol, const Excluded& excluded) {
    bool clean = true;
    for (size_t b = 0; b < blocks_->size(); ++b) {
      const RowBlock& blk = (*blocks_)[b];
      const Index m = blk.lo.size();
      if (m == 0) continue;
      auto cz = row_values_.head(m);
      cz.noalias() = (*blk.rows) * z;
      auto viol = row_violation_.head(m);
      for (Index r = 0; r < m; ++r) {
        viol[r] = excluded(static_cast<int>(b), r)
                      ? 0.0
                      : std::max(cz[r] - blk.hi[r], blk.lo[r] - cz[r]);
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
  void add(int b, Index row);

  const std::vector<RowBlock>* blocks_ = nullptr;
  Index n_ = 0;
  std::vector<std::vector<char>> in_cand_;
  std::vector<std::pair<int, Index>> cand_;
  RowMatrix rows_;  // the first |cand_| rows are the candidates; capacity grows by doubling
  std::vector<double> norm_;
  Vector values_;         // candidate row values
  Vector row_values_;     // one block's row values at a full check
  Vector row_violation_;  // one block's violations at a full check
};

}  // namespace hygipo::qp_detail
