// ServerLoop: seq and stamp checks -> echo -> controller -> command; targets; restart resync.
#include "aemc/loop/server_loop.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <stdexcept>
#include <string>

namespace aemc::loop {

namespace {

std::size_t WindowFor(const control::ControllerConfig& c) {
  return std::max<std::size_t>(64, 2 * c.history_capacity);
}

}  // namespace

const char* to_string(MeasOutcome o) noexcept {
  switch (o) {
    case MeasOutcome::kAccepted: return "accepted";
    case MeasOutcome::kTimingMode: return "timing_mode";
    case MeasOutcome::kTicksOutOfRange: return "ticks_out_of_range";
    case MeasOutcome::kDuplicateSeq: return "duplicate_seq";
    case MeasOutcome::kTooOldSeq: return "too_old_seq";
    case MeasOutcome::kStampBackwards: return "stamp_backwards";
    case MeasOutcome::kStampAhead: return "stamp_ahead";
    case MeasOutcome::kStampBehind: return "stamp_behind";
    case MeasOutcome::kController: return "controller";
  }
  return "?";
}

ServerLoop::ServerLoop(const LoopConfig& config, std::uint64_t first_seq)
    : config_(config),
      unit_(config.controller),
      window_(WindowFor(config.controller)),
      next_seq_(std::max<std::uint64_t>(1, first_seq)) {
  first_stamps_.fill(INT64_MIN);
  const std::size_t nch = config_.controller.channel_rows.size();
  if (nch > static_cast<std::size_t>(kMaxChannels)) {
    throw std::invalid_argument("sensors: " + std::to_string(nch) + " channels, at most " +
                                std::to_string(kMaxChannels));
  }
  if (!config_.channel_timing.empty()) {
    if (config_.channel_timing.size() != nch) {
      throw std::invalid_argument(
          "channel_timing: " + std::to_string(config_.channel_timing.size()) + " entries for " +
          std::to_string(nch) + " channels");
    }
    if (nch == 1) config_.timing = config_.channel_timing[0];
    for (std::size_t i = 0; i < nch && nch > 1; ++i) {
      if (config_.channel_timing[i].mode == TimingConfig::Mode::kCounter) {
        throw std::invalid_argument(
            "sensors[" + std::to_string(i) +
            "].timing.mode = counter: not supported in a plant with several sensor channels "
            "yet (a counter needs a time base common with the other channels); use t_us");
      }
    }
  }
  channel_mode_.fill(config_.timing.mode);
  if (config_.timing.mode == TimingConfig::Mode::kCounter) {
    unwrapper_.emplace(config_.timing.counter_bits, config_.timing.tick_s);
  }
  if (config_.execution.mode == ExecutionConfig::Mode::kPeriodic) {
    period_us_ = std::max<std::int64_t>(1, std::llround(config_.execution.period_s * 1e6));
  }
}

void ServerLoop::StartSchedule(std::int64_t now_us) { next_command_us_ = now_us + period_us_; }

namespace {
// A restart shows as this many seq/stamp contradictions in a row that form a fresh stream.
constexpr int kRestartRun = 3;
// Samples of the uplink lag needed before a clock step can be told from it.
constexpr std::size_t kUplinkMinSamples = 8;
}  // namespace

void ServerLoop::ResetForRestart() {
  ++counters_.resyncs;
  window_.Clear();
  delay_.Reset();
  if (unwrapper_) unwrapper_->Reset();
  shift_us_ = 0;
  ResetUplink();
  run_ = RestartRun{};
  pending_step_ = PendingStep{};
  first_stamps_.fill(INT64_MIN);
}

bool ServerLoop::RestartEvidence(std::uint64_t seq, std::int64_t t_us, SeqWindow::Verdict v) {
  const int limit = config_.controller.resync_after_rejects;
  if (limit <= 0) return false;
  // Evidence is a contradiction no stale packet can make: a seq seen before with another
  // stamp, below the window or out of stamp order, that is either newer than every seq seen
  // (the clock went back, the seqs went on) or among the first seqs of a plant (the seqs
  // started again). A repeat of a known (seq, stamp) and a stale seq are no evidence, and do
  // not break a run. The run must be a fresh stream: seqs and stamps both increasing.
  if (v == SeqWindow::Verdict::kDuplicate && window_.Holds(seq, t_us)) return false;
  const bool newer = seq > window_.max_seq();
  if (!newer && (seq > kRestartFirstSeqs || first_stamps_[seq] == t_us)) return false;
  if (run_.n > 0 && seq > run_.seq && t_us > run_.t_us) {
    ++run_.n;
  } else {
    run_.n = 1;
  }
  run_.seq = seq;
  run_.t_us = t_us;
  if (run_.n < std::min(limit, kRestartRun)) return false;
  run_ = RestartRun{};
  return true;
}

std::int64_t ServerLoop::ClockStep(std::uint64_t seq, std::int64_t t_us,
                                   std::int64_t recv_us) const {
  if (unwrapper_ || config_.timing.clock_step_us <= 0 || uplink_count_ < kUplinkMinSamples ||
      !unit_.initialized() || seq <= window_.max_seq()) {
    return 0;
  }
  // No sample arrives sooner after its stamp than the fastest uplink, unless the plant clock
  // jumped ahead: the step is how much sooner (the sample re-stamped at the fastest uplink).
  // Backward: a newer seq cannot be stamped before the newest stamp unless the clock went back
  // (a slow uplink only delays arrivals, stamps stay in order); the step is how much later it
  // arrived after its stamp than the fastest uplink (negative).
  const std::int64_t lag = recv_us - t_us;
  const bool ahead = lag < uplink_min_ - config_.timing.clock_step_us;
  const bool behind = lag > uplink_min_ + config_.timing.clock_step_us &&
                      t_us <= unit_.last_stamp_us();
  if (!ahead && !behind) return 0;
  const std::int64_t step = uplink_min_ - lag;
  // Absorbed it must still be the newest sample (a delay that dropped after a gap is not a
  // step of the clock).
  return t_us - step > unit_.last_stamp_us() ? step : 0;
}

void ServerLoop::ResetUplink() {
  uplink_next_ = uplink_count_ = 0;
  uplink_min_ = INT64_MAX;
}

void ServerLoop::AddUplink(std::int64_t lag_us) {
  uplink_[uplink_next_] = lag_us;
  uplink_next_ = (uplink_next_ + 1) % kUplinkWindow;
  uplink_count_ = std::min(uplink_count_ + 1, kUplinkWindow);
  uplink_min_ = *std::min_element(uplink_.begin(),
                                  uplink_.begin() + static_cast<std::ptrdiff_t>(uplink_count_));
}

std::uint64_t ChannelCounters::rejected() const {
  std::uint64_t n = 0;
  for (std::uint64_t v : rejected_loop) n += v;
  for (std::uint64_t v : rejected_controller) n += v;
  return n;
}

MeasResult ServerLoop::OnMeasurement(const Measurement& m, std::int64_t recv_us,
                                     std::int64_t now_us, Command* cmd) {
  const MeasResult r = Process(m, recv_us, now_us, cmd);
  Count(m, r);
  return r;
}

void ServerLoop::Count(const Measurement& m, const MeasResult& r) {
  if (m.channel < 0 || m.channel >= channels()) {
    ++counters_.unknown_channel;
    return;
  }
  ChannelCounters& c = channel_counters_[static_cast<std::size_t>(m.channel)];
  ++c.received;
  if (r.accepted()) {
    ++c.processed;
    if (r.replayed) ++c.late_replayed;
  } else if (r.outcome == MeasOutcome::kController) {
    const auto i = static_cast<std::size_t>(r.status);
    if (i < c.rejected_controller.size()) ++c.rejected_controller[i];
  } else {
    const auto i = static_cast<std::size_t>(r.outcome);
    if (i < c.rejected_loop.size()) ++c.rejected_loop[i];
  }
}

MeasResult ServerLoop::Process(const Measurement& m, std::int64_t recv_us, std::int64_t now_us,
                               Command* cmd) {
  MeasResult r;
  // A channel the plant does not declare: before anything else (its timing is unknown).
  if (m.channel < 0 || m.channel >= channels()) {
    r.outcome = MeasOutcome::kController;
    r.status = control::Status::kUnknownChannel;
    return r;
  }
  // Sample instant on the loop's time axis. The unwrapper is advanced on a copy, kept only if
  // the controller accepts the measurement; so is a clock step.
  if (m.has_ticks !=
      (channel_mode_[static_cast<std::size_t>(m.channel)] == TimingConfig::Mode::kCounter)) {
    r.outcome = MeasOutcome::kTimingMode;
    return r;
  }
  std::optional<control::CounterUnwrapper> unwrapper = unwrapper_;
  const auto stamp = [&] {
    std::int64_t ticks = 0;
    if (!unwrapper->Unwrap(m.ticks, recv_us, &ticks)) return false;
    r.t_us = unwrapper->ToMicros(ticks);
    return true;
  };
  if (!unwrapper) {
    r.t_us = m.t_us - shift_us_;
  } else if (!stamp()) {
    r.outcome = MeasOutcome::kTicksOutOfRange;
    return r;
  }
  std::int64_t shift = shift_us_;
  const std::int64_t step = ClockStep(m.seq, r.t_us, recv_us);
  if (step != 0) {
    // Absorbed only when a second newer sample shows the same step (to within half the
    // threshold; arrival jitter is far below it). The first is held back as evidence.
    const bool confirmed = pending_step_.seq != 0 && m.seq > pending_step_.seq &&
                           std::abs(step - pending_step_.step_us) <=
                               config_.timing.clock_step_us / 2;
    if (!confirmed) {
      pending_step_ = PendingStep{m.seq, step};
      r.outcome = step > 0 ? MeasOutcome::kStampAhead : MeasOutcome::kStampBehind;
      return r;
    }
    shift += step;
    r.t_us -= step;
  }

  MeasOutcome seq_verdict = MeasOutcome::kAccepted;
  const SeqWindow::Verdict v = window_.Check(m.seq, r.t_us);
  switch (v) {
    case SeqWindow::Verdict::kNew: break;
    case SeqWindow::Verdict::kDuplicate: seq_verdict = MeasOutcome::kDuplicateSeq; break;
    case SeqWindow::Verdict::kTooOld: seq_verdict = MeasOutcome::kTooOldSeq; break;
    case SeqWindow::Verdict::kStampBackwards: seq_verdict = MeasOutcome::kStampBackwards; break;
  }
  if (seq_verdict != MeasOutcome::kAccepted) {
    if (!RestartEvidence(m.seq, r.t_us, v)) {
      r.outcome = seq_verdict;
      return r;
    }
    // The plant restarted: seqs, clock and echoes from scratch; the unit initialises from
    // this measurement.
    r.restarted = true;
    ResetForRestart();
    unit_.Restart();
    unit_resyncs_ = unit_.counters().resyncs;
    shift = 0;
    if (unwrapper) {
      unwrapper = unwrapper_;  // it was reset: unwrap again from scratch (it fitted before)
      stamp();
    } else {
      r.t_us = m.t_us;
    }
  }
  r.clock_step_us = shift - shift_us_;

  control::MeasurementIn in;
  in.t_us = r.t_us;
  in.channel = m.channel;
  in.y = m.y;
  const bool was_initialized = unit_.initialized();
  // The echo, on the loop's time axis, passes the plausibility gate first (what the stamps
  // prove); a refused one tells nothing. It reaches the command history before the step that
  // integrates over it, and only if the controller accepts the measurement.
  const control::ControllerUnit::EchoIn echo{m.applied.seq, m.applied.t_us - shift,
                                             m.has_applied};
  if (m.has_applied && !r.restarted) {
    // Across a step just found, the echoed time is on the old clock.
    r.echo = r.clock_step_us != 0 ? control::EchoVerdict::kAcrossClockStep
                                  : delay_.Check(echo.seq, echo.t_us, r.t_us);
  }
  const bool evidence = !r.echo_refused() && (m.has_applied || config_.echo_evidence);
  const control::FeedResult fr = unit_.Feed(in, evidence ? &echo : nullptr);
  if (fr.status != control::Status::kOk) {
    r.outcome = MeasOutcome::kController;
    r.status = fr.status;
    return r;
  }

  // Accepted: commit.
  run_ = RestartRun{};
  pending_step_ = PendingStep{};
  if (unwrapper) unwrapper_ = unwrapper;
  bool reinitialized = !was_initialized;
  if (unit_.counters().resyncs != unit_resyncs_) {
    unit_resyncs_ = unit_.counters().resyncs;
    ResetForRestart();
    reinitialized = true;
    r.restarted = true;
    r.clock_step_us = 0;
  }
  if (r.clock_step_us != 0) {
    // Commands out were timed on the old clock: their echoes are refused, and the offset is
    // re-checked by probes.
    shift_us_ = shift;
    ++counters_.clock_steps;
    delay_.ClockStepped(next_seq_);
    ResetUplink();
  }
  if (!unwrapper_) AddUplink(recv_us - r.t_us);
  window_.Insert(m.seq, r.t_us);
  if (m.seq <= kRestartFirstSeqs) first_stamps_[m.seq] = r.t_us;
  r.replayed = fr.replayed;
  if (r.t_us == unit_.last_stamp_us()) {
    newest_seq_ = m.seq;
    newest_recv_us_ = recv_us;
  }
  if (!reinitialized) {
    if (r.echo_refused()) {
      delay_.Count(r.echo);
    } else if (m.has_applied) {
      delay_.OnEcho(echo.seq, echo.t_us);
    }
    if (m.has_applied || config_.echo_evidence) {
      r.commands_not_applied = delay_.OnSample(m.has_applied, echo.seq, r.t_us,
                                               config_.command.stale_after_us);
    }
  }
  // A (re-)initialised unit starts at rest on this measurement: give it the target again.
  if (reinitialized && target_) ApplyTarget(r.t_us);
  if (period_us_ == 0 && cmd != nullptr) {
    r.command = MakeCommand(now_us, m.seq, r.t_us, cmd);
  }
  return r;
}

void ServerLoop::OnCommandNotSent(std::uint64_t seq) {
  unit_.CommandNotSent(seq);
  delay_.OnNotSent(seq);
  ++counters_.not_sent;
}

std::int64_t ServerLoop::PlantNow(std::int64_t now_us) const {
  return unit_.last_stamp_us() + std::max<std::int64_t>(0, now_us - newest_recv_us_);
}

void ServerLoop::ApplyTarget(std::int64_t plant_t_us) {
  const Target& t = *target_;
  control::ReferenceLimits lim = config_.controller.reference;
  if (t.v_max) lim.v_max = *t.v_max;
  if (t.a_max) lim.a_max = *t.a_max;
  if (!unit_.SetReferenceLimits(plant_t_us, lim)) return;
  bool ok = t.axes == 0 ? unit_.SetTarget(plant_t_us, t.r, t.mode) : true;
  for (int i = 0; i < t.axes; ++i) {
    ok = unit_.SetTarget(plant_t_us, t.r_axes[static_cast<std::size_t>(i)], t.mode, i) && ok;
  }
  if (ok) ++counters_.targets_applied;
}

bool ServerLoop::SetTarget(const Target& t, std::int64_t now_us) {
  target_ = t;
  if (!unit_.initialized()) return false;
  const std::uint64_t before = counters_.targets_applied;
  ApplyTarget(PlantNow(now_us));
  return counters_.targets_applied != before;
}

bool ServerLoop::MakeCommand(std::int64_t now_us, std::uint64_t in_reply_to,
                             std::int64_t reply_stamp_us, Command* cmd) {
  if (!unit_.initialized()) return false;
  // Apply time on the plant clock: learned offset + margin. "On arrival" (0) before the first
  // exact echo, predicting to the stamp answered (nothing better is known yet), and for a probe
  // (no exact echo for a window of commands), predicting to the expected arrival.
  // Loop time; the plant is sent its own clock (+ the absorbed steps), which is >= 0.
  std::int64_t apply_at_us = 0;
  std::int64_t t_apply_us = reply_stamp_us;
  if (delay_.learned() && !config_.command.always_on_arrival) {
    apply_at_us = delay_.ApplyAt(now_us, config_.command.apply_margin_us);
    if (apply_at_us != 0 && apply_at_us + shift_us_ <= 0) apply_at_us = 0;
    t_apply_us = apply_at_us != 0 ? apply_at_us : delay_.ExpectedArrival(now_us);
  }
  // K is designed for the hold interval: the period in periodic mode, else the newest T_i (the
  // longest accepted interval after a single measurement, as the unit does).
  double hold_s = period_us_ > 0 ? config_.execution.period_s : unit_.last_interval_s();
  if (!(hold_s > 0.0)) hold_s = config_.controller.interval.max_interval_s;
  control::CommandRequest req;
  req.t_apply_us = t_apply_us;
  req.hold_s = hold_s;
  req.seq = next_seq_;
  req.valid_us = config_.command.valid_us;
  req.on_arrival = apply_at_us == 0;  // the plant times it from its arrival
  req.horizon_steps = config_.command.horizon_steps;
  req.horizon_dt_us = 0;
  if (req.horizon_steps > 0) {
    req.horizon_dt_us = config_.command.horizon_dt_us > 0
                            ? config_.command.horizon_dt_us
                            : std::max<std::int64_t>(1, std::llround(hold_s * 1e6));
  }
  // One call: the unit records u with its validity and horizon in its command history, so the
  // observer follows what the plant buffer does when later commands are lost or this expires.
  const control::CommandOut c = unit_.CommandAt(req);
  if (c.status != control::Status::kOk) return false;
  last_seq_ = next_seq_++;
  ++counters_.commands;

  cmd->seq = last_seq_;
  cmd->in_reply_to = in_reply_to;
  cmd->t_us = now_us;
  cmd->apply_at_us = apply_at_us != 0 ? apply_at_us + shift_us_ : 0;
  cmd->u = c.u;
  cmd->valid_us = config_.command.valid_us;
  cmd->horizon_dt_us = req.horizon_dt_us;
  cmd->horizon = c.horizon;
  cmd->lead_us = t_apply_us - reply_stamp_us;
  delay_.OnSent(cmd->seq, now_us, reply_stamp_us, apply_at_us);
  return true;
}

bool ServerLoop::Tick(std::int64_t now_us, Command* cmd) {
  if (period_us_ == 0 || now_us < next_command_us_) return false;
  next_command_us_ += period_us_;
  if (next_command_us_ <= now_us) next_command_us_ = now_us + period_us_;  // fell behind
  // Silent plant (no measurement for the longest accepted interval): stop commanding on a
  // stale estimate and let the plant's validity and fallback take over.
  const bool fresh =
      now_us - newest_recv_us_ <= std::llround(config_.controller.interval.max_interval_s * 1e6);
  if (!unit_.initialized() || !fresh) return false;
  return MakeCommand(now_us, newest_seq_, unit_.last_stamp_us(), cmd);
}

LoopCheckpoint ServerLoop::Snapshot() const {
  LoopCheckpoint cp;
  cp.unit = unit_.Snapshot();
  cp.next_seq = next_seq_;
  cp.meas_seq = newest_seq_;
  cp.shift_us = shift_us_;
  cp.delay_known = delay_.learned() && uplink_min_ != INT64_MAX;
  if (cp.delay_known) {
    cp.offset_down_us = delay_.offset_down_us();
    cp.uplink_min_us = uplink_min_;
    cp.loop_delay_us = std::llround(delay_.loop_delay_s() * 1e6);
  }
  return cp;
}

control::RestoreResult ServerLoop::Restore(const LoopCheckpoint& cp, const Measurement& next,
                                           std::int64_t recv_us) {
  using control::RestoreError;
  const auto refuse = [](RestoreError e, std::string field, std::string detail) {
    return control::RestoreResult{e, std::move(field), std::move(detail)};
  };
  if (unwrapper_) {
    return refuse(RestoreError::kOutOfRange, "timing.mode",
                  "counter: a checkpoint does not carry the counter's unwrapping");
  }
  if (next.has_ticks) return refuse(RestoreError::kOutOfRange, "ticks", "a stamp-mode plant");
  constexpr std::int64_t kMaxShiftUs = 3600LL * 1000000 * 24 * 365;
  if (cp.shift_us < -kMaxShiftUs || cp.shift_us > kMaxShiftUs) {
    return refuse(RestoreError::kOutOfRange, "shift_us", std::to_string(cp.shift_us));
  }
  if (cp.next_seq == 0) return refuse(RestoreError::kOutOfRange, "seq", "0; seqs start at 1");
  const std::int64_t now = next.t_us - cp.shift_us;
  std::int64_t offset = 0;
  if (cp.delay_known) {
    // Round trip (both one-way delays), independent of either server's clock.
    constexpr std::int64_t kMaxTripUs = 3600LL * 1000000;
    const std::int64_t trip = cp.offset_down_us + cp.uplink_min_us;
    if (cp.offset_down_us < -kMaxShiftUs || cp.offset_down_us > kMaxShiftUs ||
        cp.uplink_min_us < -kMaxShiftUs || cp.uplink_min_us > kMaxShiftUs || trip < 0 ||
        trip > kMaxTripUs) {
      return refuse(RestoreError::kOutOfRange, "delay.offset_us",
                    std::to_string(cp.offset_down_us) + " with uplink_us " +
                        std::to_string(cp.uplink_min_us) + ": their sum (the round trip) " +
                        "must be in [0, 3600 s]");
    }
    if (cp.loop_delay_us < 0 || cp.loop_delay_us > kMaxTripUs) {
      return refuse(RestoreError::kOutOfRange, "delay.loop_us", std::to_string(cp.loop_delay_us));
    }
    offset = trip - (recv_us - now);
  }
  control::RestoreResult r = unit_.Restore(cp.unit, now);
  if (!r.ok()) return r;
  // Committed: the loop's own state follows the unit's.
  window_.Clear();
  run_ = RestartRun{};
  pending_step_ = PendingStep{};
  first_stamps_.fill(INT64_MIN);
  ResetUplink();
  shift_us_ = cp.shift_us;
  const std::int64_t newest = unit_.last_stamp_us();
  if (cp.meas_seq > 0) window_.Insert(cp.meas_seq, newest);
  newest_seq_ = cp.meas_seq;
  newest_recv_us_ = recv_us - (now - newest);
  next_seq_ = std::max(next_seq_, cp.next_seq);
  if (cp.delay_known) {
    delay_.Seed(offset, cp.loop_delay_us);
  } else {
    delay_.Reset();
  }
  unit_resyncs_ = unit_.counters().resyncs;
  if (target_) {
    const control::ReferenceGenerator& ref = unit_.reference();
    if (ref.target() != target_->r || ref.mode() != target_->mode) ApplyTarget(newest);
  }
  return r;
}

}  // namespace aemc::loop
