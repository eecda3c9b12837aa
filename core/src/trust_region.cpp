#include "hygipo/trust_region.hpp"

#include "hygipo/settings_fields.hpp"

#include <algorithm>
#include <string>

namespace hygipo {

void TrustRegionSettings::validate() const {
  fields::check(trust_region_fields(), *this);  // the ranges of single fields
  if (!(max_radius >= initial_radius)) throw SettingError("max_radius", "must be >= initial_radius");
  if (!(min_radius <= initial_radius)) throw SettingError("min_radius", "must be <= initial_radius");
  if (!(accept_ratio < grow_ratio)) throw SettingError("accept_ratio", "must be below grow_ratio");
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

void TrustRegion::undo_step(double step_norm) {
  set_radius(std::max(settings_.min_radius, std::min(radius_, step_norm) * settings_.shrink_factor));
}

}  // namespace hygipo
