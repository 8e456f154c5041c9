// Bit-reproducible random streams for the plant and network-impairment models.
#pragma once

#include <cstdint>
#include <random>

namespace aemc::plant {

/// The splitmix64 output function (Steele, Lea, Flood 2014): a bijective 64-bit mixer.
std::uint64_t splitmix64(std::uint64_t x);

/// Seed of the independent sub-stream `stream` of the user seed `seed`. Each model keeps one
/// generator per source of randomness (actuator noise, sensor noise, loss, jitter, ...) so that
/// changing one setting does not shift the random numbers another source sees (common random
/// numbers across a parameter sweep).
std::uint64_t derive_seed(std::uint64_t seed, std::uint64_t stream);

/// The components of one run that draw random numbers, each seeded apart from the run's seed.
enum class RunComponent : std::uint64_t {
  kMass = 1,
  kRotary = 2,
  kUplink = 3,
  kDownlink = 4,
  kSampling = 5,
};

/// Seed of component `c` in a run seeded `run_seed` (to be xored with the component's own
/// configured seed). aemc-sim and aemc-plant both take their seeds from here, so a plant run
/// with `--seed S` sees the noise, loss and jitter realisation `aemc-sim --seed S` simulates.
std::uint64_t run_component_seed(std::uint64_t run_seed, RunComponent c);

/// A random stream whose output depends only on the seed.
///
/// The engine is std::mt19937_64, whose output sequence the C++ standard fixes. The transforms
/// to uniform, normal and Pareto variates are written here from raw 64-bit draws instead of
/// using <random>'s distributions, whose algorithms the standard leaves to the implementation.
/// The transforms use std::log/std::sqrt/std::cos/std::pow, so two runs on the same platform
/// are bit-identical; across C libraries results may differ in the last bits.
class Rng {
 public:
  explicit Rng(std::uint64_t seed) : engine_(seed) {}

  /// One raw 64-bit draw.
  std::uint64_t next_u64() { return engine_(); }

  /// Uniform on [0, 1) with 53 random bits: (x >> 11) * 2^-53. One draw.
  double uniform01();

  /// Uniform on (0, 1]: ((x >> 11) + 1) * 2^-53, safe as the argument of log or of a negative
  /// power. One draw.
  double uniform01_open_low();

  /// Uniform on [lo, hi). One draw.
  double uniform(double lo, double hi);

  /// True with probability p (uniform01() < p, so p = 0 never and p = 1 always). One draw,
  /// whatever p is.
  bool bernoulli(double p);

  /// Standard normal by the Box-Muller transform. Draws two uniforms every second call and
  /// returns the cached sine branch on the other.
  double normal();

  /// Normal with the given mean and standard deviation.
  double normal(double mean, double sigma) { return mean + sigma * normal(); }

  /// Pareto type I: support [scale, inf), P(X > x) = (scale / x)^shape, by inversion
  /// scale * u^(-1/shape) with u uniform on (0, 1]. Mean shape*scale/(shape-1) for shape > 1.
  /// @pre scale > 0, shape > 0. One draw.
  double pareto(double scale, double shape);

 private:
  std::mt19937_64 engine_;
  double cached_normal_ = 0.0;
  bool has_cached_normal_ = false;
};

}  // namespace aemc::plant
