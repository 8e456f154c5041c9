// Per-plant counters of the daemon: one per outcome and rejection reason, readable from any
// thread while the plant's worker updates them.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <functional>

#include "aemc/control/checkpoint.h"
#include "aemc/control/delay.h"
#include "aemc/control/types.h"
#include "aemc/proto/reject.h"

namespace aemc::server {

/// Counter ids; Name() gives the stable snake_case names published in the state topic.
enum class Counter : std::uint8_t {
  kReceived,   ///< messages on the plant's meas topic
  kProcessed,  ///< measurements the controller accepted
  // Codec rejections, one per proto::Reject (rejected_<to_string(reason)>).
  kRejectedTooLarge,
  kRejectedMalformedJson,
  kRejectedNotObject,
  kRejectedWrongVersion,
  kRejectedMissingField,
  kRejectedUnknownField,
  kRejectedWrongType,
  kRejectedNonFinite,   ///< also control::Status::kNonFinite
  kRejectedOutOfRange,  ///< also `ticks` that do not fit the configured counter width
  kRejectedWrongSize,   ///< also control::Status::kWrongSize
  kRejectedConflictingFields,
  // Session rejections.
  kRejectedTimingMode,      ///< `ticks` for a stamp-mode plant or `t_us` for a counter one
  kRejectedRetained,        ///< a retained measurement (stale by construction)
  kRejectedStampBackwards,  ///< stamp order contradicts seq order (newer seq, older stamp)
  kRejectedStampAhead,      ///< stamp ahead of its arrival: a plant clock step, unconfirmed
  kRejectedStampBehind,     ///< newer seq stamped back, arriving late: a backward step, unconfirmed
  // Controller rejections (rejected_<to_string(status)>).
  kRejectedUnknownChannel,
  kRejectedStampNotIncreasing,
  kRejectedIntervalTooLong,
  kRejectedDuplicate,  ///< same stamp and channel as one already processed
  kRejectedNoGains,    ///< ESO placement failed and no earlier gains exist
  kTooOld,             ///< older than the replay buffer (or the seq window)
  kDuplicates,         ///< seq seen before
  kLateReplayed,       ///< accepted out of order, history replayed
  kResyncs,            ///< plant restarts detected: seq window reset, or controller
                       ///< re-initialised (one restart can count both)
  kCommandsSent,
  kPublishFailed,  ///< commands and states the transport refused
  kTargetsReceived,
  kTargetsApplied,
  kTargetsRejected,
  // Echoes the plausibility gate refused (the measurement was used, its echo was not).
  kEchoRefusedAfterSample,
  kEchoRefusedBeforeAnswered,
  kEchoRefusedBeforeApplyAt,
  kEchoRefusedAcrossClockStep,
  kCommandsNotApplied,  ///< a scheduled command overdue: the delay re-learned from probes
  kClockSteps,          ///< forward plant clock steps absorbed
  // Session checkpoints (docs/protocol.md "Checkpoint").
  kCheckpointsPublished,  ///< checkpoints handed to the broker connection
  kCheckpointsRestored,   ///< the session was warmed from a checkpoint
  kCheckpointsRejected,   ///< checkpoint payloads the codec refused (logged with the field)
  // Decoded checkpoints the loop refused (checkpoints_refused_<control::to_string(error)>).
  kCheckpointsRefusedWrongSize,
  kCheckpointsRefusedNonFinite,
  kCheckpointsRefusedOutOfRange,
  kCheckpointsRefusedOrder,
  kCheckpointsRefusedStale,
  kCheckpointsRefusedFuture,
  kCount
};

inline constexpr std::size_t kCounterCount = static_cast<std::size_t>(Counter::kCount);

const char* Name(Counter c) noexcept;
/// The counter of a codec rejection.
Counter CounterFor(proto::Reject reason) noexcept;
/// The counter of a controller rejection (kOk and kNotInitialized map to kCount).
Counter CounterFor(control::Status status) noexcept;
/// The counter of an echo the gate refused (kOk and kUnknown map to kCount).
Counter CounterFor(control::EchoVerdict verdict) noexcept;

/// The counter of a refused restore (kOk maps to kCount).
Counter CounterFor(control::RestoreError error) noexcept;

/// Relaxed atomics: exact counts, no ordering with anything else.
class PlantCounters {
 public:
  void Add(Counter c, std::uint64_t n = 1) noexcept {
    v_[static_cast<std::size_t>(c)].fetch_add(n, std::memory_order_relaxed);
  }
  std::uint64_t Get(Counter c) const noexcept {
    return v_[static_cast<std::size_t>(c)].load(std::memory_order_relaxed);
  }
  /// Sum of every rejected_* counter, too_old and duplicates.
  std::uint64_t rejected() const noexcept;
  /// Calls f(name, value) for every counter, in declaration order.
  void ForEach(const std::function<void(const char*, std::uint64_t)>& f) const;

 private:
  std::array<std::atomic<std::uint64_t>, kCounterCount> v_{};
};

}  // namespace aemc::server
