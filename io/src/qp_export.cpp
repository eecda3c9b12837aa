#include "hygipo/qp_export.hpp"

#include <filesystem>
#include <fstream>

#include "hygipo/io.hpp"

namespace hygipo::io {

void write_npy(const std::string& path, const double* data, Index rows, Index cols, bool vector) {
  // Header: magic, version 1.0, little-endian uint16 length, a Python dict literal padded with
  // spaces to a multiple of 64 bytes and ended by '\n' (the NumPy format specification).
  std::string dict = "{'descr': '<f8', 'fortran_order': True, 'shape': (" + std::to_string(rows) +
                     (vector ? ",), }" : ", " + std::to_string(cols) + "), }");
  const size_t preamble = 10;
  size_t total = preamble + dict.size() + 1;
  dict += std::string((64 - total % 64) % 64, ' ') + "\n";
  const auto len = static_cast<std::uint16_t>(dict.size());
  std::string bytes = "\x93NUMPY";
  bytes += '\x01';
  bytes += '\x00';
  bytes += static_cast<char>(len & 0xff);
  bytes += static_cast<char>(len >> 8);
  bytes += dict;
  bytes.append(reinterpret_cast<const char*>(data),
               static_cast<size_t>(rows * (vector ? 1 : cols)) * sizeof(double));
  write_text_file_atomic(path, bytes);
}

StackedRows stack_rows(const std::vector<RowBlock>& blocks, Index k) {
  Index r = 0;
  for (const auto& b : blocks)
    if (b.rows) r += b.rows->rows();
  StackedRows out{Matrix(r, k), Vector(r), Vector(r)};
  Index at = 0;
  for (const auto& b : blocks) {
    if (!b.rows) continue;
    const Index n = b.rows->rows();
    out.C.middleRows(at, n) = *b.rows;
    out.lo.segment(at, n) = b.lo;
    out.hi.segment(at, n) = b.hi;
    at += n;
  }
  return out;
}

void write_qp_snapshot(const std::string& dir, const QpSnapshot& s, nlohmann::json meta) {
  namespace fs = std::filesystem;
  fs::create_directories(dir);
  const Index k = s.gradient.size();
  const StackedRows stacked = stack_rows(s.rows, k);
  const Matrix& C = stacked.C;
  const Vector &lo = stacked.lo, &hi = stacked.hi;
  const Index r = C.rows();
  const fs::path d(dir);
  write_npy((d / "P.npy").string(), s.hessian.data(), k, k, false);
  write_npy((d / "q.npy").string(), s.gradient.data(), k, 1, true);
  write_npy((d / "C.npy").string(), C.data(), r, k, false);
  write_npy((d / "l.npy").string(), lo.data(), r, 1, true);
  write_npy((d / "u.npy").string(), hi.data(), r, 1, true);
  write_npy((d / "box_l.npy").string(), s.lower.data(), k, 1, true);
  write_npy((d / "box_u.npy").string(), s.upper.data(), k, 1, true);
  const QpResult& q = s.result;
  if (q.z.size() == k) write_npy((d / "x.npy").string(), q.z.data(), k, 1, true);
  meta["blocks"] = nlohmann::json::array();
  for (const auto& b : s.rows)
    if (b.rows) meta["blocks"].push_back({{"rows", b.rows->rows()}, {"stride", b.stride}});
  meta["format"] = "hygipo-qp";
  meta["version"] = 1;
  meta["variables"] = k;
  meta["rows"] = r;
  meta["status"] = to_string(q.status);
  meta["objective"] = q.objective;
  meta["iterations"] = q.iterations;
  meta["active_rows"] = q.active_rows;
  meta["active_bounds"] = q.active_bounds;
  meta["setup_seconds"] = s.setup_seconds;
  meta["solve_seconds"] = s.solve_seconds;
  meta["attempt"] = s.attempt;
  write_text_file_atomic((d / "meta.json").string(), meta.dump(2) + "\n");
}

}  // namespace hygipo::io
