#include "row_candidates.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace hygipo::qp_detail {

void RowCandidates::begin(const std::vector<RowBlock>& blocks, Index n) {
  blocks_ = &blocks;
  n_ = n;
  in_cand_.resize(blocks.size());
  for (size_t b = 0; b < blocks.size(); ++b)
    in_cand_[b].assign(static_cast<size_t>(blocks[b].lo.size()), 0);
  if (reference_.size() < blocks.size()) reference_.resize(blocks.size());
  for (size_t b = 0; b < blocks.size(); ++b) {
    Reference& ref = reference_[b];
    const Index m = blocks[b].lo.size();
    if (ref.values.size() < m) ref.values.resize(m);
    if (ref.norms.size() < m) ref.norms.resize(m);
    if (ref.violation.size() < m) ref.violation.resize(m);
    if (ref.segment_values.size() < m) ref.segment_values.resize(m);
    ref.segments.reserve(static_cast<size_t>(m));
    if (ref.at.size() != n) ref.at.resize(n);
    ref.valid = false;
    const RowNormCache* cache = blocks[b].norm_cache;
    ref.has_norms = cache != nullptr && cache->valid && cache->norms.size() == m;
    if (ref.has_norms) ref.norms.head(m) = cache->norms;
  }
  if (rows_.cols() != n) rows_.resize(0, n);
  cand_.clear();
  norm_.clear();
}

void RowCandidates::add(int b, Index row) {
  const auto k = static_cast<Index>(cand_.size());
  in_cand_[b][row] = 1;
  if (k + 1 > rows_.rows()) {
    const Index capacity = std::max<Index>(2 * rows_.rows(), kInitialCandidateCapacity);
    rows_.conservativeResize(capacity, n_);
    values_.resize(capacity);
  }
  rows_.row(k) = (*blocks_)[b].rows->row(row);
  cand_.push_back({b, row});
  norm_.push_back(std::max(rows_.row(k).norm(), kRowNormFloor));
}

double RowCandidates::max_violation(const Vector& z) {
  evaluate_blocks(z, 0.0);
  double worst = 0;
  for (size_t b = 0; b < blocks_->size(); ++b) {
    const Index m = (*blocks_)[b].lo.size();
    if (m > 0) worst = std::max(worst, reference_[b].violation.head(m).maxCoeff());
  }
  return worst;
}

void RowCandidates::evaluate_blocks(const Vector& z, double tol) {
  const auto blocks = static_cast<int>(blocks_->size());
  detail::parallel_for(std::min(threads_, blocks), blocks, [&](int b) {
    if ((*blocks_)[static_cast<size_t>(b)].lo.size() > 0) violations(static_cast<size_t>(b), z, tol);
  });
}

void RowCandidates::violations(size_t b, const Vector& z, double tol) {
  const RowBlock& blk = (*blocks_)[b];
  const Matrix& C = *blk.rows;
  const Index m = blk.lo.size();
  Reference& ref = reference_[b];
  auto values = ref.values.head(m);
  auto norms = ref.norms.head(m);
  auto viol = ref.violation.head(m);
  const auto side = [&blk](Index r, double value) {
    return std::max(value - blk.hi[r], blk.lo[r] - value);
  };
  const auto evaluate_all = [&] {
    values.noalias() = C * z;
    ref.at = z;
    ref.at_norm = z.norm();
    for (Index r = 0; r < m; ++r) viol[r] = side(r, values[r]);
  };
  // The norms of rows r0 … r0 + rows − 1, summed column by column (C is column-major).
  const auto norms_of = [&](Index r0, Index rows) {
    auto part = norms.segment(r0, rows);
    part.setZero();
    for (Index j = 0; j < n_; ++j) part += C.col(j).segment(r0, rows).cwiseAbs2();
    part = part.cwiseSqrt();
  };
  const auto norms_done = [&] {
    ref.has_norms = true;
    if (blk.norm_cache == nullptr) return;
    blk.norm_cache->norms = norms;
    blk.norm_cache->valid = true;
  };
  if (!ref.valid) {
    ref.valid = true;
    if (ref.has_norms) return evaluate_all();
    // Every later check (max_violation's at the end of a solve included) needs the norms: the
    // first evaluation forms them too, chunk of rows by chunk of rows, each read from memory
    // once and summed while in cache. A chunk's product is the whole product's on those rows bit
    // for bit (the matrix–vector kernel computes each row on its own, by the same sequence of
    // operations, as long as chunks start at multiples of the SIMD width).
    for (Index r0 = 0; r0 < m; r0 += kNormChunkRows) {
      const Index rows = std::min(kNormChunkRows, m - r0);
      values.segment(r0, rows).noalias() = C.middleRows(r0, rows) * z;
      norms_of(r0, rows);
    }
    norms_done();
    ref.at = z;
    ref.at_norm = z.norm();
    for (Index r = 0; r < m; ++r) viol[r] = side(r, values[r]);
    return;
  }
  if (!ref.has_norms) {
    norms_of(0, m);
    norms_done();
  }
  // |fl(C_r z) − C_r z| ≤ γ |C_r|₂ |z|₂ with γ = n·u/(1 − n·u); doubled here, and the computed
  // norms inflated, for the roundoff of the norms and of |z − z₀|₂.
  const double u = std::numeric_limits<double>::epsilon() / 2;
  const double gamma = 2 * static_cast<double>(n_) * u;
  const double reach = (z - ref.at).norm() + gamma * (ref.at_norm + z.norm());
  // Segments [begin, end) of rows that z may violate (NaN counts as may).
  auto& segments = ref.segments;
  segments.clear();
  Index covered = 0;
  for (Index r = 0; r < m; ++r) {
    const double bound = side(r, values[r]) + (1 + 1e-10) * norms[r] * reach;
    if (bound <= tol) continue;
    if (!segments.empty() && r - segments.back().second < kSegmentGap) {
      covered += r + 1 - segments.back().second;
      segments.back().second = r + 1;
    } else {
      segments.push_back({r, r + 1});
      ++covered;
    }
  }
  if (static_cast<double>(covered) > kRecheckFraction * static_cast<double>(m))
    return evaluate_all();
  viol.setZero();
  for (const auto& [r0, r1] : segments) {
    auto seg = ref.segment_values.segment(r0, r1 - r0);
    seg.noalias() = C.middleRows(r0, r1 - r0) * z;
    for (Index r = r0; r < r1; ++r) viol[r] = side(r, seg[r - r0]);
  }
}

}  // namespace hygipo::qp_detail
