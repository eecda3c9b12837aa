#include "update_stages.hpp"

#include "parallel.hpp"
#include "symmetric_passes.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "hygipo/blas.hpp"

namespace hygipo {

bool use_low_rank_form(const LearnerSettings& settings, Index rows, Index k) {
  if (settings.qp_form == "low_rank") return true;
  if (settings.qp_form == "dense") return false;
  return low_rank_form_cost(settings, rows, k) <= dense_form_cost(settings, rows, k);
}

// Multiply-adds, float32 ones counted half (they run at about twice the rate). Dense: the SYRK
// of H (m·k²/2) and H's factorization (k³/6, double), once per update. Low-rank: the Gram
// matrix A D⁻¹ Aᵀ (m²·k/2) once, and a factorization of the m-row Newton matrix (m³/6) per
// dual Newton iteration, of which an update takes about kAutoNewtonIterations (measured:
// docs/benchmarks.md, "Session 25"). Both forms' further work (the dense box pass's subset
// factorizations, the low-rank Gram updates) is left out: it depends on the active set.
namespace {
constexpr double kAutoNewtonIterations = 20.0;
double precision_weight(bool single) { return single ? 0.5 : 1.0; }
}  // namespace

double dense_form_cost(const LearnerSettings& settings, Index rows, Index k) {
  const double m = static_cast<double>(rows), n = static_cast<double>(k);
  return precision_weight(settings.hessian_precision == "single") * m * n * n / 2 +
         n * n * n / 6;
}

double low_rank_form_cost(const LearnerSettings& settings, Index rows, Index k) {
  const double m = static_cast<double>(rows), n = static_cast<double>(k);
  return precision_weight(settings.qp.low_rank_newton_precision == "single") *
         (m * m * n / 2 + kAutoNewtonIterations * m * m * m / 6);
}

}  // namespace hygipo

