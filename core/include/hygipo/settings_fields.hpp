// One field table per settings struct (name, unit, range, default, one-line doc): the single
// source from which the config reader and writer, range validation, `--set`, and the settings
// tables of docs/formats.md are made. A table belongs to its struct; an application composes
// the tables of the structs it holds under section prefixes (quadcopter/src/config.cpp).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <limits>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

#include "hygipo/experiment.hpp"

namespace hygipo {

/// Allowed values of a number (each entry of a vector or list): [lo, hi], either end open.
struct Range {
  double lo = -std::numeric_limits<double>::infinity();
  double hi = std::numeric_limits<double>::infinity();
  bool lo_open = false, hi_open = false;
  bool allow_inf = false;  ///< the string "inf" stands for +∞ (an absent bound)
  bool contains(double x) const;
  std::string text() const;  ///< "[0, 1)", "(0, inf]", …
};

template <class S>
struct SettingField {
  using Access =
      std::variant<double& (*)(S&), int& (*)(S&), std::uint64_t& (*)(S&), bool& (*)(S&),
                   std::string& (*)(S&), Eigen::Vector3d& (*)(S&), std::vector<int>& (*)(S&),
                   std::vector<std::string>& (*)(S&), std::vector<Eigen::Vector3d>& (*)(S&)>;
  std::string_view key;  ///< dotted path within S's table
  std::string_view unit;
  std::string_view doc;
  Access access;
  Range range;
  std::vector<std::string_view> choices;  ///< allowed strings (empty: any)
};

template <class S>
using SettingTable = std::vector<SettingField<S>>;

const SettingTable<TrustRegionSettings>& trust_region_fields();
const SettingTable<QpSettings>& qp_fields();
/// LearnerSettings' own scalars (its trust_region and qp have their own tables; `threads` is a
/// run setting, not part of a config).
const SettingTable<LearnerSettings>& learner_fields();

namespace fields {

/// Throws SettingError for the first field whose value is outside its range or choices.
template <class S>
void check(const SettingTable<S>& table, const S& s);
}  // namespace fields
}  // namespace hygipo

#include "hygipo/settings_fields_impl.hpp"
