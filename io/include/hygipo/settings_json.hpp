// The JSON view of a settings field table (hygipo/settings_fields.hpp): reading a value into a
// field with its range check, writing a field's value, and the docs rows that show defaults.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

#include "hygipo/settings_fields.hpp"

namespace hygipo::fields {

namespace detail {
inline nlohmann::json number_json(double x) {
  if (std::isinf(x)) return x > 0 ? nlohmann::json("inf") : nlohmann::json("-inf");
  return x;
}
inline double read_number(std::string_view key, const nlohmann::json& v, const Range& r) {
  double x;
  if (r.allow_inf && v.is_string() && (v == "inf" || v == "none"))
    x = std::numeric_limits<double>::infinity();
  else if (v.is_number())
    x = v.get<double>();
  else
    fail(key, std::string("must be a number") + (r.allow_inf ? " or \"inf\"" : "") + ", got " +
                  v.type_name());
  if (!r.contains(x)) fail(key, "value " + number_text(x) + " is outside " + r.text());
  return x;
}
inline long long read_integer(std::string_view key, const nlohmann::json& v, const Range& r) {
  if (!v.is_number_integer()) fail(key, std::string("must be an integer, got ") + v.type_name());
  if (v.is_number_unsigned() && v.get<std::uint64_t>() > (1ULL << 62))
    fail(key, "value " + v.dump() + " is outside " + r.text());
  const long long x = v.get<long long>();
  if (!r.contains(static_cast<double>(x))) fail(key, "value " + std::to_string(x) + " is outside " + r.text());
  return x;
}
}  // namespace detail

/// The field's value as JSON (infinite numbers as "inf").
template <class S>
nlohmann::json get(const SettingField<S>& f, const S& s_const) {
  S& s = const_cast<S&>(s_const);  // the accessors are only read through here
  return std::visit(
      detail::Overload{
          [&](double& (*a)(S&)) -> nlohmann::json { return detail::number_json(a(s)); },
          [&](int& (*a)(S&)) -> nlohmann::json { return a(s); },
          [&](std::uint64_t& (*a)(S&)) -> nlohmann::json { return a(s); },
          [&](bool& (*a)(S&)) -> nlohmann::json { return a(s); },
          [&](std::string& (*a)(S&)) -> nlohmann::json { return a(s); },
          [&](Eigen::Vector3d& (*a)(S&)) -> nlohmann::json {
            const Eigen::Vector3d& v = a(s);
            return nlohmann::json::array({detail::number_json(v[0]), detail::number_json(v[1]),
                                          detail::number_json(v[2])});
          },
          [&](std::vector<int>& (*a)(S&)) -> nlohmann::json { return a(s); },
          [&](std::vector<std::string>& (*a)(S&)) -> nlohmann::json { return a(s); },
          [&](std::vector<Eigen::Vector3d>& (*a)(S&)) -> nlohmann::json {
            nlohmann::json arr = nlohmann::json::array();
            for (const auto& v : a(s)) arr.push_back(nlohmann::json::array({v[0], v[1], v[2]}));
            return arr;
          }},
      f.access);
}

template <class S>
void set(const SettingField<S>& f, S& s, const nlohmann::json& v) {
  const std::string_view key = f.key;
  const Range& r = f.range;
  auto vec3 = [&](const nlohmann::json& e, const char* what) {
    if (!e.is_array() || e.size() != 3) detail::fail(key, std::string("must be ") + what);
    Eigen::Vector3d p;
    for (int i = 0; i < 3; ++i) {
      if (!e[i].is_number()) detail::fail(key, std::string("must be ") + what);
      p[i] = e[i].get<double>();
      if (!r.contains(p[i]))
        detail::fail(key, "entry " + std::to_string(i) + " = " + detail::number_text(p[i]) +
                              " is outside " + r.text());
    }
    return p;
  };
  std::visit(
      detail::Overload{
          [&](double& (*a)(S&)) { a(s) = detail::read_number(key, v, r); },
          [&](int& (*a)(S&)) { a(s) = static_cast<int>(detail::read_integer(key, v, r)); },
          [&](std::uint64_t& (*a)(S&)) {
            a(s) = static_cast<std::uint64_t>(detail::read_integer(key, v, r));
          },
          [&](bool& (*a)(S&)) {
            if (!v.is_boolean()) detail::fail(key, std::string("must be true or false, got ") + v.type_name());
            a(s) = v.get<bool>();
          },
          [&](std::string& (*a)(S&)) {
            std::string list;
            for (const auto& c : f.choices) list += (list.empty() ? "\"" : ", \"") + std::string(c) + "\"";
            if (!v.is_string()) detail::fail(key, "must be a string" + (list.empty() ? "" : ": one of " + list));
            const std::string x = v.get<std::string>();
            bool ok = f.choices.empty();
            for (const auto& c : f.choices) ok = ok || c == x;
            if (!ok) detail::fail(key, "\"" + x + "\" is not one of " + list);
            a(s) = x;
          },
          [&](Eigen::Vector3d& (*a)(S&)) { a(s) = vec3(v, "an array of 3 numbers"); },
          [&](std::vector<int>& (*a)(S&)) {
            if (!v.is_array()) detail::fail(key, "must be an array of integers");
            std::vector<int> out;
            for (const auto& e : v) out.push_back(static_cast<int>(detail::read_integer(key, e, r)));
            a(s) = out;
          },
          [&](std::vector<std::string>& (*a)(S&)) {
            if (!v.is_array()) detail::fail(key, "must be an array of strings");
            std::vector<std::string> out;
            for (const auto& e : v) {
              if (!e.is_string()) detail::fail(key, "must be an array of strings");
              out.push_back(e.get<std::string>());
            }
            a(s) = out;
          },
          [&](std::vector<Eigen::Vector3d>& (*a)(S&)) {
            if (!v.is_array()) detail::fail(key, "must be an array of [x, y, z] arrays");
            std::vector<Eigen::Vector3d> out;
            for (const auto& e : v) out.push_back(vec3(e, "an array of [x, y, z] arrays"));
            a(s) = out;
          }},
      f.access);
}

/// "| key | unit | range | default | meaning |" rows, keys prefixed by `prefix`.
template <class S>
std::string markdown_rows(const SettingTable<S>& table, std::string_view prefix) {
  const S defaults{};
  std::string out;
  for (const auto& f : table) {
    const bool numeric = !std::holds_alternative<bool& (*)(S&)>(f.access) &&
                         !std::holds_alternative<std::string& (*)(S&)>(f.access) &&
                         !std::holds_alternative<std::vector<std::string>& (*)(S&)>(f.access);
    std::string range = numeric ? f.range.text() : "";
    if (!f.choices.empty()) {
      for (const auto& c : f.choices) range += (range.empty() ? "" : ", ") + std::string(c);
    }
    if (std::holds_alternative<bool& (*)(S&)>(f.access)) range = "true, false";
    out += "| `" + std::string(prefix) + std::string(f.key) + "` | " +
           (f.unit.empty() ? "–" : std::string(f.unit)) + " | " + (range.empty() ? "–" : range) +
           " | `" + get(f, defaults).dump() + "` | " + std::string(f.doc) + " |\n";
  }
  return out;
}

}  // namespace hygipo::fields

namespace hygipo {

/// LearnerSettings as JSON: its own fields at the top level, "trust_region" and "qp" as
/// objects (every key of the three tables; `threads` is a run setting and not included).
nlohmann::json learner_settings_to_json(const LearnerSettings& s);
/// Starts from the defaults and sets the keys present; an unknown key, a wrong type or a value
/// outside its range is an InputError naming `source`, the key path and the rule.
LearnerSettings learner_settings_from_json(const nlohmann::json& j, const std::string& source);

}  // namespace hygipo
