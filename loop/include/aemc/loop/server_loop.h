// The server side of one plant's loop, clock-free and JSON-free: typed measurement (with its
// echo) in, command or a reject reason out. Seq window, echo confirmation (kept only when the
// measurement is accepted), delay learning, plant-restart resync, horizon and expiry. The daemon
// wraps it with decode/encode and MQTT (server/ PlantSession); the simulator with simulated
// links; so every simulated figure is a figure of the daemon's code.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <vector>

#include "aemc/control/controller_unit.h"
#include "aemc/control/delay.h"
#include "aemc/control/timing.h"
#include "aemc/loop/messages.h"
#include "aemc/loop/seq_window.h"

namespace aemc::loop {

/// How a plant stamps its measurements.
struct TimingConfig {
  enum class Mode : std::uint8_t {
    kStamp,    ///< `t_us` on the plant clock
    kCounter,  ///< raw `ticks` of a free-running counter, unwrapped by the server
  };
  Mode mode = Mode::kStamp;
  int counter_bits = 16;  ///< [1, 32] (ticks are at most 32 bits on the wire)
  double tick_s = 1e-4;   ///< counter tick [s], (0, 1]
  /// Stamp mode: a step of the plant clock larger than this [us] is detected and absorbed, so
  /// the loop's time axis stays continuous: forward, a sample arriving sooner after its stamp
  /// than the fastest uplink of the last 64; backward, a newer seq stamped before the newest
  /// stamp and arriving that much later after its stamp. 0 = off. [0, 3600e6]
  std::int64_t clock_step_us = 250000;
};

/// When commands are computed.
struct ExecutionConfig {
  enum class Mode : std::uint8_t {
    kOnMeasurement,  ///< one command per accepted measurement
    kPeriodic,       ///< one command every period_s from the newest estimate (the paper's T_con)
  };
  Mode mode = Mode::kOnMeasurement;
  double period_s = 0.04;  ///< (0, 10], periodic mode only
};

struct CommandConfig {
  std::int64_t valid_us = 1000000;  ///< validity after apply_at_us [us], [1, 3600e6]
  /// Plant-side buffering added to the learned downlink offset [us], [0, 60e6].
  std::int64_t apply_margin_us = 0;
  int horizon_steps = 0;  ///< planned commands after u; 0 = no horizon; [0, control::kMaxHorizon]
  /// Spacing of the horizon entries [us]; 0 = the interval K is designed for (the hold).
  std::int64_t horizon_dt_us = 0;
  /// Never use the learned downlink offset: every command "on arrival", predicted to the
  /// stamp it answers (the async-emc-nocomp ablation; not for deployments).
  bool always_on_arrival = false;
  /// A scheduled command still not in force this long after its apply time [us] (the echo
  /// names an older command, or none) proves the learned offset wrong: it is dropped and
  /// re-learned from on-arrival probes at once. 0 = never. [0, 3600e6]
  std::int64_t stale_after_us = 400000;
};

/// Sensor channels a loop counts separately (protocol v1: `ch` in [0, 15]).
inline constexpr int kMaxChannels = 16;

struct LoopConfig {
  /// safe_command, end_of_horizon and end_ramp_us must equal the plant's
  /// command_buffer.safe_u, end_of_horizon and ramp_us.
  control::ControllerConfig controller;
  TimingConfig timing;
  /// Timing of each sensor channel (one per controller.channel_rows); empty: every channel
  /// uses `timing`. With one channel it replaces `timing`. Several channels must all stamp
  /// `t_us` for now: a counter channel needs a time base common with the others.
  std::vector<TimingConfig> channel_timing;
  ExecutionConfig execution;
  CommandConfig command;
  /// The plant echoes as protocol v1 says: `applied` names the command in force at the sample,
  /// and a measurement without it means none was (the safe command). false for a host whose
  /// plant sends no echo at all (absence then tells nothing).
  bool echo_evidence = true;
};

/// What became of a measurement. Every reject leaves the loop's state untouched, except the
/// run of seq/stamp contradictions that detects a plant restart and the restart it proves
/// (docs/protocol.md).
enum class MeasOutcome : std::uint8_t {
  kAccepted,
  kTimingMode,      ///< `ticks` for a stamp-mode plant or `t_us` for a counter one
  kTicksOutOfRange, ///< `ticks` does not fit the configured counter width
  kDuplicateSeq,    ///< seq seen before
  kTooOldSeq,       ///< below every seq of a full seq window
  kStampBackwards,  ///< stamp order contradicts seq order
  /// The stamp jumped ahead of the arrival by more than timing.clock_step_us: a plant clock
  /// step, absorbed when the next sample confirms it (a single bad stamp changes nothing).
  kStampAhead,
  /// A newer seq stamped before the newest stamp, arriving later after its stamp than the
  /// fastest uplink by more than timing.clock_step_us: a backward plant clock step, absorbed
  /// when the next sample confirms it.
  kStampBehind,
  kController,      ///< the controller refused it: MeasResult::status says why
};
const char* to_string(MeasOutcome o) noexcept;

struct MeasResult {
  MeasOutcome outcome = MeasOutcome::kAccepted;
  control::Status status = control::Status::kOk;  ///< kController: the controller's reason
  /// Sample instant on the loop's time axis: the plant clock (after unwrapping) less the clock
  /// steps absorbed so far.
  std::int64_t t_us = 0;
  bool replayed = false;      ///< accepted out of order, history replayed
  bool restarted = false;     ///< the loop concluded the plant restarted and re-initialised
  bool command = false;       ///< a command was written (on-measurement mode)
  /// The plausibility gate's verdict on the echo; a refused echo was not used at all.
  control::EchoVerdict echo = control::EchoVerdict::kOk;
  std::int64_t clock_step_us = 0;     ///< a forward plant clock step absorbed at this sample
  bool commands_not_applied = false;  ///< this sample proved a scheduled command overdue
  bool echo_refused() const {
    return echo != control::EchoVerdict::kOk && echo != control::EchoVerdict::kUnknown;
  }
  bool accepted() const { return outcome == MeasOutcome::kAccepted; }
};

/// What became of the measurements of one sensor channel: every one received is processed or
/// rejected for exactly one reason (a late one is processed and also counted late).
struct ChannelCounters {
  std::uint64_t received = 0;
  std::uint64_t processed = 0;
  std::uint64_t late_replayed = 0;  ///< processed out of stamp order (history replayed)
  /// Rejections by the loop (index: MeasOutcome; kAccepted and kController stay 0) and by the
  /// controller (index: control::Status; kOk stays 0).
  std::array<std::uint64_t, 9> rejected_loop{};
  std::array<std::uint64_t, 10> rejected_controller{};
  std::uint64_t rejected() const;
  /// Calls f(name, value) for every counter: received, processed, late_replayed,
  /// rejected_<to_string(MeasOutcome)>, rejected_<control::to_string(Status)>.
  template <typename F>
  void ForEach(F&& f) const;
};

/// Loop-level counts (the controller's own are in unit().counters()).
struct LoopCounters {
  std::uint64_t resyncs = 0;           ///< plant restarts detected
  std::uint64_t clock_steps = 0;       ///< forward plant clock steps absorbed
  std::uint64_t commands = 0;          ///< commands produced
  std::uint64_t not_sent = 0;          ///< of which the host could not send (OnCommandNotSent)
  std::uint64_t targets_applied = 0;
  /// Measurements with a `ch` the plant does not declare (no channel to count them under).
  std::uint64_t unknown_channel = 0;
};

/// What a loop needs to continue a plant's session on another (or a restarted) server
/// without a transient: ServerLoop::Snapshot() and ServerLoop::Restore().
struct LoopCheckpoint {
  control::UnitCheckpoint unit;
  std::uint64_t next_seq = 1;  ///< seq of the next command: the successor numbers above it
  std::uint64_t meas_seq = 0;  ///< seq of the newest measurement (0: none)
  std::int64_t shift_us = 0;   ///< plant clock - loop time (clock steps absorbed)
  /// The learned downlink offset on the sender's clock and the least uplink lag on the same
  /// clock: their sum (the two one-way delays) does not depend on the clock, so the successor
  /// gets its own offset from it and its first sample's lag. Without delay_known, nothing.
  bool delay_known = false;
  std::int64_t offset_down_us = 0;
  std::int64_t uplink_min_us = 0;
  std::int64_t loop_delay_us = 0;  ///< sample to actuation, plant clock (0: not learned)
};

class ServerLoop {
 public:
  /// Command seqs start at `first_seq` (>= 1; 0 is taken as 1).
  /// @throws std::invalid_argument from the controller.
  explicit ServerLoop(const LoopConfig& config, std::uint64_t first_seq = 1);

