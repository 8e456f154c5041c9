// One plant's session: decode -> the loop core (loop::ServerLoop) -> encode, with the
// daemon's counters, rate-limited logs and the state topic. Single-threaded; the clock is
// passed in, so it is deterministic.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "aemc/control/controller_unit.h"
#include "aemc/control/delay.h"
#include "aemc/loop/server_loop.h"
#include "aemc/mqtt/transport.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/topics.h"
#include "aemc/server/config.h"
#include "aemc/server/counters.h"
#include "aemc/server/metrics.h"

namespace aemc::server {

/// Something to publish.
struct Publication {
  enum class Kind : std::uint8_t { kCommand, kState, kCheckpoint };
  Kind kind = Kind::kCommand;
  std::size_t plant = 0;  ///< index of the session in its Engine
  std::uint64_t seq = 0;  ///< kCommand: the command's seq
  mqtt::Message message;
};

/// The publications of one Engine call, in storage kept across calls: Clear() forgets them but
/// keeps every slot and the capacity of its strings, so once the slots have grown to the
/// largest topic and payload seen, a steady stream of commands allocates nothing.
class Outbox {
 public:
  /// A slot for one more publication, fields at their defaults and strings empty (their
  /// capacity kept). The reference is valid until the next Add() or Clear().
  Publication& Add();
  /// Forgets the publications; allocates and frees nothing.
  void Clear() { size_ = 0; }

  std::size_t size() const { return size_; }
  bool empty() const { return size_ == 0; }
  const Publication& operator[](std::size_t i) const { return slots_[i]; }
  const Publication* begin() const { return slots_.data(); }
  const Publication* end() const { return slots_.data() + size_; }

 private:
  std::vector<Publication> slots_;  // slots_[0, size_) are the publications
  std::size_t size_ = 0;
};

/// What a scrape reads of a session besides its atomics (PlantSession::Gauges()).
struct PlantGauges {
  bool delay_learned = false;
  double loop_delay_s = 0.0;    ///< learned sample-to-actuation delay (delay_learned)
  bool estimate_known = false;  ///< an estimate exists (a sample was accepted)
  double estimate_error = 0.0;  ///< x_hat[0] - reference position at the newest stamp
  FallbackState fallback = FallbackState::kSilent;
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

  /// Session checkpoints (config.checkpoint; rate_hz 0 = off, which is the state without this
  /// call): from now on a checkpoint is published every 1 / rate_hz while the controller is
  /// initialised, retained with expiry_s, and one that arrives before wait_s has passed is
  /// restored at the first measurement (if the session has not started cold by then).
  void EnableCheckpoints(const CheckpointConfig& config, std::int64_t start_us);
  bool checkpoints_enabled() const { return checkpoint_period_us_ > 0; }
  const std::string& checkpoint_topic() const { return checkpoint_topic_; }
  /// A message on {prefix}/plant/{id}/checkpoint. Inside the wait window and before the
  /// first measurement: decoded (a bad payload is counted, checkpoints_rejected, and logged
  /// with its field) and kept for the first measurement, which restores it
  /// (checkpoints_restored, or checkpoints_refused_<reason> and a cold start) and closes the
  /// window. After the window (e.g. its own checkpoints coming back): ignored. Never throws;
  /// nothing else changes.
  void OnCheckpoint(std::string_view payload, std::int64_t now_us);
  /// The checkpoint Tick publishes (nullopt while the controller is not initialised).
  std::optional<proto::Checkpoint> MakeCheckpoint(std::int64_t now_us) const;
  /// Its message: on checkpoint_topic(), QoS 0, retained, with the configured expiry.
  mqtt::Message CheckpointMessage(const proto::Checkpoint& c) const;

  /// A message on {prefix}/plant/{id}/meas. Adds the command (on-measurement mode) to *out.
  /// Never throws. A rejected measurement changes nothing but the counters (and the count of
  /// consecutive timing rejections that detects a plant restart). No heap allocation once
  /// warmed up, for an accepted measurement and for a rejection that is not logged.
  void OnMeasurement(std::string_view payload, bool retained, std::int64_t recv_us,
                     std::int64_t now_us, Outbox* out);
  /// A message on {prefix}/plant/{id}/target: applied at the plant time corresponding to
  /// now_us, or at the first measurement if none was accepted yet. Never throws.
  void OnTarget(std::string_view payload, std::int64_t now_us);
  /// Work due at now_us: the periodic command (periodic mode) and the state (which allocates).
  void Tick(std::int64_t now_us, Outbox* out);
  /// When Tick() has work next (INT64_MAX: never).
  std::int64_t next_deadline_us() const;
  /// What the transport did with a publication of this session.
  void OnPublished(const Publication& p, bool ok);
  /// Starts the loop afresh at now_us, as a new session would (estimator, reference, delay
  /// learner and command history from scratch), its commands numbered from `first_seq`; the
  /// counters and histograms go on. A cluster instance calls it when it acquires the plant.
  void Restart(std::int64_t now_us, std::uint64_t first_seq);
  /// Cluster mode, the plant not held (from the start, and once its shard is released): a
  /// fresh loop (Restart) that commands nothing, and every checkpoint that arrives (the
  /// owner's, at its rate) is kept, the newest replacing the one before, for the moment the
  /// shard is acquired.
  void Park(std::int64_t now_us);
  /// Cluster mode, the plant's shard acquired: Restart(now_us, first_seq), and the checkpoint
  /// kept while parked, or one that arrives within wait_s, is restored at the first
  /// measurement (ControllerUnit::Restore refuses one older than max_interval_s: cold start).
  void Acquire(std::int64_t now_us, std::uint64_t first_seq);

