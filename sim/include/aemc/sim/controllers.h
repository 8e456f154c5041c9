// The controllers aemc-sim compares, behind one interface the simulated network talks to.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "aemc/sim/scenario.h"

namespace aemc::sim {

/// A measurement as it reaches the controller (protocol v1 `meas` content).
struct MeasPacket {
  std::uint64_t seq = 0;
  std::int64_t t_us = 0;        ///< plant-clock stamp (mass)
  bool has_ticks = false;       ///< rotary: the raw hardware counter instead of t_us
  std::uint64_t ticks = 0;
  double y = 0.0;
  bool has_applied = false;     ///< echo of the command in force at the sample
  std::uint64_t applied_seq = 0;
  std::int64_t applied_t_us = 0;
};

/// A command as the controller sends it (protocol v1 `cmd` content).
struct CmdPacket {
  std::uint64_t seq = 0;
  std::uint64_t in_reply_to = 0;
  std::int64_t t_us = 0;        ///< server clock
  std::int64_t apply_at_us = 0; ///< plant clock, 0 = on arrival
  double u = 0.0;
  std::int64_t valid_us = 0;
  std::int64_t horizon_dt_us = 0;
  std::vector<double> horizon;   ///< u at apply + (k+1) dt
};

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
  virtual Belief belief() const = 0;
  /// Counters worth reporting (name, value).
  virtual std::vector<std::pair<std::string, std::uint64_t>> counters() const { return {}; }
};

/// "async-emc", "async-emc-nocomp", "fixed-emc", "ladrc", "pid".
const std::vector<std::string>& ControllerNames();
/// @throws std::invalid_argument "--controller: unknown controller \"x\" (known: ...)".
std::unique_ptr<SimController> MakeController(const std::string& name, const Scenario& s);

}  // namespace aemc::sim
