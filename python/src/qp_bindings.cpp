// hygipo's QP solver from Python, for the peer-solver comparison (bench/peer_qp.py): the same
// setup (factorization of P) and solve as one update attempt, timed here.
#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <chrono>

#include "hygipo/qp.hpp"
#include "hygipo/settings_json.hpp"

namespace py = pybind11;
using namespace hygipo;

void register_qp_api(py::module_& m) {
  m.def(
      "solve_qp",
      [](const Matrix& P, const Vector& q, const Matrix& C, const Vector& l, const Vector& u,
         const Vector& box_l, const Vector& box_u, std::vector<Index> block_rows,
         std::vector<Index> block_strides, const std::string& settings_json) {
        const Index k = q.size();
        if (P.rows() != k || P.cols() != k || C.cols() != k || l.size() != C.rows() ||
            u.size() != C.rows() || box_l.size() != k || box_u.size() != k)
          throw InputError("solve_qp: shapes do not fit (P k×k, q k, C r×k, l and u r, box k)");
        Index total = 0;
        for (Index r : block_rows) total += r;
        if (block_rows.empty() && C.rows() > 0) {
          block_rows = {C.rows()};
          block_strides = {0};
          total = C.rows();
        }
        if (total != C.rows() || block_strides.size() != block_rows.size())
          throw InputError("solve_qp: block_rows must add up to C's rows, one stride per block");
        const QpSettings settings =
            learner_settings_from_json(nlohmann::json{{"qp", nlohmann::json::parse(settings_json)}},
                                       "solve_qp settings")
                .qp;
        QpResult result;
        double setup = 0, solve = 0;
        {
          py::gil_scoped_release release;
          QpSolver solver(k);
          // The row blocks of the update (consecutive rows of C), each with its time stride.
          std::vector<Matrix> parts;
          std::vector<RowBlock> blocks;
          Index at = 0;
          parts.reserve(block_rows.size());
          for (size_t b = 0; b < block_rows.size(); ++b) {
            parts.push_back(C.middleRows(at, block_rows[b]));
            blocks.push_back(RowBlock{&parts.back(), l.segment(at, block_rows[b]),
                                      u.segment(at, block_rows[b]), block_strides[b]});
            at += block_rows[b];
          }
          auto t0 = std::chrono::steady_clock::now();
          solver.setup(P, q);
          auto t1 = std::chrono::steady_clock::now();
          solver.solve(box_l, box_u, blocks, settings, result);
          auto t2 = std::chrono::steady_clock::now();
          setup = std::chrono::duration<double>(t1 - t0).count();
          solve = std::chrono::duration<double>(t2 - t1).count();
        }
        py::dict out;
        out["x"] = result.z;
        out["objective"] = result.objective;
        out["status"] = to_string(result.status);
        out["iterations"] = result.iterations;
        out["failure"] = to_string(result.failure);
        out["block_phase_exit"] = to_string(result.block_phase_exit);
        out["used_box_pass"] = result.used_box_pass;
        out["used_inverse"] = result.used_inverse;
        out["used_double_newton"] = result.used_double_newton;
        out["row_checks"] = result.row_checks;
        out["active_rows"] = result.active_rows;
        out["active_bounds"] = result.active_bounds;
        out["setup_seconds"] = setup;
        out["solve_seconds"] = solve;
        return out;
      },
      py::arg("P"), py::arg("q"), py::arg("C"), py::arg("l"), py::arg("u"), py::arg("box_l"),
      py::arg("box_u"), py::arg("block_rows") = std::vector<Index>{},
      py::arg("block_strides") = std::vector<Index>{}, py::arg("settings_json") = "{}",
      "Solves min ½xᵀPx + qᵀx s.t. box_l ≤ x ≤ box_u, l ≤ Cx ≤ u with hygipo's QP solver.");
}
