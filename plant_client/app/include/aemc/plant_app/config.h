// aemc-plant configuration: the JSON file (docs/config-plant.md) and the command-line overrides.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "aemc/mqtt/paho_transport.h"
#include "aemc/plant/command_buffer.h"
#include "aemc/plant/linear.h"
#include "aemc/plant/link.h"
#include "aemc/plant/mass.h"
#include "aemc/plant/rotary.h"
#include "aemc/plant/sensors.h"
#include "aemc/plant_sdk/broker.h"
#include "aemc/proto/messages.h"

namespace aemc::plant_app {

/// Version of aemc-plant (the project version).
const char* Version() noexcept;

enum class PlantKind { kMass, kRotary, kMatrices };

/// "mass", "rotary" or "matrices".
const char* to_string(PlantKind kind) noexcept;

using TlsConfig = plant_sdk::TlsConfig;
/// The broker settings (aemc/plant_sdk/broker.h); the client id defaults to
/// "aemc-plant-<plant_id>".
using BrokerConfig = plant_sdk::BrokerConfig;

/// Periodic sampling of the mass: sample k + 1 follows sample k after period_us + U[0, jitter_us).
struct SamplingConfig {
  std::int64_t period_us = 40'000;
  std::int64_t jitter_us = 0;
  std::uint64_t seed = 1;
};

struct PacingConfig {
  /// Plant time = (steady_now - start) * pace.
  double pace = 1.0;
  /// An event handled later than its scheduled wall time by more than this is an overrun [us].
  std::int64_t overrun_tolerance_us = 2000;
};

/// Fault injection (--clock-step): at plant time at_us the plant clock steps by delta_us (an
/// NTP step on the plant's host); stamps, apply times and echoes use the new clock from then on.
struct ClockStep {
  std::int64_t at_us = 0;
  std::int64_t delta_us = 0;
};

struct PlantAppConfig {
  std::string plant_id = "cil1";
  std::string topic_prefix = "aemc/v1";
  BrokerConfig broker;
  PlantKind kind = PlantKind::kMass;
  plant::MassPlantConfig mass;
  plant::RotaryPlantConfig rotary;
  /// "matrices": x' = A x + B u + E d (aemc/plant/linear.h, aemc-sim's reader); its sensors
  /// (required) have rows c over x; command_buffer.nu = its inputs.
  plant::LinearPlantConfig matrices;
  SamplingConfig sampling;  ///< mass only
  /// Mass only: several sensors (sensor i publishes with ch = i, each with its own C row, rate,
  /// jitter, phase, noise, seed and uplink), read and seeded as aemc-sim's scenario "sensors"
  /// (aemc/plant/sensors.h). Empty: the one position sensor of `sampling` and plant.mass.
  std::vector<plant::SensorSpec> sensors;
  plant::LinkConfig uplink;  ///< with sensors: the default of each sensor's uplink
  plant::LinkConfig downlink;
  plant::CommandBufferConfig command_buffer;
  /// Plant clock = plant time + this [us]: the stamps, apply times and echoes are on the plant
  /// clock, whose epoch is arbitrary (no clock synchronisation with the server).
  std::int64_t plant_clock_offset_us = 0;
  /// Plant seconds to run; 0 = until SIGINT/SIGTERM.
  double duration_s = 0.0;
  /// Mixed into every component seed (mass/rotary, sampling, uplink, downlink).
  std::uint64_t seed = 1;
  PacingConfig pacing;
  /// Tracking error is taken from this long after the last target change on [s].
  double settle_after_s = 15.0;
  /// At most one log line per rejection reason (and per overrun kind) per interval [s].
  double reject_log_interval_s = 1.0;
  /// Period of the counters log line [s]; 0 = never.
  double counters_log_period_s = 10.0;
  /// Refresh period of the console status line [s].
  double status_period_s = 0.25;
  /// Clock steps to inject, in time order (command line only; mass plant only).
  std::vector<ClockStep> clock_steps;

  /// Re-checks the cross-field rules after overrides. @throws std::invalid_argument naming the
  /// field (or the option).
  void Validate() const;
};

/// Parses the JSON document. Every field is checked; unknown fields are rejected.
/// @throws std::invalid_argument "<path>: <problem> (got <value>)".
PlantAppConfig ParsePlantAppConfig(const nlohmann::json& j);

/// Reads and parses a file. @throws std::invalid_argument prefixed with the file name.
PlantAppConfig LoadPlantAppConfig(const std::string& file);

/// Command-line overrides; an empty optional leaves the config value.
struct Overrides {
  std::optional<std::string> broker;
  std::optional<std::string> plant_id;
  std::optional<std::string> client_id;
  std::optional<double> duration_s;
  std::optional<double> pace;
  std::optional<std::uint64_t> seed;
  std::optional<double> uplink_delay_s;
  std::optional<double> downlink_delay_s;
  std::optional<double> loss;        ///< Bernoulli on both links
  std::optional<double> burst_loss;  ///< Gilbert-Elliott mean loss on both links
  double burst_length = 4.0;         ///< mean burst length [packets] for burst_loss
  std::optional<double> jitter_s;    ///< uniform [0, J] on both links
  std::vector<std::string> clock_steps;  ///< --clock-step T_S:DELTA_S, each parsed by ParseClockStep
};

/// Parses "T_S:DELTA_S" (plant seconds, T_S >= 0; DELTA_S non-zero, |DELTA_S| <= 1e6 s).
/// @throws std::invalid_argument "--clock-step: ... (got \"<text>\")".
ClockStep ParseClockStep(const std::string& text);

/// Applies the overrides and re-validates. @throws std::invalid_argument naming the option.
void ApplyOverrides(const Overrides& o, PlantAppConfig* c);

/// Paho client options: the broker settings, and the retained `offline` status on
/// {prefix}/plant/{id}/status as the last will. @throws std::invalid_argument (unreadable
/// password or TLS file, options the client refuses).
mqtt::ClientOptions MakeClientOptions(const PlantAppConfig& c);

/// The retained status message (QoS 1) of the plant.
mqtt::Message StatusMessage(const PlantAppConfig& c, proto::Status::State state);

}  // namespace aemc::plant_app
