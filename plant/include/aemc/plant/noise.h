// Band-limited white noise: how a "noise power" setting becomes a sample variance, and a
// zero-order-held Gaussian noise source on a fixed grid of plant time.
#pragma once

#include <cstdint>
#include <optional>
#include <string_view>

#include "aemc/plant/rng.h"

namespace aemc::plant {

/// How a configured noise "power" number is read.
enum class NoisePowerMode {
  /// The number is the power spectral density height of band-limited white noise (Simulink's
  /// Band-Limited White Noise block): a sample held for T seconds has variance power / T.
  /// With Table II, sensor power 100e-3 at T = 0.04 s gives variance 2.5 (sigma 1.58 m) and
  /// actuator power 100e-6 at a 1 ms noise step gives variance 0.1 N^2 (sigma 0.316 N).
  kBandLimited,
  /// The number is the variance of each sample itself (units squared).
  kVariance,
};

/// "band_limited" or "variance".
const char* to_string(NoisePowerMode mode);
/// Inverse of to_string; nullopt for any other text.
std::optional<NoisePowerMode> parse_noise_power_mode(std::string_view text);

/// Variance of one noise sample: power / period_s (kBandLimited) or power (kVariance).
/// @pre power >= 0, period_s > 0.
double noise_variance(double power, double period_s, NoisePowerMode mode);

/// Zero-mean Gaussian noise, constant on each interval [k step, (k + 1) step) of plant time,
/// k = 0, 1, ...; value k is the k-th normal draw of its own stream, so the realisation does
/// not depend on how often or when the owner looks at it. A zero sigma never draws.
class HeldNoise {
 public:
  /// @pre sigma >= 0, step_us >= 1 (validated by the owning config).
  HeldNoise(double sigma, std::int64_t step_us, std::uint64_t seed);

  /// True when sigma > 0 (the owner then has to stop integration at interval boundaries).
  bool active() const { return sigma_ > 0.0; }

  /// The value on the interval that contains t_us. Draws forward as needed; a t_us before the
  /// current interval returns the current value (time never runs backwards here).
  double at(std::int64_t t_us);

  /// The first interval boundary strictly after t_us (t_us >= 0).
  std::int64_t next_boundary_after(std::int64_t t_us) const {
    return (t_us / step_us_ + 1) * step_us_;
  }

  /// The value most recently returned by at() (0 before the first call).
  double current() const { return value_; }
  double sigma() const { return sigma_; }
  std::int64_t step_us() const { return step_us_; }

 private:
  double sigma_;
  std::int64_t step_us_;
  Rng rng_;
  std::int64_t index_ = -1;  // interval whose value is in value_
  double value_ = 0.0;
};

}  // namespace aemc::plant
