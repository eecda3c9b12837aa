#include "row_candidates.hpp"

namespace hygipo::qp_detail {

void RowCandidates::begin(const std::vector<RowBlock>& blocks, Index n) {
  blocks_ = &blocks;
  n_ = n;
  in_cand_.resize(blocks.size());
  Index largest = 0;
  for (size_t b = 0; b < blocks.size(); ++b) {
    in_cand_[b].assign(static_cast<size_t>(blocks[b].lo.size()), 0);
    largest = std::max(largest, blocks[b].lo.size());
  }
  if (row_values_.size() < largest) row_values_.resize(largest);
  if (row_violation_.size() < largest) row_violation_.resize(largest);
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

}  // namespace hygipo::qp_detail
