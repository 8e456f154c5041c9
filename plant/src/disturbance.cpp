// Disturbance profile evaluation and validation.
#include "aemc/plant/disturbance.h"

#include <algorithm>
#include <cmath>

#include "validate.h"

namespace aemc::plant {

namespace {
constexpr double kTwoPi = 6.283185307179586476925286766559;
}  // namespace

double DisturbanceProfile::at(double t_s) const {
  double d = 0.0;
  for (const StepTerm& s : steps) {
    if (t_s >= s.t0_s) d += s.amplitude;
  }
  for (const RampTerm& r : ramps) {
    if (t_s >= r.t0_s) d += r.slope_per_s * (t_s - r.t0_s);
  }
  for (const SinusoidTerm& w : sinusoids) {
    d += w.amplitude * std::sin(kTwoPi * w.freq_hz * t_s + w.phase_rad);
  }
  return d;
}

bool DisturbanceProfile::piecewise_constant() const {
  for (const RampTerm& r : ramps) {
    if (r.slope_per_s != 0.0) return false;
  }
  for (const SinusoidTerm& w : sinusoids) {
    if (w.amplitude != 0.0) return false;
  }
  return true;
}

std::vector<std::int64_t> DisturbanceProfile::breakpoints_us() const {
  std::vector<std::int64_t> out;
  out.reserve(steps.size() + ramps.size());
  for (const StepTerm& s : steps) out.push_back(std::llround(s.t0_s * 1e6));
  for (const RampTerm& r : ramps) out.push_back(std::llround(r.t0_s * 1e6));
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

void DisturbanceProfile::validate(const std::string& field) const {
  // Onset times are bounded so that the microsecond rounding cannot overflow (1e9 s ~ 31 years).
  constexpr double kMaxOnset_s = 1e9;
  for (std::size_t i = 0; i < steps.size(); ++i) {
    const std::string f = field + ".steps[" + std::to_string(i) + "]";
    detail::require_range(f + ".t0_s", steps[i].t0_s, -kMaxOnset_s, kMaxOnset_s);
    detail::require_finite(f + ".amplitude", steps[i].amplitude);
  }
  for (std::size_t i = 0; i < ramps.size(); ++i) {
    const std::string f = field + ".ramps[" + std::to_string(i) + "]";
    detail::require_range(f + ".t0_s", ramps[i].t0_s, -kMaxOnset_s, kMaxOnset_s);
    detail::require_finite(f + ".slope_per_s", ramps[i].slope_per_s);
  }
  for (std::size_t i = 0; i < sinusoids.size(); ++i) {
    const std::string f = field + ".sinusoids[" + std::to_string(i) + "]";
    detail::require_finite(f + ".amplitude", sinusoids[i].amplitude);
    detail::require_non_negative(f + ".freq_hz", sinusoids[i].freq_hz);
    detail::require_finite(f + ".phase_rad", sinusoids[i].phase_rad);
  }
}

}  // namespace aemc::plant
