#include "hygipo/settings_json.hpp"

#include "hygipo/types.hpp"

namespace hygipo {

namespace {

template <class S>
void write_table(const SettingTable<S>& table, const S& s, nlohmann::json& out) {
  for (const auto& f : table) out[std::string(f.key)] = fields::get(f, s);
}

template <class S>
void read_table(const SettingTable<S>& table, S& s, const nlohmann::json& j,
                const std::string& source, const std::string& prefix,
                const std::vector<std::string>& sections) {
  if (!j.is_object())
    throw InputError(source + ": " + (prefix.empty() ? "learner settings" : prefix) +
                     " must be an object");
  for (const auto& [key, value] : j.items()) {
    bool known = false;
    for (const auto& sec : sections) known = known || sec == key;
    for (const auto& f : table) {
      if (f.key != key) continue;
      known = true;
      try {
        fields::set(f, s, value);
      } catch (const SettingError& e) {
        throw InputError(source + ": " + prefix + e.key() + " " + e.rule());
      }
    }
    if (!known) {
      std::string allowed;
      for (const auto& f : table) allowed += (allowed.empty() ? "" : ", ") + std::string(f.key);
      for (const auto& sec : sections) allowed += ", " + sec;
      throw InputError(source + ": unknown key " + prefix + key + " (known: " + allowed + ")");
    }
  }
}

}  // namespace

nlohmann::json learner_settings_to_json(const LearnerSettings& s) {
  nlohmann::json j = nlohmann::json::object();
  write_table(learner_fields(), s, j);
  write_table(trust_region_fields(), s.trust_region, j["trust_region"]);
  write_table(qp_fields(), s.qp, j["qp"]);
  return j;
}

LearnerSettings learner_settings_from_json(const nlohmann::json& j, const std::string& source) {
  LearnerSettings s;
  read_table(learner_fields(), s, j, source, "", {"trust_region", "qp"});
  if (j.contains("trust_region"))
    read_table(trust_region_fields(), s.trust_region, j["trust_region"], source, "trust_region.", {});
  if (j.contains("qp")) read_table(qp_fields(), s.qp, j["qp"], source, "qp.", {});
  try {
    s.validate();
  } catch (const SettingError& e) {
    throw InputError(source + ": " + e.key() + " " + e.rule());
  }
  return s;
}

}  // namespace hygipo
