// Counter names and the mapping from codec and controller rejections.
#include "aemc/server/counters.h"

namespace aemc::server {

const char* Name(Counter c) noexcept {
  switch (c) {
    case Counter::kReceived:
      return "received";
    case Counter::kProcessed:
      return "processed";
    case Counter::kRejectedTooLarge:
      return "rejected_too_large";
    case Counter::kRejectedMalformedJson:
      return "rejected_malformed_json";
    case Counter::kRejectedNotObject:
      return "rejected_not_object";
    case Counter::kRejectedWrongVersion:
      return "rejected_wrong_version";
    case Counter::kRejectedMissingField:
      return "rejected_missing_field";
    case Counter::kRejectedUnknownField:
      return "rejected_unknown_field";
    case Counter::kRejectedWrongType:
      return "rejected_wrong_type";
    case Counter::kRejectedNonFinite:
      return "rejected_non_finite";
    case Counter::kRejectedOutOfRange:
      return "rejected_out_of_range";
    case Counter::kRejectedWrongSize:
      return "rejected_wrong_size";
    case Counter::kRejectedConflictingFields:
      return "rejected_conflicting_fields";
    case Counter::kRejectedTimingMode:
      return "rejected_timing_mode";
    case Counter::kRejectedRetained:
      return "rejected_retained";
    case Counter::kRejectedStampBackwards:
      return "rejected_stamp_backwards";
    case Counter::kRejectedStampAhead:
      return "rejected_stamp_ahead";
    case Counter::kRejectedStampBehind:
      return "rejected_stamp_behind";
    case Counter::kRejectedUnknownChannel:
      return "rejected_unknown_channel";
    case Counter::kRejectedStampNotIncreasing:
      return "rejected_stamp_not_increasing";
    case Counter::kRejectedIntervalTooLong:
      return "rejected_interval_too_long";
    case Counter::kRejectedDuplicate:
      return "rejected_duplicate";
    case Counter::kRejectedNoGains:
      return "rejected_no_gains";
    case Counter::kTooOld:
      return "too_old";
    case Counter::kDuplicates:
      return "duplicates";
    case Counter::kLateReplayed:
      return "late_replayed";
    case Counter::kResyncs:
      return "resyncs";
    case Counter::kCommandsSent:
      return "commands_sent";
    case Counter::kPublishFailed:
      return "publish_failed";
    case Counter::kTargetsReceived:
      return "targets_received";
    case Counter::kTargetsApplied:
      return "targets_applied";
    case Counter::kTargetsRejected:
      return "targets_rejected";
    case Counter::kEchoRefusedAfterSample:
      return "echo_refused_after_sample";
    case Counter::kEchoRefusedBeforeAnswered:
      return "echo_refused_before_answered";
    case Counter::kEchoRefusedBeforeApplyAt:
      return "echo_refused_before_apply_at";
    case Counter::kEchoRefusedAcrossClockStep:
      return "echo_refused_across_clock_step";
    case Counter::kCommandsNotApplied:
      return "commands_not_applied";
    case Counter::kClockSteps:
      return "clock_steps";
    case Counter::kCheckpointsPublished:
      return "checkpoints_published";
    case Counter::kCheckpointsRestored:
      return "checkpoints_restored";
    case Counter::kCheckpointsRejected:
      return "checkpoints_rejected";
    case Counter::kCheckpointsRefusedWrongSize:
      return "checkpoints_refused_wrong_size";
    case Counter::kCheckpointsRefusedNonFinite:
      return "checkpoints_refused_non_finite";
    case Counter::kCheckpointsRefusedOutOfRange:
      return "checkpoints_refused_out_of_range";
    case Counter::kCheckpointsRefusedOrder:
      return "checkpoints_refused_order";
    case Counter::kCheckpointsRefusedStale:
      return "checkpoints_refused_stale";
    case Counter::kCheckpointsRefusedFuture:
      return "checkpoints_refused_future";
    case Counter::kCount:
      break;
  }
  return "unknown";
}

Counter CounterFor(proto::Reject reason) noexcept {
  switch (reason) {
    case proto::Reject::kTooLarge:
      return Counter::kRejectedTooLarge;
    case proto::Reject::kMalformedJson:
      return Counter::kRejectedMalformedJson;
    case proto::Reject::kNotObject:
      return Counter::kRejectedNotObject;
    case proto::Reject::kWrongVersion:
      return Counter::kRejectedWrongVersion;
    case proto::Reject::kMissingField:
      return Counter::kRejectedMissingField;
    case proto::Reject::kUnknownField:
      return Counter::kRejectedUnknownField;
    case proto::Reject::kWrongType:
      return Counter::kRejectedWrongType;
    case proto::Reject::kNonFinite:
      return Counter::kRejectedNonFinite;
    case proto::Reject::kOutOfRange:
      return Counter::kRejectedOutOfRange;
    case proto::Reject::kWrongSize:
      return Counter::kRejectedWrongSize;
    case proto::Reject::kConflictingFields:
      return Counter::kRejectedConflictingFields;
  }
  return Counter::kRejectedMalformedJson;
}

Counter CounterFor(control::Status status) noexcept {
  switch (status) {
    case control::Status::kNonFinite:
      return Counter::kRejectedNonFinite;
    case control::Status::kWrongSize:
      return Counter::kRejectedWrongSize;
    case control::Status::kUnknownChannel:
      return Counter::kRejectedUnknownChannel;
    case control::Status::kStampNotIncreasing:
      return Counter::kRejectedStampNotIncreasing;
    case control::Status::kIntervalTooLong:
      return Counter::kRejectedIntervalTooLong;
    case control::Status::kTooOld:
      return Counter::kTooOld;
    case control::Status::kDuplicate:
      return Counter::kRejectedDuplicate;
    case control::Status::kNoGains:
      return Counter::kRejectedNoGains;
    case control::Status::kOk:
    case control::Status::kNotInitialized:
      break;
  }
  return Counter::kCount;
}

Counter CounterFor(control::EchoVerdict verdict) noexcept {
  switch (verdict) {
    case control::EchoVerdict::kAfterSample:
      return Counter::kEchoRefusedAfterSample;
    case control::EchoVerdict::kBeforeAnswered:
      return Counter::kEchoRefusedBeforeAnswered;
    case control::EchoVerdict::kBeforeApplyAt:
      return Counter::kEchoRefusedBeforeApplyAt;
    case control::EchoVerdict::kAcrossClockStep:
      return Counter::kEchoRefusedAcrossClockStep;
    case control::EchoVerdict::kOk:
    case control::EchoVerdict::kUnknown:
      break;
  }
  return Counter::kCount;
}

Counter CounterFor(control::RestoreError error) noexcept {
  switch (error) {
    case control::RestoreError::kWrongSize:
      return Counter::kCheckpointsRefusedWrongSize;
    case control::RestoreError::kNonFinite:
      return Counter::kCheckpointsRefusedNonFinite;
    case control::RestoreError::kOutOfRange:
      return Counter::kCheckpointsRefusedOutOfRange;
    case control::RestoreError::kOrder:
      return Counter::kCheckpointsRefusedOrder;
    case control::RestoreError::kStale:
      return Counter::kCheckpointsRefusedStale;
    case control::RestoreError::kFuture:
      return Counter::kCheckpointsRefusedFuture;
    case control::RestoreError::kOk:
      break;
  }
  return Counter::kCount;
}

std::uint64_t PlantCounters::rejected() const noexcept {
  std::uint64_t n = 0;
  for (std::size_t i = static_cast<std::size_t>(Counter::kRejectedTooLarge);
       i <= static_cast<std::size_t>(Counter::kDuplicates); ++i) {
    n += v_[i].load(std::memory_order_relaxed);
  }
  return n;
}

void PlantCounters::ForEach(const std::function<void(const char*, std::uint64_t)>& f) const {
  for (std::size_t i = 0; i < kCounterCount; ++i) {
    f(Name(static_cast<Counter>(i)), v_[i].load(std::memory_order_relaxed));
  }
}

}  // namespace aemc::server