  /// A measurement received at server time `recv_us` and processed at `now_us` (server steady
  /// clock). In on-measurement mode an accepted measurement writes its command to *cmd
  /// (result.command). Never throws, never allocates.
  MeasResult OnMeasurement(const Measurement& m, std::int64_t recv_us, std::int64_t now_us,
                           Command* cmd);
  /// Periodic mode: writes the command due at now_us, if one is (true). A plant silent for
  /// longer than the longest accepted interval gets none (its validity and fallback take over).
  bool Tick(std::int64_t now_us, Command* cmd);
  /// Command `seq` (written by OnMeasurement or Tick) could not be sent: the loop's model of
  /// the plant buffer and the delay learner forget it.
  void OnCommandNotSent(std::uint64_t seq);
  /// When Tick() has a command due next (INT64_MAX: never, on-measurement mode).
  std::int64_t next_command_us() const { return period_us_ > 0 ? next_command_us_ : INT64_MAX; }
  /// Starts the periodic schedule at now_us (the first command one period later).
  void StartSchedule(std::int64_t now_us);

  /// An operator target at server time now_us: applied at the corresponding plant time, or at
  /// the first measurement. False (target kept for later) if it cannot be applied yet.
  bool SetTarget(const Target& t, std::int64_t now_us);

  /// The session's state as a checkpoint (allocates; not for the per-measurement path).
  LoopCheckpoint Snapshot() const;
  /// Continues from `cp` at the measurement `next` received at recv_us, which the caller
  /// feeds to OnMeasurement() right after: the unit restores at next's stamp
  /// (control::ControllerUnit::Restore checks sizes, finiteness and age), command seqs go on
  /// above cp's, the clock steps absorbed and the newest measurement seq carry over, and the
  /// delay learner is seeded (DelayEstimator::Seed) with cp's offset converted to this
  /// server's clock through next's uplink lag. A target given before is applied if the
  /// restored reference has another one. Stamp-mode plants only (a counter's unwrapping is
  /// not carried: kOutOfRange). A refused checkpoint leaves the loop untouched.
  control::RestoreResult Restore(const LoopCheckpoint& cp, const Measurement& next,
                                 std::int64_t recv_us);

