// Hostile JSON (issue 10 #4, #8): every JSON the tool reads goes through parse_json_text, which
// refuses numbers outside a double's range, duplicated keys and absurd nesting with an
// InputError naming the file, the position or key, and the fix — never an internal error.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "hygipo/io.hpp"
#include "hygipo/quadcopter/benchmark.hpp"
#include "hygipo/types.hpp"

namespace {
using namespace hygipo;
namespace fs = std::filesystem;

/// The InputError message of parse_json_text(text), or "" (and a test failure) if none.
std::string parse_error_of(const std::string& text) {
  try {
    parse_json_text(text, "config test.json");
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

TEST(InputJson, NumberOutsideDoubleRangeNamesSourceAndPosition) {
  for (const std::string number : {"1e999", "-1e999", "12e+400"}) {
    const std::string m = parse_error_of("{\"experiment\": {\n  \"trials\": " + number + "}}");
    expect_contains(m, "config test.json");
    expect_contains(m, number);
    expect_contains(m, "line 2, column 13");
    expect_contains(m, "finite number");
    EXPECT_EQ(m.find('\n'), std::string::npos) << "one line: " << m;
  }
}

TEST(InputJson, DuplicateKeysAreRefusedWithTheirPath) {
  expect_contains(parse_error_of(R"({"experiment": {"trials": -7, "trials": 5}})"),
                  "key \"experiment.trials\" appears twice");
  expect_contains(parse_error_of(R"({"experiment": {"trials": 5}, "experiment": {"seed": 1}})"),
                  "key \"experiment\" appears twice");
  expect_contains(parse_error_of(R"({"a": [1, {"b": 1}, {"c": 2, "c": 3}]})"),
                  "key \"a[2].c\" appears twice");
  // The same key in different objects is fine.
  const auto j = parse_json_text(R"({"a": {"x": 1}, "b": {"x": 2}, "c": [{"x": 3}, {"x": 4}]})",
                                 "test");
  EXPECT_EQ(j["c"][1]["x"], 4);
}

TEST(InputJson, SyntaxErrorsAndDeepNestingAreInputErrors) {
  expect_contains(parse_error_of("{\"a\": 1,\n \"b\": }"), "not valid JSON at line 2");
  expect_contains(parse_error_of("{\"a\": \"\xff\"}"), "not valid JSON");
  expect_contains(parse_error_of(""), "not valid JSON");
  expect_contains(parse_error_of("{} {}"), "not valid JSON");
  expect_contains(parse_error_of(std::string(100000, '[') + std::string(100000, ']')),
                  "nested deeper than");
  const std::string ok = std::string(kMaxJsonDepth, '[') + std::string(kMaxJsonDepth, ']');
  EXPECT_NO_THROW(parse_json_text(ok, "test"));
}

TEST(InputJson, ValidDocumentsParseAsBefore) {
  const std::string text = R"({"i": 4294967317, "u": 18446744073709551615, "d": 1e308,
                               "s": "x", "n": null, "a": [], "o": {}})";
  const auto j = parse_json_text(text, "test");
  EXPECT_EQ(j, nlohmann::json::parse(text));
}

class InputJsonFile : public ::testing::Test {
 protected:
  fs::path dir = fs::temp_directory_path() / ("hygipo_input_json_" + std::to_string(::getpid()));
  void SetUp() override { fs::create_directories(dir); }
  void TearDown() override { fs::remove_all(dir); }
  std::string write(const std::string& name, const std::string& text) {
    const auto p = (dir / name).string();
    std::ofstream(p) << text;
    return p;
  }
};

TEST_F(InputJsonFile, ConfigFilesNameTheFile) {
  for (const std::string text : {R"({"experiment": {"trials": 1e999}})",
                                 R"({"experiment": {"trials": -7, "trials": 5}})"}) {
    const std::string path = write("c.json", text);
    try {
      quad::load_config(path);
      FAIL() << "accepted " << text;
    } catch (const InputError& e) {
      expect_contains(e.what(), "config " + path);
    }
  }
}

}  // namespace
