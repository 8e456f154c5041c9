// Uniform, normal and Pareto transforms over std::mt19937_64, written out for reproducibility.
#include "aemc/plant/rng.h"

#include <cmath>

namespace aemc::plant {

namespace {
constexpr double kTwoPow53Inv = 1.0 / 9007199254740992.0;  // 2^-53
constexpr double kTwoPi = 6.283185307179586476925286766559;
}  // namespace

std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

std::uint64_t run_component_seed(std::uint64_t run_seed, RunComponent c) {
  return splitmix64(run_seed + 0x9E3779B97F4A7C15ULL * static_cast<std::uint64_t>(c));
}

std::uint64_t derive_seed(std::uint64_t seed, std::uint64_t stream) {
  return splitmix64(splitmix64(seed) ^ (stream * 0xD1B54A32D192ED03ULL + 1ULL));
}

double Rng::uniform01() { return static_cast<double>(engine_() >> 11) * kTwoPow53Inv; }

double Rng::uniform01_open_low() {
  return static_cast<double>((engine_() >> 11) + 1ULL) * kTwoPow53Inv;
}

double Rng::uniform(double lo, double hi) { return lo + (hi - lo) * uniform01(); }

bool Rng::bernoulli(double p) { return uniform01() < p; }

double Rng::normal() {
  if (has_cached_normal_) {
    has_cached_normal_ = false;
    return cached_normal_;
  }
  const double u1 = uniform01_open_low();
  const double u2 = uniform01();
  const double r = std::sqrt(-2.0 * std::log(u1));
  const double phi = kTwoPi * u2;
  cached_normal_ = r * std::sin(phi);
  has_cached_normal_ = true;
  return r * std::cos(phi);
}

double Rng::pareto(double scale, double shape) {
  return scale * std::pow(uniform01_open_low(), -1.0 / shape);
}

}  // namespace aemc::plant