namespace hygipo::detail {

namespace {
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

/// LearnerSettings::hessian_precision is "single".
bool single_precision_products(const LearnerSettings& settings) {
  return settings.hessian_precision == "single";
}

PolicyScratch make_scratch(const Policy& policy) {
  PolicyScratch s;
  s.data = policy.make_data();
  s.u.resize(policy.output_dim());
  s.du_dx.resize(policy.output_dim(), policy.state_dim());
  s.du_dtheta.resize(policy.output_dim(), policy.num_params());
  return s;
}

/// Function-space damping pairs of a batch: a measured state every output_pair_stride steps of
/// every rollout (output_jacobians), output_pairs of them per batch.
Index output_pairs(const UpdateProblem& p, Index batch_size) {
  const int stride = output_pair_stride(p.task.horizon);
  return batch_size * ((p.task.horizon + stride - 1) / stride);
}
/// The anchors' pairs the update uses (none without function-space damping).
Index anchor_pairs(const UpdateProblem& p, const OutputAnchors* anchors) {
  return anchors && p.settings.output_regularization > 0 ? static_cast<Index>(anchors->size()) : 0;
}

/// Rows of the quadratic's factor A for a batch of `batch_size` and `anchors` pairs: cost rows
/// plus the function-space damping rows (the count use_low_rank_form decides on).
Index quadratic_rows(const UpdateProblem& p, Index batch_size, Index cost_states, Index anchors) {
  const Index damping_rows = p.settings.output_regularization > 0
                                 ? (output_pairs(p, batch_size) + anchors) * p.policy->output_dim()
                                 : 0;
  return batch_size * p.task.horizon * cost_states + damping_rows;
}

bool dense_form_expected(const UpdateProblem& p, int batch_size) {
  const auto cost_states = static_cast<Index>(SensitivityRows::for_task(p.task).cost_states.size());
  return !use_low_rank_form(p.settings, quadratic_rows(p, batch_size, cost_states, 0),
                            p.policy->num_params());
}

/// The start state the update predicts a rollout from (LearnerSettings::start_correction).
void rollout_start(const UpdateProblem& p, const Trajectory& tr, Vector& start) {
  if (p.settings.start_correction)
    start = p.task.initial_state;
  else
    start = tr.states.col(0);
}
/// One block of constraint rows lo' ≤ base + rows·θ̂ ≤ hi' over the N columns
/// first … first+N−1 of `measured` (states or inputs) and its `components`, with
/// base = measured + shift (shift: the start-state term M_x0 x̂0). The task's bounds are relaxed
/// to include base, so θ̂ = 0 is always feasible and a measured violation may not worsen.
template <class Components>
void relaxed_row_block(const Matrix& rows, const Matrix& measured, Index first, Index N,
                       const Components& components, const Vector& shift, const Vector& lower,
                       const Vector& upper, RowBlock& blk) {
  const auto stride = static_cast<Index>(components.size());
  blk.rows = &rows;
  blk.stride = stride;
  blk.lo.resize(N * stride);
  blk.hi.resize(N * stride);
  for (Index t = 0; t < N; ++t)
    for (Index c = 0; c < stride; ++c) {
      const Index row = t * stride + c;
      const double base = measured(components[c], first + t) + shift[row];
      blk.lo[row] = std::min(lower[components[c]], base) - base;
      blk.hi[row] = std::max(upper[components[c]], base) - base;
    }
}

}  // namespace

double QuadraticModel::value(const Vector& z, Vector& Hz, Vector& Az) const {
  if (low_rank) {
    Az.noalias() = rows.topRows(cost_rows) * z;
    return c0 + 0.5 * Az.squaredNorm() + g.dot(z);
  }
  Hz.noalias() = H * z;
  return c0 + 0.5 * z.dot(Hz) + g.dot(z);
}

UpdateWorkspace::UpdateWorkspace(const UpdateProblem& p, int max_batch_size)
    : qp(dense_form_expected(p, max_batch_size) ? p.policy->num_params() : 0) {
  const int k = p.policy->num_params();
  // When a batch of the expected size takes the dense form, its k × k buffers are made here,
  // once; otherwise the low-rank form's are sized at the first update (and a dense H only if
  // a larger batch needs it).
  if (dense_form_expected(p, max_batch_size)) {
    quadratic.H.setZero(k, k);
    const auto cost_states = static_cast<Index>(SensitivityRows::for_task(p.task).cost_states.size());
    const Index batch_cost_rows = static_cast<Index>(max_batch_size) * p.task.horizon * cost_states;
    if (single_precision_products(p.settings)) {
      hessian_single.setZero(k, k);
      weighted_cost_rows_single.resize(batch_cost_rows, k);
    } else {
      weighted_cost_rows.resize(batch_cost_rows, k);
    }
  }
  quadratic.g.setZero(k);
  lb.resize(k);
  ub.resize(k);
  theta_trial.resize(k);
  step.resize(k);
  Hz.resize(k);
  reserve_threads(p);
  reserve_batch(p, max_batch_size);
}

void UpdateWorkspace::reserve_threads(const UpdateProblem& p) {
  while (static_cast<int>(thread_scratch.size()) < p.settings.threads)
    thread_scratch.push_back(make_scratch(*p.policy));
}

void UpdateWorkspace::reserve_batch(const UpdateProblem& p, int batch_size) {
  if (batch_size <= capacity) return;
  const int n = p.model->state_dim(), m = p.model->input_dim(), N = p.task.horizon;
  for (int b = capacity; b < batch_size; ++b) {
    linearization.push_back(std::make_unique<LinearizationWorkspace>(*p.model, *p.policy));
    lifted.emplace_back();
    residuals.emplace_back(n, N);
    Trajectory h;
    h.states.resize(n, N + 1);
    h.inputs.resize(m, N);
    hybrid.push_back(std::move(h));
    hybrid_scratch.push_back(make_scratch(*p.policy));
    hybrid_next.emplace_back(n);
    start.emplace_back(n);
  }
  hybrid_cost.resize(batch_size);
  hybrid_violation.resize(batch_size);
  timings.resize(batch_size);
  capacity = batch_size;
}

void linearize_batch(const UpdateProblem& p, const Linearizer& linearizer,
                     const std::vector<Trajectory>& batch, const Vector& theta,
                     UpdateWorkspace& ws, UpdateSummary& summary) {
  const auto B = static_cast<int>(batch.size());
  const auto t0 = Clock::now();
  parallel_for(p.settings.threads, B, [&](int b) {
    ws.timings[b] = linearizer.compute(batch[b], theta, *ws.linearization[b], ws.lifted[b],
                                       ws.residuals[b]);
  });
  const double wall = seconds_since(t0);
  // Split the parallel wall time between the two phases in proportion to their CPU time.
  double jac = 0, rec = 0;
  for (int b = 0; b < B; ++b) jac += ws.timings[b].jacobians_seconds, rec += ws.timings[b].recursion_seconds;
  const double total = std::max(jac + rec, 1e-12);
  summary.linearization_seconds = wall * jac / total;
  summary.lifted_seconds = wall * rec / total;
}

namespace {
/// Single precision: rows first … first + N·|cost| − 1 of the float32 cost rows ← √w ⊙ M_θ
/// (computed in double, rounded once), and g += scale · M_θᵀ(√w ⊙ r), in one pass over M_θ.
/// Each column is done by one thread in a fixed order, so neither depends on the thread count.
void weighted_rows_single(const Matrix& cost_theta, UpdateWorkspace& ws, double scale, Index first,
                          int threads, Vector& g) {
  const Index rows = cost_theta.rows(), k = cost_theta.cols();
  ws.cost_gradient_weight.resize(rows);
  ws.cost_gradient_weight.array() = ws.cost_row_weight.array() * ws.cost_residual.array();
  const Vector& weight = ws.cost_row_weight;
  const Vector& gradient_weight = ws.cost_gradient_weight;
  Eigen::MatrixXf& out = ws.weighted_cost_rows_single;
  parallel_for(threads, threads, [&](int thread) {
    const Index begin = k * thread / threads, end = k * (thread + 1) / threads;
    for (Index j = begin; j < end; ++j) {
      const auto column = cost_theta.col(j);
      out.col(j).segment(first, rows) = (weight.array() * column.array()).cast<float>().matrix();
      g[j] += scale * column.dot(gradient_weight);
    }
  });
}

/// Low-rank form: rows first … first + N·|cost| − 1 of A ← √scale · (√w ⊙ M_θ), and
/// g += scale · (√w ⊙ M_θ)ᵀ r. Each thread takes a contiguous range of columns (starting at a
/// multiple of 8), in chunks of kLowRankChunkColumns through its own buffer of √w ⊙ M_θ: entry
/// by entry the same operations as the whole-matrix expressions (Eigen's matrix–vector kernel
/// groups the rows of Wᵀ by 8 from the first, so chunks starting at multiples of 8 keep every
/// entry's order), so neither depends on the thread count.
constexpr Index kLowRankChunkColumns = 256;
void weighted_rows_low_rank(const Matrix& cost_theta, UpdateWorkspace& ws, double scale,
                            Index first, int threads, QuadraticModel& q) {
  const Index rows = cost_theta.rows(), k = cost_theta.cols();
  const double row_scale = std::sqrt(scale);
  if (static_cast<int>(ws.low_rank_chunks.size()) < threads)
    ws.low_rank_chunks.resize(static_cast<size_t>(threads));
  for (int t = 0; t < threads; ++t) {
    Matrix& buffer = ws.low_rank_chunks[static_cast<size_t>(t)];
    if (buffer.rows() != rows || buffer.cols() != kLowRankChunkColumns)
      buffer.resize(rows, kLowRankChunkColumns);
  }
  const auto range_start = [&](int t) { return t == threads ? k : (k * t / threads) / 8 * 8; };
  parallel_for(threads, threads, [&](int t) {
    Matrix& weighted = ws.low_rank_chunks[static_cast<size_t>(t)];
    const Index end = range_start(t + 1);
    for (Index j0 = range_start(t); j0 < end; j0 += kLowRankChunkColumns) {
      const Index len = std::min(kLowRankChunkColumns, end - j0);
      auto chunk = weighted.leftCols(len);
      chunk.noalias() = ws.cost_row_weight.asDiagonal() * cost_theta.middleCols(j0, len);
      q.rows.block(first, j0, rows, len) = row_scale * chunk;
      q.g.segment(j0, len).noalias() += scale * (chunk.transpose() * ws.cost_residual);
    }
  });
}
}  // namespace

void build_quadratic(const UpdateProblem& p, const Linearizer& linearizer,
                     const std::vector<Trajectory>& batch, UpdateWorkspace& ws, bool allow_single) {
  const auto B = static_cast<int>(batch.size());
  const TaskSpec& task = p.task;
  const SensitivityRows& rows = linearizer.rows();
  const Index N = task.horizon;
  const auto nc = static_cast<Index>(rows.cost_states.size());
  const auto& cs = rows.constraint_states;
  const auto& ci = rows.constraint_inputs;
  const auto ng = static_cast<Index>(cs.size()), ni = static_cast<Index>(ci.size());
  QuadraticModel& q = ws.quadratic;
  const Index k = p.policy->num_params();
  const Index cost_rows = static_cast<Index>(B) * N * nc;
  const Index all_rows = quadratic_rows(p, B, nc, anchor_pairs(p, ws.anchors));
  q.low_rank = use_low_rank_form(p.settings, all_rows, k);
  // Dense form: the batch's rows stacked (capacity of a whole batch, kept between updates);
  // low-rank form: written straight into q.rows through per-thread column chunks.
  // Single precision: the float32 rows only (written straight from M_θ, below).
  const bool single = allow_single && !q.low_rank && single_precision_products(p.settings);
  q.single_precision = single;
  const Index weighted_needed = single || q.low_rank ? 0 : cost_rows;
  if (weighted_needed > 0 &&
      (ws.weighted_cost_rows.rows() < weighted_needed || ws.weighted_cost_rows.cols() != k))
    ws.weighted_cost_rows.resize(weighted_needed, k);
  Eigen::MatrixXf& rows_single = ws.weighted_cost_rows_single;
  if (q.low_rank) {
    q.cost_rows = cost_rows;
    if (q.rows.rows() != all_rows || q.rows.cols() != k) q.rows.resize(all_rows, k);
  } else {
    if (q.H.rows() != k) q.H.resize(k, k);
    if (single) {
      // H's lower triangle is overwritten by the widened float32 one and the upper mirrored.
      if (ws.hessian_single.rows() != k) ws.hessian_single.resize(k, k);
      ws.hessian_single.setZero();
      if (rows_single.rows() < cost_rows || rows_single.cols() != k) rows_single.resize(cost_rows, k);
    } else {
      q.H.setZero();
    }
  }
  q.g.setZero();
  q.c0 = 0;
  q.blocks.resize(static_cast<size_t>(B) * ((ng > 0) + (ni > 0)));
  size_t block = 0;
  const double scale = 2.0 / B;  // q = (1/B) Σ_b |J_b θ̂ + r_b|²  →  H = (2/B) Σ J_bᵀJ_b
  for (int b = 0; b < B; ++b) {
    const Trajectory& tr = batch[b];
    const LiftedSensitivities& L = ws.lifted[b];
    Vector& start = ws.start[b];
    rollout_start(p, tr, start);
    ws.dx0.noalias() = start - tr.states.col(0);  // x̂(0)
    // Rows of J_b = √w ⊙ M_θ rows and r_b = √w ⊙ (x_meas + M_x0 x̂0 − x_ref), weight w = Q for
    // t < N and P for t = N.
    ws.cost_residual.resize(N * nc);
    ws.cost_row_weight.resize(N * nc);
    ws.cost_shift.noalias() = L.cost_x0 * ws.dx0;
    for (Index t = 1; t <= N; ++t)
      for (Index c = 0; c < nc; ++c) {
        const int i = rows.cost_states[c];
        const double w = t < N ? task.running_weight[i] : task.terminal_weight[i];
        const double sw = std::sqrt(w);
        const Index row = (t - 1) * nc + c;
        ws.cost_residual[row] = sw * (tr.states(i, t) + ws.cost_shift[row] - tr.reference[i]);
        ws.cost_row_weight[row] = sw;
      }
    // The t = 0 term of (12) is constant in θ̂.
    q.c0 += ((task.running_weight.array() * (start - tr.reference).array().square()).sum() +
             ws.cost_residual.squaredNorm()) /
            B;
    if (single) {
      weighted_rows_single(L.cost_theta, ws, scale, static_cast<Index>(b) * N * nc, p.settings.threads,
                           q.g);
    } else if (q.low_rank) {
      weighted_rows_low_rank(L.cost_theta, ws, scale, static_cast<Index>(b) * N * nc,
                             p.settings.threads, q);
    } else {
      // Scaled column by column (contiguous in the column-major matrix), not row by row.
      auto weighted = ws.weighted_cost_rows.middleRows(static_cast<Index>(b) * N * nc, N * nc);
      weighted.noalias() = ws.cost_row_weight.asDiagonal() * L.cost_theta;
      q.g.noalias() += scale * (weighted.transpose() * ws.cost_residual);
    }

    // State rows (x_1 … x_N) and input rows (u_0 … u_{N−1}).
    if (ng > 0) {
      ws.constraint_shift.noalias() = L.constraint_x0 * ws.dx0;
      relaxed_row_block(L.constraint_theta, tr.states, 1, N, cs, ws.constraint_shift,
                        task.state_lower, task.state_upper, q.blocks[block++]);
    }
    if (ni > 0) {
      ws.input_shift.noalias() = L.input_x0 * ws.dx0;
      relaxed_row_block(L.input_theta, tr.inputs, 0, N, ci, ws.input_shift, task.input_lower,
                        task.input_upper, q.blocks[block++]);
    }
  }
  q.row_norms.resize(q.blocks.size());
  for (size_t b = 0; b < q.blocks.size(); ++b) {
    q.row_norms[b].valid = false;  // the rows are new
    q.blocks[b].norm_cache = &q.row_norms[b];
  }
  if (single) {
    syrk_lower_add(rows_single.data(), cost_rows, k, rows_single.outerStride(),
                   static_cast<float>(scale), ws.hessian_single.data(),
                   ws.hessian_single.outerStride(), p.settings.threads);
    const Eigen::MatrixXf& widened = ws.hessian_single;
    assign_lower(q.H, p.settings.threads,
                 [&](Index i, Index j) { return static_cast<double>(widened(i, j)); });
  } else if (!q.low_rank) {
    syrk_lower_add(ws.weighted_cost_rows.data(), cost_rows, k, ws.weighted_cost_rows.outerStride(),
                   scale, q.H.data(), q.H.outerStride(), p.settings.threads);
  }
  if (!q.low_rank) mirror_lower_to_upper(q.H, p.settings.threads);
}

namespace {
/// J_j = ∂h/∂θ at S pairs (x_j, r_j), stacked into ws.output_jacobians: measured states every
/// `stride` steps of every rollout (rollout-major), each paired with the next reference of the
/// list [regularization references, the batch's references] in turn, then the anchors' pairs
/// (oldest first). Returns S.
Index output_jacobians(const UpdateProblem& p, const std::vector<Trajectory>& batch,
                       const Vector& theta, UpdateWorkspace& ws) {
  const Policy& policy = *p.policy;
  const auto B = static_cast<Index>(batch.size());
  const auto R0 = static_cast<Index>(p.regularization_references.size());
  const Index R = R0 + B;
  const int N = p.task.horizon, stride = output_pair_stride(N);
  const Index per_rollout = (N + stride - 1) / stride;
  const Index batch_pairs = output_pairs(p, B);
  const Index S = batch_pairs + anchor_pairs(p, ws.anchors);
  const int m = policy.output_dim(), k = policy.num_params();
  ws.output_jacobians.resize(m * S, k);
  const int threads = p.settings.threads;
  parallel_for(threads, threads, [&](int thread) {
    // Thread `thread` takes the contiguous share of the pairs a static schedule would give it.
    PolicyScratch& s = ws.thread_scratch[thread];
    const Index begin = S * thread / threads, end = S * (thread + 1) / threads;
    for (Index j = begin; j < end; ++j) {
      if (j >= batch_pairs) {
        const auto a = static_cast<std::size_t>(j - batch_pairs);
        policy.jacobians(ws.anchors->states[a], ws.anchors->references[a], theta, *s.data, s.u,
                         s.du_dx, s.du_dtheta);
        ws.output_jacobians.middleRows(m * j, m) = s.du_dtheta;
        continue;
      }
      const Trajectory& tr = batch[j / per_rollout];
      const Index t = (j % per_rollout) * stride;
      const Index r = j % R;
      const Vector& ref = r < R0 ? p.regularization_references[r] : batch[r - R0].reference;
      policy.jacobians(tr.states.col(t), ref, theta, *s.data, s.u, s.du_dx, s.du_dtheta);
      ws.output_jacobians.middleRows(m * j, m) = s.du_dtheta;
    }
  });
  return S;
}

/// G = (1/S) Σ_j J_jᵀJ_j over the pairs of output_jacobians.
void output_metric(const UpdateProblem& p, const std::vector<Trajectory>& batch,
                   const Vector& theta, UpdateWorkspace& ws) {
  const Index S = output_jacobians(p, batch, theta, ws);
  const int k = p.policy->num_params(), threads = p.settings.threads;
  ws.output_metric.setZero(k, k);
  syrk_lower_add(ws.output_jacobians, 1.0 / static_cast<double>(S), ws.output_metric, threads);
  ws.output_metric.triangularView<Eigen::StrictlyUpper>() = ws.output_metric.transpose();
}

/// The lower triangle of G in float32, in ws.hessian_single (free once the cost part of H has
/// been widened): the same pairs and float32 panels as the cost Hessian.
void output_metric_single(const UpdateProblem& p, const std::vector<Trajectory>& batch,
                          const Vector& theta, UpdateWorkspace& ws) {
  const Index S = output_jacobians(p, batch, theta, ws);
  const int k = p.policy->num_params();
  Eigen::MatrixXf& jacobians = ws.output_jacobians_single;
  jacobians = ws.output_jacobians.cast<float>();
  ws.hessian_single.setZero(k, k);
  syrk_lower_add(jacobians.data(), jacobians.rows(), k, jacobians.outerStride(),
                 1.0f / static_cast<float>(S), ws.hessian_single.data(),
                 ws.hessian_single.outerStride(), p.settings.threads);
}
}  // namespace

void add_damping(const UpdateProblem& p, const std::vector<Trajectory>& batch,
                 const Vector& theta, UpdateWorkspace& ws) {
  QuadraticModel& q = ws.quadratic;
  if (q.low_rank) {
    // The same damping as below, kept in factored form: mean(diag AᵀA) = |A|²_F / k, and
    // μ·s·G = RᵀR with R = √(μ·s/S)·[J_1; …; J_S] appended to the rows of A.
    const Index k = q.g.size();
    const double curvature = q.rows.topRows(q.cost_rows).squaredNorm() / static_cast<double>(k);
    if (p.settings.output_regularization > 0) {
      const Index S = output_jacobians(p, batch, theta, ws);
      const double g_scale = ws.output_jacobians.squaredNorm() / (static_cast<double>(S) * k);
      const double weight = g_scale > 0 ? p.settings.output_regularization * curvature / g_scale : 0.0;
      q.rows.bottomRows(q.rows.rows() - q.cost_rows) =
          std::sqrt(weight / static_cast<double>(S)) * ws.output_jacobians;
    }
    ws.damping.setConstant(k, p.settings.step_regularization * curvature);
    return;
  }
  const Matrix& H_cost = ws.quadratic.H;
  Matrix& H = ws.qp_hessian;
  const Index k = H_cost.rows();
  if (H.rows() != k || H.cols() != k) H.resize(k, k);
  const int threads = p.settings.threads;
  // Levenberg–Marquardt damping ½·ε·mean(diag H)·|θ̂|²: H = MᵀQM is numerically of low rank
  // (a few dozen directions), so without it the step is not unique in the null space.
  const double curvature = H_cost.diagonal().mean();
  // H = H_cost + weight·G: the lower triangle in one pass, then mirrored. G enters scaled to
  // the cost part's mean diagonal; in single precision only its lower triangle is formed (in
  // float32).
  double weight = 0;
  bool with_metric = false, single = false;
  if (p.settings.output_regularization > 0) {
    single = ws.quadratic.single_precision;
    if (single)
      output_metric_single(p, batch, theta, ws);
    else
      output_metric(p, batch, theta, ws);
    const double g_scale = single ? ws.hessian_single.diagonal().cast<double>().mean()
                                  : ws.output_metric.diagonal().mean();
    with_metric = g_scale > 0;
    if (with_metric) weight = p.settings.output_regularization * curvature / g_scale;
  }
  if (!with_metric) {
    assign_lower(H, threads, [&](Index i, Index j) { return H_cost(i, j); });
  } else if (single) {
    const Eigen::MatrixXf& G = ws.hessian_single;
    assign_lower(H, threads, [&](Index i, Index j) {
      return H_cost(i, j) + weight * static_cast<double>(G(i, j));
    });
  } else {
    const Matrix& G = ws.output_metric;
    assign_lower(H, threads, [&](Index i, Index j) { return H_cost(i, j) + weight * G(i, j); });
  }
  mirror_lower_to_upper(H, threads);
  H.diagonal().array() += p.settings.step_regularization * curvature;
}

double hybrid_cost(const UpdateProblem& p, const std::vector<Trajectory>& batch,
                   const Vector& theta_new, UpdateWorkspace& ws, double* max_violation) {
  const auto B = static_cast<int>(batch.size());
  const TaskSpec& task = p.task;
  const int N = task.horizon;
  parallel_for(p.settings.threads, B, [&](int b) {
    const Trajectory& tr = batch[b];
    // Residual-corrected nominal rollout: x̃_{t+1} = f_A(x̃_t, h(x̃_t; θ + θ̂)) + d_t with the
    // measured one-step model errors d_t. It reproduces the measurement at θ̂ = 0 and x̂0 = 0,
    // and its first-order change is exactly the lifted prediction.
    Trajectory& hyb = ws.hybrid[b];
    PolicyScratch& s = ws.hybrid_scratch[b];
    Vector& x_next = ws.hybrid_next[b];
    hyb.reference = tr.reference;
    hyb.states.col(0) = ws.start[b];
    for (int t = 0; t < N; ++t) {
      p.policy->evaluate(hyb.states.col(t), tr.reference, theta_new, *s.data, s.u);
      hyb.inputs.col(t) = s.u;
      p.model->step(hyb.states.col(t), s.u, x_next);
      hyb.states.col(t + 1) = x_next + ws.residuals[b].col(t);
    }
    double v = 0;
    if (hyb.states.allFinite()) {
      for (Index i = 0; i < task.state_lower.size(); ++i) {
        const double lo = task.state_lower[i], hi = task.state_upper[i];
        if (std::isinf(lo) && std::isinf(hi)) continue;
        for (Index t = 1; t <= N; ++t) {
          const double x = hyb.states(i, t), xm = tr.states(i, t);
          if (std::isfinite(hi) && x > std::max(hi, xm))
            v = std::max(v, (x - std::max(hi, xm)) / std::max(std::abs(hi), 1e-9));
          if (std::isfinite(lo) && x < std::min(lo, xm))
            v = std::max(v, (std::min(lo, xm) - x) / std::max(std::abs(lo), 1e-9));
        }
      }
      ws.hybrid_cost[b] = task.cost(hyb);
    } else {
      ws.hybrid_cost[b] = std::numeric_limits<double>::infinity();
    }
    ws.hybrid_violation[b] = v;
  });
  double mean = 0;
  for (int b = 0; b < B; ++b) mean += ws.hybrid_cost[b] / B;
  if (max_violation)
    *max_violation = *std::max_element(ws.hybrid_violation.begin(), ws.hybrid_violation.begin() + B);
  return mean;
}

}  // namespace hygipo::detail
