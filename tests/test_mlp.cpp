// MLP policy: parameter layout and count, initialization bounds, output against an independent
// forward pass, Jacobians against finite differences, policy files.
#include <gtest/gtest.h>

#include "finite_difference.hpp"

#include <cmath>
#include <filesystem>
#include <fstream>

#include "hygipo/policy_file.hpp"
#include "hygipo/io.hpp"
#include "hygipo/mlp_policy.hpp"

namespace {
using namespace hygipo;

MlpPolicy paper_policy() { return MlpPolicy({21, 32, 32, 3}, 18, 18, {0, 1, 2}); }

/// Straightforward forward pass written from the PyTorch definition, indexing θ by hand.
Vector reference_forward(const std::vector<int>& layers, const Vector& theta, Vector a) {
  Index off = 0;
  for (size_t l = 1; l < layers.size(); ++l) {
    Vector z(layers[l]);
    for (int r = 0; r < layers[l]; ++r) {
      double s = 0;
      for (int c = 0; c < layers[l - 1]; ++c) s += theta[off + r * layers[l - 1] + c] * a[c];
      z[r] = s;
    }
    off += static_cast<Index>(layers[l]) * layers[l - 1];
    for (int r = 0; r < layers[l]; ++r) z[r] += theta[off + r];
    off += layers[l];
    if (l + 1 < layers.size())
      for (int r = 0; r < layers[l]; ++r) z[r] = std::tanh(z[r]);
    a = z;
  }
  return a;
}

TEST(MlpPolicy, ParameterCountIs1859) { EXPECT_EQ(paper_policy().num_params(), 1859); }

TEST(MlpPolicy, InitializationFollowsPyTorchBounds) {
  const MlpPolicy p = paper_policy();
  Rng rng(0, 0);
  const Vector th = p.initial_parameters(rng);
  const double b1 = 1 / std::sqrt(21.0), b2 = 1 / std::sqrt(32.0);
  const Index l1 = 32 * 21 + 32;
  EXPECT_LE(th.head(l1).cwiseAbs().maxCoeff(), b1);
  EXPECT_GT(th.head(l1).cwiseAbs().maxCoeff(), 0.95 * b1);
  EXPECT_LE(th.tail(1859 - l1).cwiseAbs().maxCoeff(), b2);
  EXPECT_GT(th.tail(1859 - l1).cwiseAbs().maxCoeff(), 0.95 * b2);
  EXPECT_NEAR(th.head(l1).mean(), 0.0, 0.03);
  Rng rng2(0, 0);
  EXPECT_EQ(p.initial_parameters(rng2), th);  // seeded: reproducible
}

TEST(MlpPolicy, OutputMatchesIndependentForwardPass) {
  const MlpPolicy p = paper_policy();
  Rng rng(1, 0);
  const Vector th = p.initial_parameters(rng) * 3.0;
  auto data = p.make_data();
  for (int k = 0; k < 10; ++k) {
    Vector x(18), ref = Vector::Zero(18);
    for (int i = 0; i < 18; ++i) x[i] = rng.uniform(-1, 1);
    for (int i = 0; i < 3; ++i) ref[i] = rng.uniform(0, 1);
    Vector input(21);
    input << x, ref.head(3);
    Vector u(3);
    p.evaluate(x, ref, th, *data, u);
    EXPECT_LT((u - reference_forward(p.layers(), th, input)).lpNorm<Eigen::Infinity>(), 1e-14);
  }
}

TEST(MlpPolicy, JacobiansMatchCentralDifferences) {
  const MlpPolicy p = paper_policy();
  Rng rng(2, 0);
  const Vector th = p.initial_parameters(rng) * 2.0;
  auto data = p.make_data();
  Vector x(18), ref = Vector::Zero(18);
  for (int i = 0; i < 18; ++i) x[i] = rng.uniform(-1, 1);
  ref.head(3) << 0.4, 0.7, 0.9;
  Vector u(3);
  Matrix hx(3, 18), ht(3, 1859);
  p.jacobians(x, ref, th, *data, u, hx, ht);
  const Matrix fd_x = test_support::central_difference(
      [&](const Vector& xs, Vector& out) { p.evaluate(xs, ref, th, *data, out); }, x, 3);
  const Matrix fd_theta = test_support::central_difference(
      [&](const Vector& ts, Vector& out) { p.evaluate(x, ref, ts, *data, out); }, th, 3);
  for (int j = 0; j < 18; ++j)
    EXPECT_LT((fd_x.col(j) - hx.col(j)).lpNorm<Eigen::Infinity>(), 1e-8) << "state " << j;
  for (int j = 0; j < 1859; ++j)
    ASSERT_LT((fd_theta.col(j) - ht.col(j)).lpNorm<Eigen::Infinity>(), 1e-8) << "param " << j;
}

class PolicyFileTest : public ::testing::Test {
 protected:
  std::filesystem::path dir = std::filesystem::temp_directory_path() /
                              ("hygipo_policy_test_" + std::to_string(::getpid()));
  void SetUp() override { std::filesystem::create_directories(dir); }
  void TearDown() override { std::filesystem::remove_all(dir); }
  std::string write(const std::string& name, const std::string& text) {
    const auto p = (dir / name).string();
    std::ofstream(p) << text;
    return p;
  }
};

TEST_F(PolicyFileTest, RoundTripsExactly) {
  const MlpPolicy p = paper_policy();
  Rng rng(5, 0);
  const Vector th = p.initial_parameters(rng);
  const std::string path = (dir / "p.json").string();
  write_policy_file(path, p, th);
  const PolicyFile pf = read_policy_file(path);
  EXPECT_EQ(pf.layers, p.layers());
  EXPECT_EQ(pf.theta, th);  // bitwise
}

TEST_F(PolicyFileTest, MalformedFilesGiveActionableErrors) {
  auto expect_error = [&](const std::string& text, const std::string& fragment) {
    const std::string path = write("bad.json", text);
    try {
      read_policy_file(path);
      FAIL() << "no error for " << text;
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
    }
  };
  expect_error("{not json", "not valid JSON");
  expect_error(R"({"format": "other", "version": 1})", "\"format\"");
  expect_error(R"({"format": "hygipo-policy", "version": 2})", "\"version\"");
  expect_error(R"({"format": "hygipo-policy", "version": 1, "layers": [2, 1], "theta": [1, 2]})",
               "has 2 numbers but layers need 3");
  expect_error(R"({"format": "hygipo-policy", "version": 1, "layers": [1, 1], "theta": [1, "x"]})",
               "is not a number");
  try {
    read_policy_file((dir / "missing.json").string());
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("file not found"), std::string::npos);
  }
}

}  // namespace
