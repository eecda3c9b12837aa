#include "hygipo/trust_region.hpp"

#include <algorithm>
#include <string>

namespace hygipo {

void TrustRegionSettings::validate() const {
  auto bad = [](const std::string& key, const std::string& rule) {
    throw SettingError(key, rule);
  };
  if (!(initial_radius > 0)) bad("initial_radius", "must be > 0 (e.g. 0.02)");
  if (!(min_radius > 0)) bad("min_radius", "must be > 0");
  if (!(max_radius >= initial_radius)) bad("max_radius", "must be >= initial_radius");
  if (!(min_radius <= initial_radius)) bad("min_radius", "must be <= initial_radius");
  if (!(shrink_factor > 0 && shrink_factor < 1)) bad("shrink_factor", "must be in (0, 1)");
  if (!(grow_factor >= 1)) bad("grow_factor", "must be >= 1");
  if (!(accept_ratio < grow_ratio)) bad("accept_ratio", "must be below grow_ratio");
  if (max_reoptimizations < 0) bad("max_reoptimizations", "must be >= 0");
  if (!(constraint_tolerance >= 0)) bad("constraint_tolerance", "must be >= 0");
}

TrustRegion::TrustRegion(const TrustRegionSettings& settings)
    : settings_(settings), radius_(settings.initial_radius), attempt_radius_(radius_) {
  settings_.validate();
}

void TrustRegion::restore(double radius) {
  if (!(radius >= settings_.min_radius && radius <= settings_.max_radius))
    throw InputError("trust radius " + std::to_string(radius) + " outside [min_radius, max_radius]");
  radius_ = attempt_radius_ = radius;
}

void TrustRegion::set_radius(double r) {
  radius_ = std::clamp(r, settings_.min_radius, settings_.max_radius);
}

void TrustRegion::begin_update() { attempt_radius_ = radius_; }

bool TrustRegion::retry_after(AttemptOutcome why, int attempt) {
  if (why == AttemptOutcome::NoPredictedDecrease) return false;
  const bool last = attempt >= settings_.max_reoptimizations ||
                    attempt_radius_ * settings_.shrink_factor < settings_.min_radius;
  if (last) return false;
  attempt_radius_ *= settings_.shrink_factor;
  return true;
}

void TrustRegion::accept(double ratio, double step_norm) {
  double r = attempt_radius_;
  if (ratio >= settings_.grow_ratio && step_norm >= kTrustRegionBoundaryFraction * r)
    r = std::min(settings_.max_radius, r * settings_.grow_factor);
  set_radius(r);
}

void TrustRegion::reject() {
  set_radius(std::max(settings_.min_radius, attempt_radius_ * settings_.shrink_factor));
}

void TrustRegion::undo_step() {
  set_radius(std::max(settings_.min_radius, radius_ * settings_.shrink_factor));
}

}  // namespace hygipo
