// External disturbance profile: a sum of step, ramp and sinusoid terms (force in N or torque
// in N m, whichever the plant it is given to takes).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace aemc::plant {

/// amplitude for t >= t0_s, 0 before.
struct StepTerm {
  double t0_s = 0.0;
  double amplitude = 0.0;
};

/// slope_per_s * (t - t0_s) for t >= t0_s, 0 before (unbounded: a ramp never levels off).
struct RampTerm {
  double t0_s = 0.0;
  double slope_per_s = 0.0;
};

/// amplitude * sin(2 pi freq_hz t + phase_rad), for all t.
struct SinusoidTerm {
  double amplitude = 0.0;
  double freq_hz = 0.0;
  double phase_rad = 0.0;
};

/// d(t) = sum of all terms. An empty profile is d = 0.
struct DisturbanceProfile {
  std::vector<StepTerm> steps;
  std::vector<RampTerm> ramps;
  std::vector<SinusoidTerm> sinusoids;

  /// d(t_s).
  double at(double t_s) const;

  /// True if d is constant between the onset times of its steps and ramps, i.e. it has no
  /// ramp with a non-zero slope and no sinusoid with a non-zero amplitude. The plants then
  /// integrate exactly between onsets; otherwise they use fine fixed sub-steps.
  bool piecewise_constant() const;

  /// Step and ramp onset times, rounded to whole microseconds, sorted and unique: the plants
  /// stop integration there, so a step acts from its onset on the 1 us grid.
  std::vector<std::int64_t> breakpoints_us() const;

  /// @throws std::invalid_argument naming `field`.steps[i].t0_s etc. for non-finite values or a
  /// negative frequency.
  void validate(const std::string& field = "disturbance") const;
};

}  // namespace aemc::plant
