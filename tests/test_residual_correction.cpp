// The residual correction (learner.residual_correction): the fit recovers an affine model error
// exactly, the corrected model's Jacobians are those of its step (finite differences), and with
// the correction the lifted sensitivities predict the *real* system to second order where f_A's
// own are wrong at first order.
#include <gtest/gtest.h>

#include "double_integrator.hpp"
#include "finite_difference.hpp"
#include "hygipo/experiment.hpp"
#include "hygipo/lifted.hpp"
#include "hygipo/residual_correction.hpp"
#include "hygipo/rng.hpp"

namespace {
using namespace hygipo;
using test_systems::DoubleIntegrator;
using test_systems::DoubleIntegratorModel;

/// A real system f_R = f_A + E x + F u + c: the model error that the fit can represent.
class AffinelyWrongModel final : public NominalModel {
 public:
  AffinelyWrongModel(std::shared_ptr<const NominalModel> base, Matrix EF, Vector c)
      : inner_(std::move(base)), c_(std::move(c)) {
    inner_.set_correction(EF);
  }
  int state_dim() const override { return inner_.state_dim(); }
  int input_dim() const override { return inner_.input_dim(); }
  void step(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
            Eigen::Ref<Vector> x_next) const override {
    inner_.step(x, u, x_next);
    x_next += c_;
  }
  void linearize(const Eigen::Ref<const Vector>& x, const Eigen::Ref<const Vector>& u,
                 Eigen::Ref<Vector> x_next, Eigen::Ref<Matrix> A, Eigen::Ref<Matrix> B) const override {
    inner_.linearize(x, u, x_next, A, B);
    x_next += c_;
  }

