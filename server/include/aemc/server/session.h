// One plant's session: validates its messages, runs its controller unit and produces the
// commands and states to publish. Single-threaded; the clock is passed in, so it is
// deterministic.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "aemc/control/controller_unit.h"
#include "aemc/control/delay.h"
#include "aemc/control/timing.h"
#include "aemc/mqtt/transport.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/topics.h"
#include "aemc/server/config.h"
#include "aemc/server/counters.h"
#include "aemc/server/seq_window.h"

namespace aemc::server {

/// Something to publish.
struct Publication {
  enum class Kind : std::uint8_t { kCommand, kState };
  Kind kind = Kind::kCommand;
  std::size_t plant = 0;  ///< index of the session in its Engine
  mqtt::Message message;
};

/// Times: `recv_us` is when the message reached the server, `now_us` when it is processed and
/// any command is sent, both on the server's steady clock [us]; plant times are the plant's.
///
/// Command seqs: the first command of the session has seq `first_seq`, each further one +1.
/// The daemon passes its wall clock in microseconds since the epoch at session creation
/// (CommandSeqBaseNow()), so a restarted server numbers above its predecessor and the plant's
/// command buffer, which drops seq <= the highest it accepted, takes its commands at once.
class PlantSession {
 public:
  /// `state_rate_hz` 0 = no state topic; `first_seq` >= 1 (0 is taken as 1).
  /// @throws std::invalid_argument from the controller.
  PlantSession(const PlantConfig& config, const proto::Topics& topics, std::size_t index,
               double state_rate_hz, std::int64_t start_us, std::uint64_t first_seq = 1);

  /// A message on {prefix}/plant/{id}/meas. Appends the command (on-measurement mode) to
  /// *out. Never throws. A rejected measurement changes nothing but the counters (and the
  /// count of consecutive timing rejections that detects a plant restart).
  void OnMeasurement(std::string_view payload, bool retained, std::int64_t recv_us,
                     std::int64_t now_us, std::vector<Publication>* out);
  /// A message on {prefix}/plant/{id}/target: applied at the plant time corresponding to
  /// now_us, or at the first measurement if none was accepted yet. Never throws.
  void OnTarget(std::string_view payload, std::int64_t now_us);
  /// Work due at now_us: the periodic command (periodic mode) and the state.
  void Tick(std::int64_t now_us, std::vector<Publication>* out);
  /// When Tick() has work next (INT64_MAX: never).
  std::int64_t next_deadline_us() const;
  /// What the transport did with a publication of this session.
  void OnPublished(Publication::Kind kind, bool ok);

  /// The state message at now_us (what Tick publishes).
  proto::State MakeState(std::int64_t now_us) const;

  const PlantConfig& config() const { return config_; }
  const std::string& id() const { return config_.id; }
  const PlantCounters& counters() const { return counters_; }
  const control::ControllerUnit& unit() const { return unit_; }
  /// Downlink offset and loop delay learned from the echoes.
  const control::DelayEstimator& delay() const { return delay_; }
  /// Seq of the last command produced (0: none yet).
  std::uint64_t last_command_seq() const { return last_seq_; }
  /// Seq the next command will have.
  std::uint64_t next_command_seq() const { return next_seq_; }

 private:
  void Reject(Counter c, std::int64_t now_us, const std::string& why);
  // Session-level timing rejections; true when they add up to a plant restart (and the
  // session was reset, so the measurement goes on to the controller).
  bool TimingReject(Counter c, std::int64_t now_us, const std::string& why);
  // Feed with the echo confirmed first, but only kept if the controller accepts.
  control::FeedResult FeedWithEcho(const control::MeasurementIn& in,
                                   const std::optional<proto::Applied>& applied);
  void ApplyTarget(std::int64_t plant_t_us);
  void MakeCommand(std::int64_t now_us, std::uint64_t in_reply_to, std::int64_t reply_stamp_us,
                   std::vector<Publication>* out);
  std::int64_t PlantNow(std::int64_t now_us) const;

  PlantConfig config_;
  std::size_t index_;
  std::string cmd_topic_, state_topic_;
  proto::Limits limits_;
  control::ControllerUnit unit_;
  control::ControllerUnit scratch_;  // copy for rolling back an echo (no allocation)
  std::optional<control::CounterUnwrapper> unwrapper_;
  SeqWindow window_;
  control::DelayEstimator delay_;
  PlantCounters counters_;

  std::uint64_t next_seq_ = 1;  // seq of the next command
  std::uint64_t last_seq_ = 0;  // seq of the last command, 0 = none yet
  std::uint64_t newest_seq_ = 0;     // seq of the measurement with the newest stamp
  std::int64_t newest_recv_us_ = 0;  // when it was received
  std::uint64_t unit_resyncs_ = 0;   // unit_.counters().resyncs seen so far
  int consecutive_timing_rejects_ = 0;
  std::optional<proto::Target> target_;

  std::int64_t state_period_us_ = 0;  // 0 = off
  std::int64_t next_state_us_ = 0;
  std::int64_t period_us_ = 0;  // periodic execution, 0 = on measurement
  std::int64_t next_command_us_ = 0;

  std::int64_t log_allowed_us_ = 0;  // rate limit for rejection logs
  std::uint64_t log_suppressed_ = 0;
};

}  // namespace aemc::server
