// PlantSession: decode -> seq/stamp checks -> echo -> controller -> command, state, targets.
#include "aemc/server/session.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <type_traits>

namespace aemc::server {

static_assert(std::is_copy_assignable_v<control::ControllerUnit>,
              "the session rolls the unit back by copy assignment");

namespace {

constexpr std::int64_t kLogIntervalUs = 1000000;  // at most one rejection line per second

std::int64_t PeriodUs(double hz) {
  return hz > 0.0 ? std::max<std::int64_t>(1, std::llround(1e6 / hz)) : 0;
}

std::size_t WindowFor(const control::ControllerConfig& c) {
  return std::max<std::size_t>(64, 2 * c.history_capacity);
}

}  // namespace

PlantSession::PlantSession(const PlantConfig& config, const proto::Topics& topics,
                           std::size_t index, double state_rate_hz, std::int64_t start_us,
                           std::uint64_t first_seq)
    : config_(config),
      index_(index),
      cmd_topic_(topics.cmd(config.id)),
      state_topic_(topics.state(config.id)),
      unit_(config.controller),
      scratch_(unit_),
      window_(WindowFor(config.controller)),
      next_seq_(std::max<std::uint64_t>(1, first_seq)) {
  limits_.max_payload_bytes = config_.max_payload_bytes;
  limits_.ny = 1;
  limits_.nu = 1;
  if (config_.timing.mode == TimingConfig::Mode::kCounter) {
    unwrapper_.emplace(config_.timing.counter_bits, config_.timing.tick_s);
  }
  state_period_us_ = PeriodUs(state_rate_hz);
  next_state_us_ = start_us + state_period_us_;
  if (config_.execution.mode == ExecutionConfig::Mode::kPeriodic) {
    period_us_ = std::max<std::int64_t>(1, std::llround(config_.execution.period_s * 1e6));
    next_command_us_ = start_us + period_us_;
  }
}

void PlantSession::Reject(Counter c, std::int64_t now_us, const std::string& why) {
  counters_.Add(c);
  if (now_us < log_allowed_us_) {
    ++log_suppressed_;
    return;
  }
  log_allowed_us_ = now_us + kLogIntervalUs;
  if (log_suppressed_ > 0) {
    spdlog::warn("plant {}: {}: {} ({} more rejections not logged)", config_.id, Name(c), why,
                 log_suppressed_);
  } else {
    spdlog::warn("plant {}: {}: {}", config_.id, Name(c), why);
  }
  log_suppressed_ = 0;
}

bool PlantSession::TimingReject(Counter c, std::int64_t now_us, const std::string& why) {
  const int limit = config_.controller.resync_after_rejects;
  if (limit > 0 && ++consecutive_timing_rejects_ >= limit) {
    // As many consecutive seq/stamp contradictions as the controller takes to conclude that
    // the plant clock was reset: the plant restarted (seq and clock from scratch). Forget the
    // seqs and the echo statistics; the controller re-initialises on its own.
    spdlog::warn("plant {}: {} consecutive {}: assuming the plant restarted", config_.id, limit,
                 Name(c));
    consecutive_timing_rejects_ = 0;
    counters_.Add(Counter::kResyncs);
    window_.Clear();
    delay_.Reset();
    if (unwrapper_) unwrapper_->Reset();
    return true;
  }
  Reject(c, now_us, why);
  return false;
}

control::FeedResult PlantSession::FeedWithEcho(const control::MeasurementIn& in,
                                               const std::optional<proto::Applied>& applied) {
  if (!applied || !unit_.initialized()) return unit_.Feed(in);
  // The echo has to reach the command history before the step that integrates over it, but a
  // measurement the controller then rejects must leave no trace. When acceptance is certain
  // (in order, interval in range, known channel) confirm and feed; otherwise keep a copy.
  const bool certain =
      in.channel >= 0 && in.channel < static_cast<int>(config_.controller.channel_rows.size()) &&
      in.t_us > unit_.last_stamp_us() &&
      control::CheckInterval(unit_.last_stamp_us(), in.t_us, config_.controller.interval) ==
          control::Status::kOk;
  if (certain) {
    unit_.ConfirmApplied(applied->seq, applied->t_us, in.t_us);
    return unit_.Feed(in);
  }
  scratch_ = unit_;
  unit_.ConfirmApplied(applied->seq, applied->t_us, in.t_us);
  control::FeedResult r = unit_.Feed(in);
  if (r.status == control::Status::kOk) return r;
  unit_ = scratch_;
  return unit_.Feed(in);  // the same verdict, counted, without the echo's trace
}

void PlantSession::OnMeasurement(std::string_view payload, bool retained, std::int64_t recv_us,
                                 std::int64_t now_us, std::vector<Publication>* out) {
  counters_.Add(Counter::kReceived);
  if (retained) {
    Reject(Counter::kRejectedRetained, now_us, "retained measurement (stale by construction)");
    return;
  }
  proto::DecodeResult<proto::Meas> r = proto::decode_meas(payload, limits_);
  if (!r.ok()) {
    Reject(CounterFor(r.error().reason), now_us, proto::to_string(r.error()));
    return;
  }
  const proto::Meas& m = r.value();

  // Sample instant on the plant clock. The unwrapper is advanced on a copy, kept only if the
  // controller accepts the measurement.
  std::int64_t t_us = 0;
  std::optional<control::CounterUnwrapper> unwrapper;
  if (!unwrapper_) {
    if (!m.t_us) {
      Reject(Counter::kRejectedTimingMode, now_us,
             "ticks given, the plant is declared with "
             "timing mode \"stamp\" (t_us)");
      return;
    }
    t_us = *m.t_us;
  } else {
    if (!m.ticks) {
      Reject(Counter::kRejectedTimingMode, now_us,
             "t_us given, the plant is declared with "
             "timing mode \"counter\" (ticks)");
      return;
    }
    unwrapper = unwrapper_;
    std::int64_t ticks = 0;
    if (!unwrapper->Unwrap(*m.ticks, recv_us, &ticks)) {
      Reject(Counter::kRejectedOutOfRange, now_us,
             "ticks = " + std::to_string(*m.ticks) + " does not fit " +
                 std::to_string(config_.timing.counter_bits) + " bits");
      return;
    }
    t_us = unwrapper->ToMicros(ticks);
  }

  bool restarted = false;
  switch (window_.Check(m.seq, t_us)) {
    case SeqWindow::Verdict::kNew:
      break;
    case SeqWindow::Verdict::kDuplicate:
      restarted = TimingReject(Counter::kDuplicates, now_us,
                               "seq " + std::to_string(m.seq) + " seen before");
      if (!restarted) return;
      break;
    case SeqWindow::Verdict::kTooOld:
      restarted = TimingReject(Counter::kTooOld, now_us,
                               "seq " + std::to_string(m.seq) + " older than the seq window");
      if (!restarted) return;
      break;
    case SeqWindow::Verdict::kStampBackwards:
      restarted = TimingReject(Counter::kRejectedStampBackwards, now_us,
                               "seq " + std::to_string(m.seq) + " stamped " + std::to_string(t_us) +
                                   " us, out of order with its seqs");
      if (!restarted) return;
      break;
  }
  if (restarted && unwrapper) {
    // The unwrapper was reset: redo the unwrap from scratch.
    unwrapper = unwrapper_;
    std::int64_t ticks = 0;
    unwrapper->Unwrap(*m.ticks, recv_us, &ticks);
    t_us = unwrapper->ToMicros(ticks);
  }

  control::MeasurementIn in;
  in.t_us = t_us;
  in.channel = static_cast<int>(m.ch);
  in.y = control::VecY::Constant(1, m.y.front());
  const bool was_initialized = unit_.initialized();
  const control::FeedResult fr = FeedWithEcho(in, m.applied);
  if (fr.status != control::Status::kOk) {
    Reject(CounterFor(fr.status), now_us,
           std::string("controller: ") + control::to_string(fr.status) + " (seq " +
               std::to_string(m.seq) + ", t_us " + std::to_string(t_us) + ")");
    return;
  }

  // Accepted: commit.
  consecutive_timing_rejects_ = 0;
  if (unwrapper) unwrapper_ = unwrapper;
  bool reinitialized = !was_initialized;
  if (unit_.counters().resyncs != unit_resyncs_) {
    unit_resyncs_ = unit_.counters().resyncs;
    counters_.Add(Counter::kResyncs);
    window_.Clear();
    delay_.Reset();
    reinitialized = true;
    spdlog::warn("plant {}: controller re-initialised (plant clock reset)", config_.id);
  }
  window_.Insert(m.seq, t_us);
  counters_.Add(Counter::kProcessed);
  if (fr.replayed) counters_.Add(Counter::kLateReplayed);
  if (t_us == unit_.last_stamp_us()) {
    newest_seq_ = m.seq;
    newest_recv_us_ = recv_us;
  }
  if (m.applied && !reinitialized) delay_.OnEcho(m.applied->seq, m.applied->t_us);
  // A (re-)initialised unit starts at rest on this measurement: give it the target again.
  if (reinitialized && target_) ApplyTarget(t_us);
  if (config_.execution.mode == ExecutionConfig::Mode::kOnMeasurement) {
    MakeCommand(now_us, m.seq, t_us, out);
  }
}

std::int64_t PlantSession::PlantNow(std::int64_t now_us) const {
  return unit_.last_stamp_us() + std::max<std::int64_t>(0, now_us - newest_recv_us_);
}

void PlantSession::ApplyTarget(std::int64_t plant_t_us) {
  const proto::Target& t = *target_;
  control::ReferenceLimits lim = config_.controller.reference;
  if (t.limits) {
    if (t.limits->v_max) lim.v_max = *t.limits->v_max;
    if (t.limits->a_max) lim.a_max = *t.limits->a_max;
  }
  const control::TargetMode mode = t.mode == proto::Target::Mode::kVelocity
                                       ? control::TargetMode::kVelocity
                                       : control::TargetMode::kPosition;
  if (unit_.SetReferenceLimits(plant_t_us, lim) && unit_.SetTarget(plant_t_us, t.r, mode)) {
    counters_.Add(Counter::kTargetsApplied);
  }
}

void PlantSession::OnTarget(std::string_view payload, std::int64_t now_us) {
  counters_.Add(Counter::kTargetsReceived);
  proto::DecodeResult<proto::Target> r = proto::decode_target(payload, limits_);
  if (!r.ok()) {
    Reject(Counter::kTargetsRejected, now_us, "target: " + proto::to_string(r.error()));
    return;
  }
  target_ = std::move(r).value();
  spdlog::info("plant {}: target r = {} ({})", config_.id, target_->r,
               proto::to_string(target_->mode));
  if (unit_.initialized()) ApplyTarget(PlantNow(now_us));
}

void PlantSession::MakeCommand(std::int64_t now_us, std::uint64_t in_reply_to,
                               std::int64_t reply_stamp_us, std::vector<Publication>* out) {
  if (!unit_.initialized()) return;
  // Apply time on the plant clock: learned offset + margin. "On arrival" (0) before the first
  // exact echo, predicting to the stamp answered (nothing better is known yet), and for a probe
  // (no exact echo for a window of commands), predicting to the expected arrival.
  std::int64_t apply_at_us = 0;
  std::int64_t t_apply_us = reply_stamp_us;
  if (delay_.learned()) {
    apply_at_us = std::max<std::int64_t>(
        0, delay_.ApplyAt(now_us, config_.command.apply_margin_us));  // a plant time is >= 0
    t_apply_us = apply_at_us != 0 ? apply_at_us : delay_.ExpectedArrival(now_us);
  }
  // K is designed for the hold interval: the period in periodic mode, else the newest T_i (the
  // longest accepted interval after a single measurement, as the unit does). The horizon
  // entries are spaced by the same interval.
  double hold_s = period_us_ > 0 ? config_.execution.period_s : unit_.last_interval_s();
  if (!(hold_s > 0.0)) hold_s = config_.controller.interval.max_interval_s;
  control::CommandRequest req;
  req.t_apply_us = t_apply_us;
  req.hold_s = hold_s;
  req.seq = next_seq_;
  req.valid_us = config_.command.valid_us;
  req.horizon_steps = config_.command.horizon_steps;
  req.horizon_dt_us =
      req.horizon_steps > 0 ? std::max<std::int64_t>(1, std::llround(hold_s * 1e6)) : 0;
  // One call: the unit records u with its validity and horizon in its command history, so the
  // observer follows what the plant buffer does when later commands are lost or this expires.
  const control::CommandOut c = unit_.CommandAt(req);
  if (c.status != control::Status::kOk) return;
  last_seq_ = next_seq_++;

  proto::Cmd cmd;
  cmd.seq = last_seq_;
  cmd.in_reply_to = in_reply_to;
  cmd.t_us = now_us;
  cmd.apply_at_us = apply_at_us;
  cmd.u.assign(c.u.data(), c.u.data() + c.u.size());
  cmd.valid_us = config_.command.valid_us;
  if (req.horizon_steps > 0) {
    proto::Horizon h;
    h.dt_us = req.horizon_dt_us;
    for (Eigen::Index k = 0; k < c.horizon.cols(); ++k) {
      h.u.emplace_back(c.horizon.col(k).data(), c.horizon.col(k).data() + c.horizon.rows());
    }
    cmd.horizon = std::move(h);
  }
  delay_.OnSent(cmd.seq, now_us, reply_stamp_us, apply_at_us);

  Publication p;
  p.kind = Publication::Kind::kCommand;
  p.plant = index_;
  p.message.topic = cmd_topic_;
  p.message.payload = proto::encode(cmd);
  p.message.qos = 0;
  p.message.retained = false;
  p.message.message_expiry_s = static_cast<std::uint32_t>(std::min<std::int64_t>(
      (cmd.valid_us + 999999) / 1000000, std::numeric_limits<std::uint32_t>::max()));
  out->push_back(std::move(p));
}

void PlantSession::Tick(std::int64_t now_us, std::vector<Publication>* out) {
  if (period_us_ > 0 && now_us >= next_command_us_) {
    // Silent plant (no measurement for the longest accepted interval): stop commanding on a
    // stale estimate and let the plant's validity and fallback take over.
    const bool fresh =
        now_us - newest_recv_us_ <= std::llround(config_.controller.interval.max_interval_s * 1e6);
    if (unit_.initialized() && fresh) {
      MakeCommand(now_us, newest_seq_, unit_.last_stamp_us(), out);
    }
    next_command_us_ += period_us_;
    if (next_command_us_ <= now_us) next_command_us_ = now_us + period_us_;  // fell behind
  }
  if (state_period_us_ > 0 && now_us >= next_state_us_) {
    Publication p;
    p.kind = Publication::Kind::kState;
    p.plant = index_;
    p.message.topic = state_topic_;
    p.message.payload = proto::encode(MakeState(now_us));
    out->push_back(std::move(p));
    next_state_us_ += state_period_us_;
    if (next_state_us_ <= now_us) next_state_us_ = now_us + state_period_us_;
  }
}

std::int64_t PlantSession::next_deadline_us() const {
  std::int64_t t = std::numeric_limits<std::int64_t>::max();
  if (period_us_ > 0) t = std::min(t, next_command_us_);
  if (state_period_us_ > 0) t = std::min(t, next_state_us_);
  return t;
}

void PlantSession::OnPublished(Publication::Kind kind, bool ok) {
  if (!ok) {
    counters_.Add(Counter::kPublishFailed);
  } else if (kind == Publication::Kind::kCommand) {
    counters_.Add(Counter::kCommandsSent);
  }
}

proto::State PlantSession::MakeState(std::int64_t now_us) const {
  proto::State s;
  s.t_us = now_us;
  s.plant_t_us = std::max<std::int64_t>(0, unit_.last_stamp_us());
  const control::VecX x = unit_.estimate();
  const int nc = config_.controller.model.nc;
  for (int i = 0; i < x.size(); ++i) (i < nc ? s.x_hat : s.d_hat).push_back(x(i));
  s.T_s = std::max(0.0, unit_.last_interval_s());
  const control::CVecX eo = unit_.eso_eigenvalues();
  const control::CVecX ec = unit_.control_eigenvalues();
  s.eig_obs.assign(eo.data(), eo.data() + eo.size());
  s.eig_ctl.assign(ec.data(), ec.data() + ec.size());
  if (delay_.learned()) s.delay_s = delay_.loop_delay_s();
  counters_.ForEach([&](const char* name, std::uint64_t v) { s.counters[name] = v; });
  unit_.counters().ForEach(
      [&](const char* name, std::uint64_t v) { s.counters[std::string("ctl_") + name] = v; });
  return s;
}

}  // namespace aemc::server
