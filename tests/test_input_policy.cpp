// Hostile policy files (issue 10 #1, #7): layer sizes whose parameter count overflows int,
// integers that would wrap when narrowed, θ of the wrong size — refused with an InputError
// naming the file and the size, before any θ entry is read; `hygipo export` exits 2 on them.
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sys/wait.h>

#include "hygipo/policy_file.hpp"
#include "hygipo/io.hpp"
#include "hygipo/mlp_policy.hpp"

namespace {
using namespace hygipo;
namespace fs = std::filesystem;

std::string policy_text(const std::string& layers, const std::string& theta) {
  return R"({"format": "hygipo-policy", "version": 1, "layers": )" + layers +
         R"(, "activation": "tanh", "theta": )" + theta + "}";
}

/// The InputError message of policy_from_json(text), or "" (and a failure) if none.
std::string policy_error_of(const std::string& text) {
  try {
    policy_from_json(nlohmann::json::parse(text), "policy file p.json");
  } catch (const InputError& e) {
    return e.what();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "not an InputError: " << e.what();
    return "";
  }
  ADD_FAILURE() << "accepted: " << text;
  return "";
}

void expect_contains(const std::string& message, const std::string& fragment) {
  EXPECT_NE(message.find(fragment), std::string::npos) << message;
}

TEST(InputPolicy, ParameterCountOverflowIsRefusedWithTheCount) {
  // int arithmetic wrapped this count to 0, so the empty θ passed and export read θ[0].
  const std::string m = policy_error_of(policy_text(
      "[2147483647, 2147483647, 2147483647, 2147483647, 2147483647, 4]", "[]"));
  expect_contains(m, "policy file p.json");
  expect_contains(m, "1.84e+19 parameters");
  expect_contains(m, "2147483647 supported");
  EXPECT_THROW(mlp_parameter_count({2147483647, 2147483647, 4}, "x"), InputError);
  EXPECT_EQ(mlp_parameter_count({21, 32, 32, 3}, "x"), 1859);
  EXPECT_EQ(mlp_parameter_count({46340, 46340}, "x"), 46340LL * 46341);
}

TEST(InputPolicy, IntegersThatWouldWrapAreRefused) {
  // 4294967317 = 2^32 + 21 was read as 21.
  expect_contains(policy_error_of(policy_text("[4294967317, 32, 32, 3]", "[]")), "4294967317");
  expect_contains(policy_error_of(policy_text("[18446744073709551615, 3]", "[]")), "\"layers\"");
  expect_contains(policy_error_of(policy_text("[-1, 3]", "[]")), "\"layers\"");
  expect_contains(policy_error_of(policy_text("[2.5, 3]", "[]")), "\"layers\"");
  expect_contains(
      policy_error_of(R"({"format": "hygipo-policy", "version": 4294967297, "layers": [1, 1],
                          "theta": [1, 2]})"),
      "\"version\"");
  std::string with_refs = policy_text("[2, 1]", "[1, 2, 3]");
  with_refs.insert(1, R"("reference_inputs": [4294967296], )");
  expect_contains(policy_error_of(with_refs), "\"reference_inputs\"");
}

TEST(InputPolicy, ThetaSizeIsCheckedAgainstTheLayers) {
  expect_contains(policy_error_of(policy_text("[2, 1]", "[]")), "has 0 numbers but layers need 3");
  expect_contains(policy_error_of(policy_text("[2, 1]", "[1, 2, 3, 4]")),
                  "has 4 numbers but layers need 3");
  const PolicyFile pf = policy_from_json(nlohmann::json::parse(policy_text("[2, 1]", "[1, 2, 3]")),
                                         "p");
  EXPECT_EQ(pf.theta.size(), 3);
}

TEST(InputPolicy, ConstructorRefusesCountsBeyondInt) {
  EXPECT_THROW(MlpPolicy({21, 100000, 100000, 3}, 18, 18, {0, 1, 2}), InputError);
  EXPECT_THROW(MlpPolicy({21, 0, 3}, 18, 18, {0, 1, 2}), InputError);
  EXPECT_EQ(MlpPolicy({21, 32, 32, 3}, 18, 18, {0, 1, 2}).num_params(), 1859);
}

class InputPolicyExport : public ::testing::Test {
 protected:
  fs::path dir = fs::temp_directory_path() / ("hygipo_input_policy_" + std::to_string(::getpid()));
  void SetUp() override { fs::create_directories(dir); }
  void TearDown() override { fs::remove_all(dir); }
  /// Exit code of `hygipo export` on a policy file with this text (-1: killed by a signal).
  int export_exit_code(const std::string& text) {
    std::ofstream(dir / "p.json") << text;
    const std::string cmd = std::string(HYGIPO_BINARY) + " export --policy " +
                            (dir / "p.json").string() + " --out " + dir.string() + " 2>" +
                            (dir / "err.txt").string();
    const int status = std::system(cmd.c_str());
    return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  }
  std::string stderr_text() {
    std::ifstream in(dir / "err.txt");
    return {std::istreambuf_iterator<char>(in), {}};
  }
};

TEST_F(InputPolicyExport, OverflowingLayersExitTwoInsteadOfCrashing) {
  EXPECT_EQ(export_exit_code(policy_text(
                "[2147483647, 2147483647, 2147483647, 2147483647, 2147483647, 4]", "[]")),
            2);
  expect_contains(stderr_text(), "parameters, more than");
  EXPECT_EQ(export_exit_code(policy_text("[4294967317, 32, 32, 3]", "[]")), 2);
  expect_contains(stderr_text(), "4294967317");
  EXPECT_EQ(export_exit_code(policy_text("[2, 1]", "[1e999, 0, 0]")), 2);
  expect_contains(stderr_text(), "1e999");
  EXPECT_FALSE(fs::exists(dir / "hygipo_policy.c"));
}

}  // namespace
