// One deterministic closed-loop run in simulated time, with its metrics and trace.
#pragma once

#include <cstdint>
#include <functional>
#include <iosfwd>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "aemc/sim/controllers.h"
#include "aemc/sim/scenario.h"

namespace aemc::sim {

/// One row of the trace, written at each plant sample (mass) or encoder event (rotary).
struct TraceRow {
  double t_s = 0;          ///< simulation time
  std::uint64_t seq = 0;   ///< measurement seq of this sample
  double y_true = 0;       ///< true position/angle
  double rate_true = 0;    ///< true velocity/rate
  double y_meas = 0;       ///< what the sensor reported
  double reference = 0;    ///< reference profile (position, or rate in velocity mode)
  double target = 0;
  double u = 0;            ///< command in force on the plant
  bool fallback = false;
  bool has_estimate = false;
  double est_stamp_s = 0;  ///< plant stamp of the controller's newest estimate (sim time)
  double est_position = 0;
  double est_rate = 0;
  double est_disturbance = 0;
  double est_error = 0;    ///< estimate - truth at the estimate's stamp
  double T_i_s = 0;        ///< controller's newest interval
  double eso_eig_re = 0, eso_eig_im = 0, ctl_eig_re = 0, ctl_eig_im = 0;
};

/// One input (and reference axis, when there are as many) of a "matrices" plant.
struct AxisSummary {
  double tracking_rms = 0;  ///< performance row - its reference, after settling (NaN: no axis)
  double tracking_max = 0;
  double u_min = 0, u_max = 0;      ///< the controller's limits on this input
  double u_max_abs = 0;             ///< largest |u| in force at a sample
  std::uint64_t limit_samples = 0;  ///< samples with the input at a limit (saturated)
};

struct Summary {
  std::string scenario;
  std::string controller;
  std::uint64_t seed = 0;
  double duration_s = 0;
  double tracking_rms = 0;      ///< after settling [m or rad/s]
  double tracking_max = 0;
  double estimation_rms = 0;    ///< position estimate error after settling (NaN if none)
  double estimation_rms_ratio = 0;  ///< rotary: estimation_rms / encoder step
  double settling_time_s = 0;   ///< of the first target step (NaN if never)
  bool stable = true;
  std::uint64_t samples = 0;
  std::uint64_t uplink_dropped = 0, downlink_dropped = 0;
  std::uint64_t uplink_submitted = 0, downlink_submitted = 0;
  std::uint64_t commands_sent = 0, commands_applied = 0, stale = 0, expired = 0, fallbacks = 0,
                horizon_steps_used = 0, late_applied = 0;
  double loop_delay_s = 0;      ///< learned by the controller (async-emc)
  // T_i the controller sees: intervals between consecutive delivered stamps.
  double Ti_mean_s = 0, Ti_std_s = 0, Ti_min_s = 0, Ti_max_s = 0, Ti_p99_s = 0;
  std::vector<std::pair<std::string, std::uint64_t>> controller_counters;
  /// Several sensors (scenario "sensors"): the velocity estimate's error after settling, and
  /// the counters of each sensor channel (name -> value), in the JSON only then.
  bool multi_sensor = false;
  double rate_estimation_rms = 0;
  std::vector<std::vector<std::pair<std::string, std::uint64_t>>> channel_counters;

  /// "matrices" plants: per input/axis, and the commands (u or horizon) and samples whose
  /// input was outside the limits (both must stay 0), in the JSON only then.
  std::vector<AxisSummary> axes;
  std::uint64_t commands_outside_limits = 0;
  std::uint64_t inputs_outside_limits = 0;

  nlohmann::json ToJson() const;
};

struct RunOptions {
  std::uint64_t seed = 1;       ///< mixed into every seeded component
  bool keep_trace = false;
  /// Called about once a second of wall time on long runs with (sim time, duration).
  std::function<void(double, double)> progress;
};

struct RunResult {
  Summary summary;
  std::vector<TraceRow> trace;
};

/// Runs `controller` on scenario `s`. Deterministic: same scenario, seed and controller give a
/// bit-identical result.
RunResult Run(const Scenario& s, const std::string& controller, const RunOptions& opt);

void WriteTraceCsv(std::ostream& os, const std::vector<TraceRow>& trace);

}  // namespace aemc::sim
