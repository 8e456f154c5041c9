// What a controller unit needs to continue a plant's session elsewhere without a transient
// (a warm hand-over to a restarted or another aemc-server): ControllerUnit::Snapshot() and
// ControllerUnit::Restore(). Plain values; the wire form is proto's checkpoint message.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "aemc/control/history.h"
#include "aemc/control/reference.h"

namespace aemc::control {

/// Newest measurement history entries a checkpoint carries: the newest (the estimate and its
/// pending innovation) and the one before it (the interval of the filtered estimate).
inline constexpr std::size_t kCheckpointHistory = 2;

struct UnitCheckpoint {
  /// The newest entries of the measurement history, oldest first (1..kCheckpointHistory):
  /// stamp, channel, y, the a priori estimate x (controllable states, then the disturbance
  /// states), the dynamic ESO's p, the pending innovation e and its channel, the interval.
  std::vector<HistoryEntry> history;
  /// The interval the newest command gains were designed for (ControllerUnit::last_interval_s).
  double last_T_s = 0.0;
  /// The reference generator's plan, exactly.
  ReferenceGenerator::PlanState reference;
  /// The command history's tail from history.front().t_us on (CommandHistory::Tail): what the
  /// plant's buffer does from there, including the commands the plant may still apply.
  std::vector<CommandEntry> commands;
};

/// Why a restore was refused (the unit is then untouched).
enum class RestoreError : std::uint8_t {
  kOk = 0,
  kWrongSize,   ///< a vector or list size does not match the unit's configuration
  kNonFinite,   ///< NaN or Inf
  kOutOfRange,  ///< a channel, a limit, a seq or a duration outside its range
  kOrder,       ///< history stamps not increasing
  kStale,       ///< older than the longest accepted interval at `now`
  kFuture,      ///< newer than `now` (another plant clock: the plant restarted)
};
inline constexpr int kRestoreErrors = 7;
/// Stable snake_case name ("wrong_size", ...), used for counters.
const char* to_string(RestoreError e) noexcept;

struct RestoreResult {
  RestoreError error = RestoreError::kOk;
  std::string field;   ///< the offending field, e.g. "history[1].x"
  std::string detail;  ///< with its value
  bool ok() const { return error == RestoreError::kOk; }
};

}  // namespace aemc::control