  /// Loop time corresponding to server time now_us (newest stamp + time since it arrived).
  std::int64_t PlantNow(std::int64_t now_us) const;
  /// Plant clock - loop time: the sum of the clock steps absorbed since the last restart.
  std::int64_t clock_shift_us() const { return shift_us_; }

  const LoopConfig& config() const { return config_; }
  const control::ControllerUnit& unit() const { return unit_; }
  const control::DelayEstimator& delay() const { return delay_; }
  const LoopCounters& counters() const { return counters_; }
  /// Counters of sensor channel ch (0 <= ch < channels()).
  const ChannelCounters& channel_counters(int ch) const {
    return channel_counters_[static_cast<std::size_t>(ch)];
  }
  int channels() const { return static_cast<int>(config_.controller.channel_rows.size()); }
  std::uint64_t last_command_seq() const { return last_seq_; }
  std::uint64_t next_command_seq() const { return next_seq_; }
  /// Seq and arrival of the measurement with the newest stamp.
  std::uint64_t newest_seq() const { return newest_seq_; }
  std::int64_t newest_recv_us() const { return newest_recv_us_; }
  /// Least (arrival - stamp) of the last 64 accepted samples [us] (server clock minus loop
  /// time: the one-way delay plus the clocks' offset); INT64_MAX before any, and always in
  /// counter mode.
  std::int64_t uplink_min_us() const { return uplink_min_; }

