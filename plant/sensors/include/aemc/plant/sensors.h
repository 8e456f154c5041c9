// Several sensors on one mass plant, shared by aemc-sim (scenario "sensors") and aemc-plant
// (plant config "sensors"): the spec, its JSON reader and the seeding of each sensor's random
// streams, so that one run seed gives one realisation in both programs.
#pragma once

#include <cstddef>
#include <cstdint>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "aemc/plant/link.h"
#include "aemc/plant/rng.h"

namespace aemc::plant {

/// One sensor of a multi-sensor mass plant: y = c . (p, v) + noise, sampled every period_us
/// (+ uniform jitter), from phase_us on, stamped t_us on the plant clock, sent over its own
/// uplink (delay, loss, jitter: its own impairments). Sensor i publishes with ch = i.
struct SensorSpec {
  std::vector<double> c = {1.0, 0.0, 0.0};  ///< row of C over (position, velocity, disturbance)
  /// Further rows of a multi-row sensor (JSON "c" an array of rows: c is the first), each as
  /// c; its reading is one y per row (sensor_readings), each with its own noise sample.
  std::vector<std::vector<double>> more_rows;
  std::int64_t period_us = 40'000;
  std::int64_t jitter_us = 0;
  std::int64_t phase_us = 0;  ///< first sample at this time
  double noise_sd = 0.0;      ///< white Gaussian noise per sample [y unit]
  /// Noise the observer design assumes (default noise_sd); its density noise_sd^2 / rate
  /// goes to ControllerConfig::channel_noise_density.
  double design_noise_sd = 0.0;
  std::uint64_t seed = 0;  ///< xored into the sensor's noise and sampling seeds
  LinkConfig uplink;       ///< default: the config's uplink
};

/// Reads a "sensors" array (1 to max_sensors objects {c (a row, or an array of rows: a
/// multi-row sensor, at most max_sensors rows over all sensors), rate_hz, jitter_us, phase_us,
/// noise_sd, design_noise_sd, seed, uplink}); `path` is the array's field path, every error
/// names "<path>[i].<field>" and the value. Sensors without an uplink get default_uplink.
/// states = 0: the mass plant's rows over (position, velocity, disturbance), as above;
/// states = n > 0: a "matrices" plant's rows, c required, n finite numbers over its state x.
/// @throws std::invalid_argument
std::vector<SensorSpec> sensor_specs_from_json(const nlohmann::json& v, const std::string& path,
                                               const LinkConfig& default_uplink,
                                               std::size_t max_sensors, std::size_t states = 0);

/// The random streams of sensor `index` in a run with seed run_seed: its noise, its sampling
/// jitter and its uplink's seed (derive_seed(run_component_seed(run_seed, ...) ^ spec.seed,
/// index + 1)).
struct SensorStreams {
  Rng noise;
  Rng sampling;
  std::uint64_t uplink_seed = 0;
};
SensorStreams sensor_streams(std::uint64_t run_seed, const SensorSpec& spec, std::size_t index);

/// The sensor's reading of the true position p and velocity v (draws one noise sample).
double sensor_reading(const SensorSpec& spec, double p, double v, Rng& noise);
/// The sensor's reading c . x of a "matrices" plant's state x (draws one noise sample).
double sensor_reading(const SensorSpec& spec, const std::vector<double>& x, Rng& noise);

/// Every row's reading (c, then more_rows), one noise sample per row in that order: for a
/// one-row sensor exactly sensor_reading's value and draw.
std::vector<double> sensor_readings(const SensorSpec& spec, double p, double v, Rng& noise);
std::vector<double> sensor_readings(const SensorSpec& spec, const std::vector<double>& x,
                                    Rng& noise);

/// The time to the sensor's next sample: period_us + U[0, jitter_us) (draws one jitter sample
/// when jitter_us > 0).
std::int64_t sensor_interval_us(const SensorSpec& spec, Rng& sampling);

}  // namespace aemc::plant
