// The shared sensor spec: JSON reader (proto::JsonFields, as the configs around it) and seeding.
#include "aemc/plant/sensors.h"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>

#include "aemc/plant/json_config.h"
#include "aemc/proto/controller_config.h"

namespace aemc::plant {

using nlohmann::json;

std::vector<SensorSpec> sensor_specs_from_json(const json& v, const std::string& path,
                                               const LinkConfig& default_uplink,
                                               std::size_t max_sensors, std::size_t states) {
  if (!v.is_array() || v.empty() || v.size() > max_sensors) {
    throw std::invalid_argument(path + ": must be an array of 1 to " + std::to_string(max_sensors) +
                                " sensor objects (got " +
                                (v.is_array() ? std::to_string(v.size()) : v.dump()) + ")");
  }
  std::vector<SensorSpec> out;
  std::size_t rows_total = 0;  // rows of C over the sensors so far (the outputs' bound)
  for (std::size_t i = 0; i < v.size(); ++i) {
    proto::JsonFields e(v[i], path + "[" + std::to_string(i) + "]");
    SensorSpec sp;
    const std::size_t len = states > 0 ? states : 3;
    if (states > 0 && !e.Has("c")) {
      e.Fail("c",
             "required: the sensor's row over the plant's " + std::to_string(states) + " states");
    }
    if (e.Has("c")) {
      const json& c = e.Raw("c");
      // One row, or an array of rows (a multi-row sensor).
      const bool nested = c.is_array() && !c.empty() && c[0].is_array();
      const std::size_t nrows = nested ? c.size() : 1;
      rows_total += nrows;
      if (rows_total > max_sensors) {
        e.Fail("c", "at most " + std::to_string(max_sensors) + " rows over all sensors (got " +
                        std::to_string(rows_total) + " so far)");
      }
      for (std::size_t q = 0; q < nrows; ++q) {
        const json& row = nested ? c[q] : c;
        const std::string what = nested ? "row " + std::to_string(q) + " " : std::string();
        bool ok = row.is_array() && row.size() == len;
        for (std::size_t k = 0; ok && k < len; ++k)
          ok = row[k].is_number() && std::isfinite(row[k].get<double>());
        if (!ok) {
          e.Fail("c", what + (states > 0 ? "must be " + std::to_string(states) +
                                               " finite numbers, one per state of the plant (got " +
                                               row.dump() + ")"
                                         : "must be 3 finite numbers over (position, velocity, "
                                           "disturbance) (got " +
                                               row.dump() + ")"));
        }
        std::vector<double> r = row.get<std::vector<double>>();
        if (states == 0 && r[2] != 0.0)
          e.Fail("c", what +
                          "the simulated sensors measure position and velocity: c[2] must be 0 "
                          "(got " +
                          row.dump() + ")");
        if (std::all_of(r.begin(), r.end(), [](double x) { return x == 0.0; }))
          e.Fail("c", what + "must not be all zero (got " + row.dump() + ")");
        if (q == 0) {
          sp.c = std::move(r);
        } else {
          sp.more_rows.push_back(std::move(r));
        }
      }
    } else {
      ++rows_total;
    }
    const double rate = e.RequiredNumber("rate_hz", 0.0, 1e6, true);
    sp.period_us = static_cast<std::int64_t>(std::llround(1e6 / rate));
    if (sp.period_us < 100) {
      std::ostringstream os;
      os << "must give a period of at least 100 us (got " << rate << ")";
      e.Fail("rate_hz", os.str());
    }
    sp.jitter_us = e.Integer("jitter_us", 0, 0, 3'600'000'000);
    sp.phase_us = e.Integer("phase_us", 0, 0, 3'600'000'000);
    sp.noise_sd = e.Number("noise_sd", 0.0, 0.0, 1e9);
    sp.design_noise_sd = e.Number("design_noise_sd", sp.noise_sd, 0.0, 1e9, true);
    sp.seed = static_cast<std::uint64_t>(
        e.Integer("seed", static_cast<std::int64_t>(i + 1), 0, INT64_MAX));
    sp.uplink =
        e.Has("uplink") ? link_config_from_json(e.Raw("uplink"), e.Path("uplink")) : default_uplink;
    sp.uplink.validate(e.path() + ".uplink");
    e.RejectUnknown();
    out.push_back(sp);
  }
  return out;
}

SensorStreams sensor_streams(std::uint64_t run_seed, const SensorSpec& sp, std::size_t index) {
  const std::uint64_t k = index + 1;
  return SensorStreams{
      Rng(derive_seed(run_component_seed(run_seed, RunComponent::kMass) ^ sp.seed, k)),
      Rng(derive_seed(run_component_seed(run_seed, RunComponent::kSampling) ^ sp.seed, k)),
      derive_seed(run_component_seed(run_seed, RunComponent::kUplink) ^ sp.uplink.seed, k)};
}

double sensor_reading(const SensorSpec& sp, double p, double v, Rng& noise) {
  return sp.c[0] * p + sp.c[1] * v + sp.noise_sd * noise.normal();
}

double sensor_reading(const SensorSpec& sp, const std::vector<double>& x, Rng& noise) {
  double y = 0.0;
  for (std::size_t k = 0; k < sp.c.size() && k < x.size(); ++k) y += sp.c[k] * x[k];
  return y + sp.noise_sd * noise.normal();
}

std::vector<double> sensor_readings(const SensorSpec& sp, double p, double v, Rng& noise) {
  std::vector<double> y{sensor_reading(sp, p, v, noise)};
  for (const std::vector<double>& r : sp.more_rows) {
    y.push_back(r[0] * p + r[1] * v + sp.noise_sd * noise.normal());
  }
  return y;
}

std::vector<double> sensor_readings(const SensorSpec& sp, const std::vector<double>& x,
                                    Rng& noise) {
  std::vector<double> y{sensor_reading(sp, x, noise)};
  for (const std::vector<double>& r : sp.more_rows) {
    double yr = 0.0;
    for (std::size_t k = 0; k < r.size() && k < x.size(); ++k) yr += r[k] * x[k];
    y.push_back(yr + sp.noise_sd * noise.normal());
  }
  return y;
}

std::int64_t sensor_interval_us(const SensorSpec& sp, Rng& sampling) {
  std::int64_t dt = sp.period_us;
  if (sp.jitter_us > 0) {
    dt += static_cast<std::int64_t>(sampling.uniform01() * static_cast<double>(sp.jitter_us));
  }
  return dt;
}

}  // namespace aemc::plant
