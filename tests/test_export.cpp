// `hygipo export --format c`: the generated C compiles warning-free as C99 and evaluates the
// policy like the library, in double (to roundoff) and in float precision.
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "hygipo/policy_file.hpp"
#include "hygipo/quadcopter/benchmark.hpp"
#include "hygipo/rng.hpp"

namespace {
using namespace hygipo;
namespace fs = std::filesystem;

class ExportTest : public ::testing::TestWithParam<std::string> {
 protected:
  fs::path dir = fs::temp_directory_path() / ("hygipo_export_" + std::to_string(::getpid()));
  void SetUp() override { fs::create_directories(dir); }
  void TearDown() override { fs::remove_all(dir); }
};

TEST_P(ExportTest, GeneratedCMatchesTheLibrary) {
  const std::string precision = GetParam();
  const quad::Benchmark b = quad::make_benchmark(quad::BenchmarkConfig{});
  Rng rng(42, 0);
  const Vector theta = b.policy->initial_parameters(rng) * 3.0;  // larger weights: saturating tanh
  write_policy_file((dir / "p.json").string(), *b.policy, theta);
  const std::string exp = std::string(HYGIPO_BINARY) + " export --policy " + (dir / "p.json").string() +
                          " --format c --name quad_policy --precision " + precision + " --out " +
                          dir.string();
  ASSERT_EQ(std::system(exp.c_str()), 0);
  const std::string T = precision == "float" ? "float" : "double";
  std::ofstream(dir / "main.c")
      << "#include <stdio.h>\n#include \"quad_policy.h\"\nint main(void) {\n  " << T
      << " in[QUAD_POLICY_INPUTS], out[QUAD_POLICY_OUTPUTS];\n  double v;\n"
         "  for (;;) {\n    for (int i = 0; i < QUAD_POLICY_INPUTS; ++i) { if (scanf(\"%lf\", &v) != 1) return 0; in[i] = ("
      << T << ")v; }\n    quad_policy_evaluate(in, out);\n"
              "    for (int i = 0; i < QUAD_POLICY_OUTPUTS; ++i) printf(\"%.17g \", (double)out[i]);\n"
              "    printf(\"\\n\");\n  }\n}\n";
  const std::string cc = "cc -std=c99 -O2 -Wall -Wextra -Werror -pedantic -o " + (dir / "eval").string() +
                         " " + (dir / "main.c").string() + " " + (dir / "quad_policy.c").string() + " -lm";
  ASSERT_EQ(std::system(cc.c_str()), 0) << cc;
  std::ostringstream inputs;
  inputs.precision(17);
  std::vector<Vector> xs, refs;
  for (int k = 0; k < 25; ++k) {
    Vector x(18), ref = Vector::Zero(18);
    for (int i = 0; i < 18; ++i) x[i] = rng.uniform(-2, 2);
    for (int i = 0; i < 3; ++i) ref[i] = rng.uniform(0, 1.1);
    xs.push_back(x);
    refs.push_back(ref);
    for (int i = 0; i < 18; ++i) inputs << x[i] << ' ';
    for (int i = 0; i < 3; ++i) inputs << ref[i] << ' ';
    inputs << '\n';
  }
  std::ofstream(dir / "in.txt") << inputs.str();
  const std::string run = (dir / "eval").string() + " < " + (dir / "in.txt").string() + " > " +
                          (dir / "out.txt").string();
  ASSERT_EQ(std::system(run.c_str()), 0);
  std::ifstream out(dir / "out.txt");
  auto data = b.policy->make_data();
  Vector u(3);
  for (size_t k = 0; k < xs.size(); ++k) {
    b.policy->evaluate(xs[k], refs[k], theta, *data, u);
    for (int i = 0; i < 3; ++i) {
      double v = 0;
      ASSERT_TRUE(out >> v);
      if (precision == "double")
        EXPECT_NEAR(v, u[i], 1e-12 * (1 + std::abs(u[i]))) << "sample " << k;
      else
        EXPECT_NEAR(v, u[i], 1e-4 * (1 + std::abs(u[i]))) << "sample " << k;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Precisions, ExportTest, ::testing::Values("double", "float"));

TEST(Export, BadNameAndFormatAreRejected) {
  const std::string base = std::string(HYGIPO_BINARY) + " export --policy /nonexistent.json ";
  EXPECT_EQ(WEXITSTATUS(std::system((base + "--format rust 2>/dev/null").c_str())), 2);
  EXPECT_EQ(WEXITSTATUS(std::system((base + "--name 9bad 2>/dev/null").c_str())), 2);
  EXPECT_EQ(WEXITSTATUS(std::system((base + "2>/dev/null").c_str())), 2);  // missing file
}

}  // namespace
