// Template definitions of hygipo/settings_fields.hpp.
#pragma once

#include <cmath>
#include <sstream>

namespace hygipo::fields {

namespace detail {
inline std::string number_text(double x) {
  if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
  if (x == std::floor(x) && std::abs(x) < 1e15 && std::abs(x) >= 1e5)
    return std::to_string(static_cast<long long>(x));  // 1073741824, not 1.07374e+09
  std::ostringstream o;
  o << x;
  return o.str();
}
[[noreturn]] inline void fail(std::string_view key, const std::string& rule) {
  throw SettingError(std::string(key), rule);
}
inline void check_number(std::string_view key, double x, const Range& r) {
  if (!r.contains(x)) fail(key, "value " + number_text(x) + " is outside " + r.text());
}
template <class... F>
struct Overload : F... {
  using F::operator()...;
};
template <class... F>
Overload(F...) -> Overload<F...>;
}  // namespace detail

template <class S>
void check(const SettingTable<S>& table, const S& s_const) {
  S& s = const_cast<S&>(s_const);
  for (const auto& f : table) {
    const Range& r = f.range;
    std::visit(
        detail::Overload{
            [&](double& (*a)(S&)) { detail::check_number(f.key, a(s), r); },
            [&](int& (*a)(S&)) { detail::check_number(f.key, a(s), r); },
            [&](std::uint64_t& (*a)(S&)) { detail::check_number(f.key, static_cast<double>(a(s)), r); },
            [&](bool& (*)(S&)) {},
            [&](std::string& (*a)(S&)) {
              bool ok = f.choices.empty();
              for (const auto& c : f.choices) ok = ok || c == a(s);
              if (!ok) detail::fail(f.key, "\"" + a(s) + "\" is not an allowed value");
            },
            [&](Eigen::Vector3d& (*a)(S&)) {
              for (int i = 0; i < 3; ++i) detail::check_number(f.key, a(s)[i], r);
            },
            [&](std::vector<int>& (*a)(S&)) {
              for (int x : a(s)) detail::check_number(f.key, x, r);
            },
            [&](std::vector<std::string>& (*)(S&)) {},
            [&](std::vector<Eigen::Vector3d>& (*a)(S&)) {
              for (const auto& p : a(s))
                for (int i = 0; i < 3; ++i) detail::check_number(f.key, p[i], r);
            }},
        f.access);
  }
}

}  // namespace hygipo::fields