 private:
  LinearlyCorrectedModel inner_;
  Vector c_;
};

struct AffineErrorCase {
  std::shared_ptr<const DoubleIntegratorModel> nominal =
      std::make_shared<DoubleIntegratorModel>(DoubleIntegrator{});
  std::shared_ptr<const MlpPolicy> policy = test_systems::double_integrator_policy();
  Matrix true_error;  // [E F], 4 × 6
  Vector offset;
  std::shared_ptr<const AffinelyWrongModel> real;
  Vector theta;
  AffineErrorCase() {
    Rng rng(7, 0);
    true_error.resize(4, 6);
    for (Index i = 0; i < true_error.size(); ++i) true_error.data()[i] = 0.02 * rng.uniform(-1, 1);
    offset = (Vector(4) << 0.001, -0.002, 0.003, 0.001).finished();
    real = std::make_shared<AffinelyWrongModel>(nominal, true_error, offset);
    theta = policy->initial_parameters(rng) * 3.0;
  }
  std::vector<Trajectory> batch(int rollouts, int horizon) const {
    ModelRealSystem sys(real);
    std::vector<Trajectory> b;
    for (int r = 0; r < rollouts; ++r) {
      const Vector ref = (Vector(4) << 1.0 - 0.6 * r, 0.4 * r - 0.5, 0, 0).finished();
      const Vector x0 = (Vector(4) << 0.1 * r, -0.05 * r, 0.2, -0.1 * r).finished();
      b.push_back(sys.rollout(*policy, theta, x0, ref, horizon));
    }
    return b;
  }
};

TEST(ResidualCorrection, FitRecoversAnAffineModelError) {
  const AffineErrorCase s;
  Matrix fitted;
  const ResidualFit fit = fit_residual_correction(*s.nominal, s.batch(4, 40), 1e-12, fitted);
  EXPECT_EQ(fit.transitions, 160);
  EXPECT_GT(fit.residual_before, 0.0);
  EXPECT_LT(fit.residual_after, 1e-12 * fit.residual_before);
  EXPECT_LT((fitted - s.true_error).lpNorm<Eigen::Infinity>(), 1e-6 * s.true_error.lpNorm<Eigen::Infinity>())
      << "fitted\n" << fitted << "\ntrue\n" << s.true_error;
}

TEST(ResidualCorrection, RidgeShrinksTowardTheNominalModel) {
  const AffineErrorCase s;
  const auto batch = s.batch(4, 40);
  Matrix weak, strong, huge;
  fit_residual_correction(*s.nominal, batch, 1e-12, weak);
  fit_residual_correction(*s.nominal, batch, 1.0, strong);
  const ResidualFit f = fit_residual_correction(*s.nominal, batch, 1e12, huge);
  EXPECT_LT(strong.norm(), weak.norm());
  EXPECT_LT(huge.norm(), 1e-9 * weak.norm());
  EXPECT_NEAR(f.residual_after / f.residual_before, 1.0, 1e-6);
}

TEST(ResidualCorrection, NoUsableTransitionsGiveNoCorrection) {
  const AffineErrorCase s;
  auto batch = s.batch(2, 10);
  batch[0].failure = "not delivered";
  batch[1].states(0, 3) = std::numeric_limits<double>::quiet_NaN();
  Matrix c = Matrix::Ones(4, 6);
  const ResidualFit fit = fit_residual_correction(*s.nominal, batch, 1e-2, c);
  EXPECT_EQ(fit.transitions, 0);
  EXPECT_TRUE(c.isZero(0.0));
  EXPECT_EQ(c.rows(), 4);
  EXPECT_EQ(c.cols(), 6);
}

TEST(ResidualCorrection, IncrementGainFitRecoversAScaledModel) {
  const AffineErrorCase s;
  // f_R = x + (1 + s) ⊙ (f_A − x): a system that responds like f_A, faster or slower per state.
  const Vector true_gain = (Vector(4) << 0.1, -0.2, 0.3, -0.15).finished();
  auto scaled = std::make_shared<LinearlyCorrectedModel>(s.nominal);
  scaled->set_correction(Matrix::Zero(4, 6), true_gain);
  ModelRealSystem sys(scaled);
  std::vector<Trajectory> batch;
  for (int r = 0; r < 3; ++r)
    batch.push_back(sys.rollout(*s.policy, s.theta, Vector::Zero(4),
                                (Vector(4) << 0.9 - 0.7 * r, 0.3 * r - 0.4, 0, 0).finished(), 40));
  Vector gain;
  const ResidualFit fit = fit_increment_gain(*s.nominal, batch, 1e-12, gain);
  EXPECT_EQ(fit.transitions, 120);
  EXPECT_LT((gain - true_gain).lpNorm<Eigen::Infinity>(), 1e-8) << gain.transpose();
  EXPECT_LT(fit.residual_after, 1e-12 * fit.residual_before);
  // A large ridge shrinks the gain by 1/(1 + ridge).
  Vector shrunk;
  fit_increment_gain(*s.nominal, batch, 1.0, shrunk);
  EXPECT_LT((shrunk - 0.5 * gain).lpNorm<Eigen::Infinity>(), 1e-10);
}

TEST(ResidualCorrection, CorrectedJacobiansMatchFiniteDifferences) {
  const AffineErrorCase s;
  LinearlyCorrectedModel model(s.nominal);
  model.set_correction(s.true_error, (Vector(4) << 0.2, -0.1, 0.05, 0.3).finished());
  const Vector x = (Vector(4) << 0.3, -0.2, 0.5, 0.1).finished();
  const Vector u = (Vector(2) << 0.7, -1.1).finished();
  Vector x_next(4), stepped(4);
  Matrix A(4, 4), B(4, 2);
  model.linearize(x, u, x_next, A, B);
  model.step(x, u, stepped);
  EXPECT_LT((x_next - stepped).lpNorm<Eigen::Infinity>(), 1e-15);
  const Matrix A_fd = test_support::central_difference(
      [&](const Vector& xx, Vector& out) { model.step(xx, u, out); }, x, 4);
  const Matrix B_fd = test_support::central_difference(
      [&](const Vector& uu, Vector& out) { model.step(x, uu, out); }, u, 4);
  EXPECT_LT((A - A_fd).lpNorm<Eigen::Infinity>(), 1e-8);
  EXPECT_LT((B - B_fd).lpNorm<Eigen::Infinity>(), 1e-8);
  EXPECT_THROW(model.set_correction(Matrix::Zero(4, 5)), std::invalid_argument);
  EXPECT_THROW(model.set_correction(Matrix::Zero(4, 6), Vector::Zero(3)), std::invalid_argument);
  Matrix bad = s.true_error;
  bad(1, 1) = std::numeric_limits<double>::infinity();
  EXPECT_THROW(model.set_correction(bad), std::invalid_argument);
}

/// |real rollout at θ + h·v − (measured + lifted first-order prediction)|∞ over x_1 … x_N, with
/// the sensitivities of `model` along the measured (real) trajectory.
double real_prediction_error(const AffineErrorCase& s, const NominalModel& model, const Vector& v, double h,
                             double* size = nullptr) {
  ModelRealSystem sys(s.real);
  const Vector x0 = Vector::Zero(4), ref = (Vector(4) << 0.8, -0.4, 0, 0).finished();
  const int N = 40;
  const Trajectory base = sys.rollout(*s.policy, s.theta, x0, ref, N);
  SensitivityRows rows;
  for (int i = 0; i < 4; ++i) rows.cost_states.push_back(i);
  Linearizer lin(model, *s.policy, rows);
  LinearizationWorkspace ws(model, *s.policy);
  LiftedSensitivities L;
  Matrix residuals;
  lin.compute(base, s.theta, ws, L, residuals);
  const Trajectory moved = sys.rollout(*s.policy, s.theta + h * v, x0, ref, N);
  const Vector dX = L.cost_theta * (h * v);
  if (size) *size = dX.lpNorm<Eigen::Infinity>();
  const auto n = moved.states.rows();
  const Eigen::Map<const Vector> after(moved.states.data() + n, moved.states.size() - n);
  const Eigen::Map<const Vector> before(base.states.data() + n, base.states.size() - n);
  return (after - before - dX).lpNorm<Eigen::Infinity>();
}

TEST(ResidualCorrection, CorrectedSensitivitiesPredictTheRealSystemToSecondOrder) {
  const AffineErrorCase s;
  LinearlyCorrectedModel corrected(s.nominal);
  Matrix fitted;
  fit_residual_correction(*s.nominal, s.batch(4, 40), 1e-12, fitted);
  corrected.set_correction(fitted);
  Rng rng(11, 0);
  Vector v(s.policy->num_params());
  for (Index i = 0; i < v.size(); ++i) v[i] = rng.uniform(-1, 1);
  const double h = 1e-2;
  double size = 0;
  const double e1 = real_prediction_error(s, corrected, v, h, &size);
  const double e2 = real_prediction_error(s, corrected, v, h / 2);
  EXPECT_GT(size, 1e-3);
  EXPECT_GT(e1 / e2, 3.0);  // second-order remainder: halving h quarters it
  EXPECT_LT(e1 / e2, 5.0);
  // f_A's own sensitivities are wrong at first order: halving h only halves their error.
  const double n1 = real_prediction_error(s, *s.nominal, v, h);
  const double n2 = real_prediction_error(s, *s.nominal, v, h / 2);
  EXPECT_GT(n1 / n2, 1.7);
  EXPECT_LT(n1 / n2, 2.3);
  EXPECT_GT(n1, 10 * e1);
}

// End to end: the learner with the correction on learns on the double integrator whose mass
// and drag are wrong (not an affine error), and reports what the fit explained.
class LearnerWithCorrection : public ::testing::TestWithParam<const char*> {};

TEST_P(LearnerWithCorrection, LearnsUnderMismatch) {
  auto nominal = std::make_shared<DoubleIntegratorModel>(DoubleIntegrator{});
  auto real_model = std::make_shared<DoubleIntegratorModel>(DoubleIntegrator{1.3, 0.3, 0.05});
  auto policy = test_systems::double_integrator_policy();
  auto refs = std::make_shared<BoxReferenceSampler>((Vector(4) << -1, -1, 0, 0).finished(),
                                                    (Vector(4) << 1, 1, 0, 0).finished());
  LearnerSettings learner;
  learner.trust_region.initial_radius = 0.05;
  learner.trust_region.max_radius = 0.2;
  learner.residual_correction = GetParam();
  TrialSettings trial;
  trial.updates = 15;
  trial.test_references = 20;
  auto real = std::make_shared<ModelRealSystem>(real_model);
  TrialRunner runner(nominal, policy, real, test_systems::double_integrator_task(), refs, learner, trial);
  TrialState st = initial_trial_state(0, 3, *policy, *refs, trial.test_references, learner.trust_region);
  runner.run(st, [](const TrialState&, const std::vector<Trajectory>&) {});
  ASSERT_EQ(st.history.size(), 16u);
  const double first = st.history.front().terminal_mean, last = st.history.back().terminal_mean;
  EXPECT_LT(last, 0.3 * first) << "from " << first << " to " << last;
  for (std::size_t i = 1; i < st.history.size(); ++i) {
    const double u = st.history[i].update_summary.residual_unexplained;
    EXPECT_GT(u, 0.0);
    EXPECT_LT(u, 1.0);
  }
}

INSTANTIATE_TEST_SUITE_P(ResidualCorrection, LearnerWithCorrection,
                         ::testing::Values("affine", "increment_scale"));

}  // namespace
