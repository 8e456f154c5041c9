// Noise-power interpretation and the zero-order-held Gaussian noise source.
#include "aemc/plant/noise.h"

namespace aemc::plant {

const char* to_string(NoisePowerMode mode) {
  switch (mode) {
    case NoisePowerMode::kBandLimited:
      return "band_limited";
    case NoisePowerMode::kVariance:
      return "variance";
  }
  return "band_limited";
}

std::optional<NoisePowerMode> parse_noise_power_mode(std::string_view text) {
  if (text == "band_limited") return NoisePowerMode::kBandLimited;
  if (text == "variance") return NoisePowerMode::kVariance;
  return std::nullopt;
}

double noise_variance(double power, double period_s, NoisePowerMode mode) {
  return mode == NoisePowerMode::kBandLimited ? power / period_s : power;
}

HeldNoise::HeldNoise(double sigma, std::int64_t step_us, std::uint64_t seed)
    : sigma_(sigma), step_us_(step_us), rng_(seed) {}

double HeldNoise::at(std::int64_t t_us) {
  if (!active()) return 0.0;
  const std::int64_t k = t_us < 0 ? 0 : t_us / step_us_;
  while (index_ < k) {
    value_ = sigma_ * rng_.normal();
    ++index_;
  }
  return value_;
}

}  // namespace aemc::plant
