// The controllers aemc-sim compares, behind one interface the simulated network talks to.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "aemc/loop/messages.h"
#include "aemc/sim/scenario.h"

namespace aemc::sim {

/// A measurement as it reaches the controller and a command as the controller sends it: the
/// loop core's typed protocol v1 messages, the same the daemon's loop takes and gives.
using MeasPacket = loop::Measurement;
using CmdPacket = loop::Command;

/// What a controller believes, for traces and the estimation metric.
struct Belief {
  bool has_estimate = false;
  std::int64_t stamp_us = 0;    ///< plant clock stamp the estimate refers to
  std::uint64_t meas_seq = 0;   ///< measurement that stamp belongs to
  double position = 0.0;
  double rate = 0.0;
  double disturbance = 0.0;
  double last_interval_s = 0.0;
  double loop_delay_s = 0.0;    ///< learned sample-to-apply delay (async-emc)
  std::vector<std::complex<double>> eso_eigs;
  std::vector<std::complex<double>> ctl_eigs;
};

class SimController {
 public:
  virtual ~SimController() = default;
  virtual std::string name() const = 0;
  /// A measurement arrives at server time now_us.
  virtual std::optional<CmdPacket> OnMeasurement(const MeasPacket& m, std::int64_t now_us) = 0;
  /// Periodic execution at server time now_us (only when the scenario says periodic).
  virtual std::optional<CmdPacket> OnTick(std::int64_t now_us) = 0;
  /// A new operator target at server time now_us.
  virtual void SetTarget(double r, std::int64_t now_us) = 0;
  /// One target per reference axis ("matrices" plants); only the EMC controllers have axes.
  virtual void SetTargetAxes(const std::vector<double>& r, std::int64_t now_us) {
    SetTarget(r.empty() ? 0.0 : r[0], now_us);
  }
  virtual Belief belief() const = 0;
  /// Counters worth reporting (name, value).
  virtual std::vector<std::pair<std::string, std::uint64_t>> counters() const { return {}; }
  /// Per sensor channel (loop::ChannelCounters names), for multi-sensor scenarios.
  virtual std::vector<std::vector<std::pair<std::string, std::uint64_t>>> channel_counters() const {
    return {};
  }
};

/// "async-emc", "async-emc-nocomp", "fixed-emc", "ladrc", "pid".
const std::vector<std::string>& ControllerNames();
/// @throws std::invalid_argument "--controller: unknown controller \"x\" (known: ...)".
std::unique_ptr<SimController> MakeController(const std::string& name, const Scenario& s);

}  // namespace aemc::sim
