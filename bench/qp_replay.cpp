// Replays exported update QPs (hygipo train --export-qp DIR) through hygipo's QP solver as the
// learner solves them: the attempts of one update share P and q, so P is factored once and the
// attempts are solved in order with the warm start carried between them. Prints per attempt the
// iterations, the solve time, the block phase's exit and the objective against the exported one.
//
//     build/hygipo_qp_replay DIR/trial_0_update_11_attempt_*      (one update, attempts in order)
//     build/hygipo_qp_replay --repeat 3 DIR/*                     (updates grouped by name)
//     build/hygipo_qp_replay --set max_block_rounds=40 DIR/*      (a qp.* setting changed)
#include <algorithm>
#include <cstdlib>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <regex>
#include <stdexcept>
#include <string>
#include <vector>

#include "hygipo/blas.hpp"
#include "hygipo/qp.hpp"
#include "hygipo/settings_fields.hpp"

using namespace hygipo;

namespace {

/// A float64 little-endian .npy file written in Fortran order (io::write_npy's format).
Matrix read_npy(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw std::runtime_error("cannot open " + path);
  char magic[6];
  f.read(magic, 6);
  if (std::string(magic, 6) != "\x93NUMPY") throw std::runtime_error(path + ": not a .npy file");
  unsigned char version[2];
  f.read(reinterpret_cast<char*>(version), 2);
  std::uint32_t header_len = 0;
  if (version[0] == 1) {
    std::uint16_t h = 0;
    f.read(reinterpret_cast<char*>(&h), 2);
    header_len = h;
  } else {
    f.read(reinterpret_cast<char*>(&header_len), 4);
  }
  std::string header(header_len, ' ');
  f.read(header.data(), header_len);
  if (header.find("'<f8'") == std::string::npos) throw std::runtime_error(path + ": not float64");
  const bool fortran = header.find("'fortran_order': True") != std::string::npos;
  std::smatch m;
  const std::regex shape_re("'shape': \\((\\d+),\\s*(\\d*)\\)?");
  if (!std::regex_search(header, m, shape_re)) throw std::runtime_error(path + ": no shape");
  const Index rows = std::stol(m[1].str());
  const Index cols = m[2].str().empty() ? 1 : std::stol(m[2].str());
  Matrix out(rows, cols);
  if (fortran || cols == 1) {
    f.read(reinterpret_cast<char*>(out.data()), static_cast<std::streamsize>(rows * cols * 8));
  } else {
    Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> r(rows, cols);
    f.read(reinterpret_cast<char*>(r.data()), static_cast<std::streamsize>(rows * cols * 8));
    out = r;
  }
  if (!f) throw std::runtime_error(path + ": truncated");
  return out;
}

Vector read_vector(const std::string& path) { return read_npy(path).col(0); }

/// Sets the numeric qp.* field `key` (its name in docs/formats.md without "qp.") to `value`.
void set_qp_field(QpSettings& settings, const std::string& assignment) {
  const auto eq = assignment.find('=');
  if (eq == std::string::npos)
    throw std::runtime_error("--set needs KEY=VALUE (a qp.* key without 'qp.'), got '" + assignment + "'");
  const std::string key = assignment.substr(0, eq), text = assignment.substr(eq + 1);
  char* end = nullptr;
  const double value = text == "inf" ? std::numeric_limits<double>::infinity() : std::strtod(text.c_str(), &end);
  if (text != "inf" && (text.empty() || *end != '\0'))
    throw std::runtime_error("--set " + key + ": '" + text + "' is not a number");
  for (const auto& field : qp_fields()) {
    if (field.key != key) continue;
    if (const auto* d = std::get_if<double& (*)(QpSettings&)>(&field.access)) {
      (*d)(settings) = value;
    } else if (const auto* i = std::get_if<int& (*)(QpSettings&)>(&field.access)) {
      (*i)(settings) = static_cast<int>(value);
    } else {
      throw std::runtime_error("--set " + key + ": not a numeric setting");
    }
    fields::check(qp_fields(), settings);
    return;
  }
  throw std::runtime_error("--set: no qp setting '" + key + "' (docs/formats.md lists the qp.* keys)");
}

struct ExportedAttempt {
  std::string dir;
  int attempt = 0;
};

}  // namespace