 private:
  MeasResult Process(const Measurement& m, std::int64_t recv_us, std::int64_t now_us, Command* cmd);
  void Count(const Measurement& m, const MeasResult& r);
  bool MakeCommand(std::int64_t now_us, std::uint64_t in_reply_to, std::int64_t reply_stamp_us,
                   Command* cmd);
  void ApplyTarget(std::int64_t plant_t_us);
  // A seq/stamp contradiction; true when the run of them proves a plant restart.
  bool RestartEvidence(std::uint64_t seq, std::int64_t t_us, SeqWindow::Verdict v);
  void ResetForRestart();
  // A forward plant clock step shown by sample (t_us, recv_us): its size, else 0.
  std::int64_t ClockStep(std::uint64_t seq, std::int64_t t_us, std::int64_t recv_us) const;
  void AddUplink(std::int64_t lag_us);
  void ResetUplink();

  LoopConfig config_;
  control::ControllerUnit unit_;
  std::optional<control::CounterUnwrapper> unwrapper_;
  SeqWindow window_;
  control::DelayEstimator delay_;
  LoopCounters counters_;
  std::array<ChannelCounters, kMaxChannels> channel_counters_{};
  std::array<TimingConfig::Mode, kMaxChannels> channel_mode_{};
  std::optional<Target> target_;

  std::uint64_t next_seq_ = 1;
  std::uint64_t last_seq_ = 0;
  std::uint64_t newest_seq_ = 0;
  std::int64_t newest_recv_us_ = 0;
  std::uint64_t unit_resyncs_ = 0;
  struct RestartRun {
    int n = 0;
    std::uint64_t seq = 0;
    std::int64_t t_us = 0;
  } run_;
  struct PendingStep {
    std::uint64_t seq = 0;
    std::int64_t step_us = 0;
  } pending_step_;
  // A restarted plant counts seqs from 1: a contradiction with a seq this small can be one
  // (the first few may be lost); a larger seq below the newest is a stale packet.
  static constexpr std::uint64_t kRestartFirstSeqs = 16;
  // Stamps of this session's first seqs (INT64_MIN: not seen), so that a late repeat of one
  // after the window moved on is known for what it is.
  std::array<std::int64_t, kRestartFirstSeqs + 1> first_stamps_;
  std::int64_t shift_us_ = 0;
  static constexpr std::size_t kUplinkWindow = 64;
  std::array<std::int64_t, kUplinkWindow> uplink_{};  // recv - stamp of recent samples
  std::size_t uplink_next_ = 0, uplink_count_ = 0;
  std::int64_t uplink_min_ = INT64_MAX;
  std::int64_t period_us_ = 0;
  std::int64_t next_command_us_ = 0;
};

template <typename F>
void ChannelCounters::ForEach(F&& f) const {
  f("received", received);
  f("processed", processed);
  f("late_replayed", late_replayed);
  static constexpr const char* kLoop[9] = {nullptr,
                                           "rejected_timing_mode",
                                           "rejected_ticks_out_of_range",
                                           "rejected_duplicate_seq",
                                           "rejected_too_old_seq",
                                           "rejected_stamp_backwards",
                                           "rejected_stamp_ahead",
                                           "rejected_stamp_behind",
                                           nullptr};
  static constexpr const char* kCtl[10] = {nullptr,
                                           "rejected_non_finite",
                                           "rejected_wrong_size",
                                           nullptr,  // unknown channel: LoopCounters
                                           "rejected_stamp_not_increasing",
                                           "rejected_interval_too_long",
                                           "rejected_too_old",
                                           "rejected_duplicate",
                                           "rejected_not_initialized",
                                           "rejected_no_gains"};
  for (std::size_t i = 0; i < rejected_loop.size(); ++i) {
    if (kLoop[i] != nullptr) f(kLoop[i], rejected_loop[i]);
  }
  for (std::size_t i = 0; i < rejected_controller.size(); ++i) {
    if (kCtl[i] != nullptr) f(kCtl[i], rejected_controller[i]);
  }
}

}  // namespace aemc::loop
