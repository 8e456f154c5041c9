// Protocol v1 messages as the loop core sees them: typed, fixed capacity, no heap, no JSON.
// Hosts convert from and to the wire (server/, the aemc-plant application); the simulator
// passes them as they are.
#pragma once

#include <array>
#include <cstdint>
#include <optional>

#include "aemc/control/history.h"
#include "aemc/control/reference.h"
#include "aemc/control/types.h"

namespace aemc::loop {

/// The command in force at a sample, echoed by the plant: its seq and the plant time it took
/// effect.
struct Applied {
  std::uint64_t seq = 0;
  std::int64_t t_us = 0;
};

/// Measurement, plant -> server. Exactly one of the stamps is meaningful: `t_us` (plant clock)
/// or, when `has_ticks`, the raw hardware counter `ticks`.
struct Measurement {
  std::uint64_t seq = 0;
  std::int64_t t_us = 0;
  bool has_ticks = false;
  std::uint64_t ticks = 0;
  int channel = 0;
  control::VecY y;
  bool has_applied = false;
  Applied applied;
};

/// Command, server -> plant. `horizon` is nu x H (H = 0: none); column k applies from
/// apply_at + (k + 1) horizon_dt_us while no newer command has taken effect.
struct Command {
  std::uint64_t seq = 0;
  std::uint64_t in_reply_to = 0;
  std::int64_t t_us = 0;         ///< send time, server clock
  std::int64_t apply_at_us = 0;  ///< plant clock; 0 = on arrival
  control::VecU u;
  std::int64_t horizon_dt_us = 0;
  control::HorizonMat horizon;
  std::int64_t valid_us = 0;     ///< validity after the apply time (> 0)
  /// Plant time the command was computed to take effect at, less the stamp of the sample it
  /// answers [us]: how far past its sample the prediction reaches (not on the wire).
  std::int64_t lead_us = 0;
};

/// Operator target.
struct Target {
  double r = 0.0;
  /// Several inputs: one target per reference axis (r_axes[0..axes-1]; ControlLaw's axes);
  /// axes = 0: r is axis 0's alone.
  std::array<double, control::kMaxInputs> r_axes{};
  int axes = 0;
  control::TargetMode mode = control::TargetMode::kPosition;
  std::optional<double> v_max;  ///< overrides of the configured reference limits
  std::optional<double> a_max;
};

}  // namespace aemc::loop