int replay(int argc, char** argv) {
  int repeat = 1;
  QpSettings settings;
  std::vector<std::string> dirs;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--repeat") {
      const std::string value = i + 1 < argc ? argv[++i] : "";
      repeat = std::atoi(value.c_str());
      if (repeat < 1 || value.find_first_not_of("0123456789") != std::string::npos)
        throw std::runtime_error("--repeat needs a count ≥ 1, got '" + value + "'");
    } else if (a == "--set") {
      if (i + 1 >= argc) throw std::runtime_error("--set needs KEY=VALUE");
      set_qp_field(settings, argv[++i]);
    } else {
      dirs.push_back(a);
    }
  }
  if (dirs.empty()) {
    std::fprintf(stderr, "usage: hygipo_qp_replay [--repeat N] [--set KEY=VALUE]... QP_DIR...\n");
    return 2;
  }
  // Group the attempts by update (the name without its _attempt_N suffix).
  std::map<std::string, std::vector<ExportedAttempt>> updates;
  const std::regex name_re("(.*)_attempt_(\\d+)/?$");
  for (const std::string& d : dirs) {
    std::smatch m;
    if (!std::regex_search(d, m, name_re)) {
      std::fprintf(stderr, "%s: not an exported QP directory (…_attempt_N)\n", d.c_str());
      return 2;
    }
    updates[m[1].str()].push_back({d, std::stoi(m[2].str())});
  }
  double total = 0;
  int total_iterations = 0;
  for (auto& [name, attempts] : updates) {
    std::sort(attempts.begin(), attempts.end(),
              [](const ExportedAttempt& a, const ExportedAttempt& b) { return a.attempt < b.attempt; });
    const std::string& d0 = attempts.front().dir;
    const Matrix P = read_npy(d0 + "/P.npy");
    const Vector q = read_vector(d0 + "/q.npy");
    const Matrix C = read_npy(d0 + "/C.npy");
    const Vector l = read_vector(d0 + "/l.npy"), u = read_vector(d0 + "/u.npy");
    nlohmann::json meta0;
    std::ifstream(d0 + "/meta.json") >> meta0;
    std::vector<Matrix> parts;
    std::vector<RowBlock> blocks;
    parts.reserve(meta0["blocks"].size());
    Index at = 0;
    for (const auto& b : meta0["blocks"]) {
      const Index r = b["rows"].get<Index>();
      parts.push_back(C.middleRows(at, r));
      blocks.push_back(RowBlock{&parts.back(), l.segment(at, r), u.segment(at, r), b["stride"].get<Index>()});
      at += r;
    }
    for (int rep = 0; rep < repeat; ++rep) {
      QpSolver solver(P.rows());
      const auto t0 = std::chrono::steady_clock::now();
      solver.setup(P, q, 1);
      const double setup = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      double update_total = setup;
      for (const ExportedAttempt& a : attempts) {
        const Vector lb = read_vector(a.dir + "/box_l.npy"), ub = read_vector(a.dir + "/box_u.npy");
        nlohmann::json meta;
        std::ifstream(a.dir + "/meta.json") >> meta;
        QpResult res;
        const auto t1 = std::chrono::steady_clock::now();
        solver.solve(lb, ub, blocks, settings, res);
        const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
        update_total += secs;
        const double f_ref = meta["objective"].get<double>();
        std::printf("%s attempt %d: %s, %d it, %.3f s, rows %d bounds %d, row checks %d, box pass %d exit %s, "
                    "objective rel. diff %.1e (exported %d it, %.3f s)\n",
                    name.c_str(), a.attempt, to_string(res.status).c_str(), res.iterations, secs,
                    res.active_rows, res.active_bounds, res.row_checks, res.used_box_pass ? 1 : 0,
                    to_string(res.block_phase_exit).c_str(),
                    std::abs(res.objective - f_ref) / std::max(1.0, std::abs(f_ref)),
                    meta["iterations"].get<int>(), meta["solve_seconds"].get<double>());
        if (rep == 0) total_iterations += res.iterations;
      }
      std::printf("%s: setup %.3f s, all attempts %.3f s\n", name.c_str(), setup, update_total);
      if (rep == 0) total += update_total;
    }
  }
  std::printf("total (first repetition): %.3f s, %d iterations\n", total, total_iterations);
  return 0;
}

int main(int argc, char** argv) {
  use_single_threaded_blas();  // as in training: the solver's own loops are the only threads
  try {
    return replay(argc, argv);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "hygipo_qp_replay: error: %s\n", e.what());
    return 2;
  }
}