  /// The state message at now_us (what Tick publishes).
  proto::State MakeState(std::int64_t now_us) const;
  /// The reference position the controller tracks at the newest stamp (unit().last_stamp_us());
  /// nullopt until the controller is initialised (its reference starts at the first estimate).
  /// The state's r_ref and the estimate-error gauge.
  std::optional<double> ReferenceAtNewest() const;

  const PlantConfig& config() const { return config_; }
  const std::string& id() const { return config_.id; }
  /// Its index in its Engine (Publication::plant); the engine renumbers after a removal.
  void set_index(std::size_t index) { index_ = index; }
  const PlantCounters& counters() const { return counters_; }
  /// Calls f("ch<i>_<name>", value) for every counter of every sensor channel
  /// (loop::ChannelCounters): received, processed, late_replayed, rejected_<reason>. Safe
  /// from any thread (relaxed atomic mirrors, updated after each measurement).
  void ForEachChannelCounter(const std::function<void(const std::string&, std::uint64_t)>& f) const;
  /// Updated by the session and (control_step) by its worker; read by scrapes.
  PlantHistograms& histograms() { return histograms_; }
  const PlantHistograms& histograms() const { return histograms_; }
  /// The scrape's view at now_us (not thread-safe: the worker's lock is held).
  PlantGauges Gauges(std::int64_t now_us) const;
  /// The loop core this session wraps.
  const loop::ServerLoop& loop() const { return loop_; }
  const control::ControllerUnit& unit() const { return loop_.unit(); }
  /// Downlink offset and loop delay learned from the echoes.
  const control::DelayEstimator& delay() const { return loop_.delay(); }
  /// Seq of the last command produced (0: none yet).
  std::uint64_t last_command_seq() const { return loop_.last_command_seq(); }
  /// Seq the next command will have.
  std::uint64_t next_command_seq() const { return loop_.next_command_seq(); }

 private:
  // Counts a rejection and logs it, rate-limited; `why()` builds the reason (a string) only
  // for a line that is logged, so an unlogged rejection allocates nothing.
  template <typename Why>
  void Reject(Counter c, std::int64_t now_us, const Why& why);
  void RejectLoop(const loop::MeasResult& r, std::int64_t now_us);
  // Loop counters that the session mirrors (resyncs, targets applied).
  void SyncCounters();
  void Publish(const loop::Command& c, Outbox* out);

  PlantConfig config_;
  std::size_t index_;
  std::string cmd_topic_, state_topic_;
  proto::Limits limits_;
  loop::ServerLoop loop_;
  PlantCounters counters_;
  // Mirrors of loop_.channel_counters(), readable from the counters topic's thread.
  static constexpr std::size_t kChannelCounterNames = 18;
  std::array<std::atomic<std::uint64_t>, loop::kMaxChannels * kChannelCounterNames>
      channel_mirror_{};
  void MirrorChannel(int ch);
  PlantHistograms histograms_;
  // The newest accepted sample echoed no command in force (the plant is on its safe command).
  bool echoed_none_ = false;
  loop::LoopCounters mirrored_;  // loop counters already added to counters_
  // Reused per message, so the hot path keeps their storage.
  proto::Meas wire_meas_;
  loop::Measurement meas_;
  loop::Command cmd_;
  proto::Cmd wire_cmd_;
  // wire_cmd_'s horizon storage while a command has none, so toggling keeps its vectors.
  proto::Horizon spare_horizon_;

  std::int64_t state_period_us_ = 0;  // 0 = off
  std::int64_t next_state_us_ = 0;

  // Checkpoints: publishing period (0 = off), next publication, end of the window in which
  // one is accepted, the MQTT expiry, and the one waiting for the first measurement.
  std::string checkpoint_topic_;
  std::int64_t checkpoint_period_us_ = 0;
  std::int64_t next_checkpoint_us_ = 0;
  std::int64_t checkpoint_accept_until_us_ = 0;
  std::uint32_t checkpoint_expiry_s_ = 0;
  std::optional<loop::LoopCheckpoint> pending_checkpoint_;
  std::int64_t checkpoint_wait_us_ = 0;
  bool parked_ = false;  // cluster mode, not held: every checkpoint is kept
  void RestorePending(std::int64_t recv_us, std::int64_t now_us);

  std::int64_t log_allowed_us_ = 0;  // rate limit for rejection logs
  std::uint64_t log_suppressed_ = 0;
};

}  // namespace aemc::server
