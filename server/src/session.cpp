// PlantSession: decode -> loop core -> encode; counters, rejection logs, targets, the state.
#include "aemc/server/session.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include "aemc/proto/loop_messages.h"

namespace aemc::server {

namespace {

constexpr std::int64_t kLogIntervalUs = 1000000;  // at most one rejection line per second

std::int64_t PeriodUs(double hz) {
  return hz > 0.0 ? std::max<std::int64_t>(1, std::llround(1e6 / hz)) : 0;
}

loop::LoopConfig LoopConfigOf(const PlantConfig& p) {
  loop::LoopConfig c;
  c.controller = p.controller;
  c.timing = p.timing;
  c.channel_timing = p.channel_timing;
  c.execution = p.execution;
  c.command = p.command;
  return c;
}

}  // namespace

PlantSession::PlantSession(const PlantConfig& config, const proto::Topics& topics,
                           std::size_t index, double state_rate_hz, std::int64_t start_us,
                           std::uint64_t first_seq)
    : config_(config),
      index_(index),
      cmd_topic_(topics.cmd(config.id)),
      state_topic_(topics.state(config.id)),
      loop_(LoopConfigOf(config), first_seq) {
  checkpoint_topic_ = topics.checkpoint(config.id);
  limits_.max_payload_bytes = config_.max_payload_bytes;
  // y of 1 row, or of each channel's rows (a multi-row sensor): the decoder takes the sizes
  // of the plant's channels, the controller checks each against its channel (counted per
  // channel, docs/config.md "Sensor channels").
  limits_.ny = 1;
  for (const int rows : config_.controller.channel_sizes) {
    limits_.ny = std::max(limits_.ny, static_cast<std::size_t>(rows));
  }
  limits_.ny_min = 1;
  limits_.nu = 1;
  state_period_us_ = PeriodUs(state_rate_hz);
  next_state_us_ = start_us + state_period_us_;
  loop_.StartSchedule(start_us);
  const auto nu = static_cast<std::size_t>(config_.controller.model.nu);
  wire_cmd_.u.reserve(nu);
}

Publication& Outbox::Add() {
  if (size_ == slots_.size()) slots_.emplace_back();
  Publication& p = slots_[size_++];
  p.kind = Publication::Kind::kCommand;
  p.plant = 0;
  p.message.topic.clear();
  p.message.payload.clear();
  p.message.qos = 0;
  p.message.retained = false;
  p.message.message_expiry_s = 0;
  return p;
}

template <typename Why>
void PlantSession::Reject(Counter c, std::int64_t now_us, const Why& why) {
  counters_.Add(c);
  if (now_us < log_allowed_us_ || !spdlog::should_log(spdlog::level::warn)) {
    ++log_suppressed_;
    return;
  }
  log_allowed_us_ = now_us + kLogIntervalUs;
  if (log_suppressed_ > 0) {
    spdlog::warn("plant {}: {}: {} ({} more rejections not logged)", config_.id, Name(c), why(),
                 log_suppressed_);
  } else {
    spdlog::warn("plant {}: {}: {}", config_.id, Name(c), why());
  }
  log_suppressed_ = 0;
}

void PlantSession::RejectLoop(const loop::MeasResult& r, std::int64_t now_us) {
  const auto seq = [this] { return std::to_string(meas_.seq); };
  switch (r.outcome) {
    case loop::MeasOutcome::kAccepted:
      return;
    case loop::MeasOutcome::kTimingMode:
      Reject(Counter::kRejectedTimingMode, now_us, [this] {
        const std::string ch = "channel " + std::to_string(meas_.channel);
        const auto i = static_cast<std::size_t>(meas_.channel);
        const TimingConfig& t =
            i < config_.channel_timing.size() ? config_.channel_timing[i] : config_.timing;
        return t.mode == TimingConfig::Mode::kStamp
                   ? "ticks given, " + ch + " is declared with timing mode \"stamp\" (t_us)"
                   : "t_us given, " + ch + " is declared with timing mode \"counter\" (ticks)";
      });
      return;
    case loop::MeasOutcome::kTicksOutOfRange:
      Reject(Counter::kRejectedOutOfRange, now_us, [this] {
        return "ticks = " + std::to_string(meas_.ticks) + " does not fit " +
               std::to_string(config_.timing.counter_bits) + " bits";
      });
      return;
    case loop::MeasOutcome::kDuplicateSeq:
      Reject(Counter::kDuplicates, now_us, [&] { return "seq " + seq() + " seen before"; });
      return;
    case loop::MeasOutcome::kTooOldSeq:
      Reject(Counter::kTooOld, now_us,
             [&] { return "seq " + seq() + " older than the seq window"; });
      return;
    case loop::MeasOutcome::kStampBackwards:
      Reject(Counter::kRejectedStampBackwards, now_us, [&] {
        return "seq " + seq() + " stamped " + std::to_string(r.t_us) +
               " us, out of order with its seqs";
      });
      return;
    case loop::MeasOutcome::kStampAhead:
      Reject(Counter::kRejectedStampAhead, now_us, [&] {
        return "seq " + seq() + " stamped " + std::to_string(meas_.t_us) +
               " us, ahead of its arrival by more than timing.clock_step_s: a plant clock "
               "step if the next sample confirms it";
      });
      return;
    case loop::MeasOutcome::kStampBehind:
      Reject(Counter::kRejectedStampBehind, now_us, [&] {
        return "seq " + seq() + " stamped " + std::to_string(meas_.t_us) +
               " us, before the newest stamp and late after it by more than "
               "timing.clock_step_us: a backward plant clock step if the next sample confirms it";
      });
      return;
    case loop::MeasOutcome::kController:
      Reject(CounterFor(r.status), now_us, [&] {
        std::string what = std::string("controller: ") + control::to_string(r.status);
        if (r.status == control::Status::kWrongSize && meas_.channel >= 0 &&
            meas_.channel < loop_.channels()) {
          // The field and the channel: y's size against the rows the channel's sensor measures.
          what += ": channel " + std::to_string(meas_.channel) + " y has " +
                  std::to_string(meas_.y.size()) + " value(s), its sensor measures " +
                  std::to_string(loop_.unit().ChannelSize(meas_.channel)) + " row(s)";
        }
        return what + " (seq " + seq() + ", t_us " + std::to_string(r.t_us) + ")";
      });
      return;
  }
}

void PlantSession::MirrorChannel(int ch) {
  if (ch < 0 || ch >= loop_.channels()) return;
  std::size_t k = static_cast<std::size_t>(ch) * kChannelCounterNames;
  loop_.channel_counters(ch).ForEach([&](const char*, std::uint64_t v) {
    if (k < channel_mirror_.size()) channel_mirror_[k++].store(v, std::memory_order_relaxed);
  });
}

void PlantSession::ForEachChannelCounter(
    const std::function<void(const std::string&, std::uint64_t)>& f) const {
  // Names from a zero ChannelCounters (the same order as MirrorChannel stores them).
  static const std::vector<std::string> names = [] {
    std::vector<std::string> n;
    loop::ChannelCounters{}.ForEach([&](const char* name, std::uint64_t) { n.emplace_back(name); });
    return n;
  }();
  for (int ch = 0; ch < loop_.channels(); ++ch) {
    const std::string prefix = "ch" + std::to_string(ch) + "_";
    for (std::size_t i = 0; i < names.size() && i < kChannelCounterNames; ++i) {
      const std::size_t k = static_cast<std::size_t>(ch) * kChannelCounterNames + i;
      f(prefix + names[i], channel_mirror_[k].load(std::memory_order_relaxed));
    }
  }
}

void PlantSession::SyncCounters() {
  const loop::LoopCounters& c = loop_.counters();
  if (c.resyncs != mirrored_.resyncs) {
    counters_.Add(Counter::kResyncs, c.resyncs - mirrored_.resyncs);
    spdlog::warn("plant {}: plant restart detected (seqs or plant clock from scratch): "
                 "controller re-initialised",
                 config_.id);
  }
  if (c.targets_applied != mirrored_.targets_applied) {
    counters_.Add(Counter::kTargetsApplied, c.targets_applied - mirrored_.targets_applied);
  }
  mirrored_ = c;
}

void PlantSession::EnableCheckpoints(const CheckpointConfig& config, std::int64_t start_us) {
  checkpoint_period_us_ = PeriodUs(config.rate_hz);
  next_checkpoint_us_ = start_us + checkpoint_period_us_;
  checkpoint_wait_us_ = std::llround(config.wait_s * 1e6);
  checkpoint_accept_until_us_ = start_us + checkpoint_wait_us_;
  checkpoint_expiry_s_ = static_cast<std::uint32_t>(std::max(1.0, std::ceil(config.expiry_s)));
}

namespace {
// A checkpoint carries up to kCheckpointMaxCommands commands, each with a horizon: far more
// than a measurement's max_payload_bytes.
constexpr std::size_t kCheckpointMaxPayloadBytes = 1 << 20;
}  // namespace

void PlantSession::OnCheckpoint(std::string_view payload, std::int64_t now_us) {
  // After the window or the first measurement (which closes it): a later checkpoint, e.g.
  // this session's own coming back, is no state to start from.
  if (checkpoint_period_us_ == 0 || (!parked_ && now_us > checkpoint_accept_until_us_)) return;
  proto::Limits limits = limits_;
  limits.max_payload_bytes = kCheckpointMaxPayloadBytes;
  limits.nu = static_cast<std::size_t>(config_.controller.model.nu);
  limits.max_horizon = static_cast<std::size_t>(control::kMaxHorizon);
  proto::DecodeResult<proto::Checkpoint> r = proto::decode_checkpoint(payload, limits);
  if (!r.ok()) {
    Reject(Counter::kCheckpointsRejected, now_us,
           [&] { return "checkpoint: " + proto::to_string(r.error()); });
    return;
  }
  loop::LoopCheckpoint cp;
  proto::ToLoop(r.value(), &cp);
  pending_checkpoint_ = std::move(cp);
  spdlog::info(
      "plant {}: checkpoint received (command seq {}, newest stamp {} us): restoring "
      "at the first measurement",
      config_.id, r.value().seq, r.value().hist.back().t_us);
}

void PlantSession::RestorePending(std::int64_t recv_us, std::int64_t now_us) {
  const control::RestoreResult r = loop_.Restore(*pending_checkpoint_, meas_, recv_us);
  pending_checkpoint_.reset();
  if (!r.ok()) {
    Reject(CounterFor(r.error), now_us, [&] {
      return "checkpoint refused (" + std::string(control::to_string(r.error)) + "): " + r.field +
             ": " + r.detail + "; starting cold";
    });
    return;
  }
  counters_.Add(Counter::kCheckpointsRestored);
  spdlog::info(
      "plant {}: session warmed from the checkpoint (estimate at {} us, next command "
      "seq {})",
      config_.id, loop_.unit().last_stamp_us(), loop_.next_command_seq());
}

std::optional<proto::Checkpoint> PlantSession::MakeCheckpoint(std::int64_t now_us) const {
  // One reference plan per checkpoint: a multi-input plant has none (ControllerUnit::Restore
  // would refuse it, field "ref").
  if (!loop_.unit().initialized() || config_.controller.model.nu > 1) return std::nullopt;
  proto::Checkpoint c;
  proto::ToWire(loop_.Snapshot(), now_us, &c);
  return c;
}

mqtt::Message PlantSession::CheckpointMessage(const proto::Checkpoint& c) const {
  mqtt::Message m;
  m.topic = checkpoint_topic_;
  m.payload = proto::encode(c);
  m.qos = 0;
  m.retained = true;
  m.message_expiry_s = checkpoint_expiry_s_;
  return m;
}

void PlantSession::OnMeasurement(std::string_view payload, bool retained, std::int64_t recv_us,
                                 std::int64_t now_us, Outbox* out) {
  counters_.Add(Counter::kReceived);
  if (retained) {
    Reject(Counter::kRejectedRetained, now_us,
           [] { return "retained measurement (stale by construction)"; });
    return;
  }
  // Before any parse: a flood of oversized payloads costs a comparison and a counter each.
  if (payload.size() > limits_.max_payload_bytes) {
    Reject(Counter::kRejectedTooLarge, now_us, [&] {
      return "payload of " + std::to_string(payload.size()) + " bytes exceeds the limit of " +
             std::to_string(limits_.max_payload_bytes);
    });
    return;
  }
  proto::DecodeError error;
  if (!proto::decode_meas(payload, limits_, &wire_meas_, &error)) {
    Reject(CounterFor(error.reason), now_us, [&] { return proto::to_string(error); });
    return;
  }
  proto::ToLoop(wire_meas_, &meas_);
  if (checkpoint_period_us_ > 0) {
    if (pending_checkpoint_ && !loop_.unit().initialized()) RestorePending(recv_us, now_us);
    checkpoint_accept_until_us_ = std::min(checkpoint_accept_until_us_, now_us - 1);
  }

  const loop::MeasResult r = loop_.OnMeasurement(meas_, recv_us, now_us, &cmd_);
  SyncCounters();
  MirrorChannel(meas_.channel);
  if (!r.accepted()) {
    RejectLoop(r, now_us);
    return;
  }
  counters_.Add(Counter::kProcessed);
  if (r.replayed) counters_.Add(Counter::kLateReplayed);
  echoed_none_ = loop_.config().echo_evidence && !meas_.has_applied;
  if (!r.replayed) {
    const double t_i = loop_.unit().last_interval_s();
    if (t_i > 0.0) histograms_.interval.Observe(t_i);
    const std::int64_t fastest = loop_.uplink_min_us();
    if (fastest != INT64_MAX) {
      histograms_.measurement_age.Observe(static_cast<double>(recv_us - r.t_us - fastest) * 1e-6);
    }
  }
  if (r.echo_refused()) {
    Reject(CounterFor(r.echo), now_us, [&] {
      return "echo of command " + std::to_string(meas_.applied.seq) + " applied at " +
             std::to_string(meas_.applied.t_us) + " us in the sample stamped " +
             std::to_string(meas_.t_us) + " us: " + control::to_string(r.echo) +
             "; the echo was not used";
    });
  }
  if (r.clock_step_us != 0) {
    counters_.Add(Counter::kClockSteps);
    spdlog::warn("plant {}: plant clock stepped {:+.6f} s (seq {}): absorbed, commands "
                 "re-timed from probes",
                 config_.id, static_cast<double>(r.clock_step_us) * 1e-6, meas_.seq);
  }
  if (r.commands_not_applied) {
    counters_.Add(Counter::kCommandsNotApplied);
    spdlog::warn(
        "plant {}: scheduled commands are not being applied (the sample stamped {} us "
        "{}): lost on the downlink, or timed into the plant's past by the learned "
        "delay, which was dropped; re-learning from on-arrival probes",
        config_.id, meas_.t_us,
        meas_.has_applied ? "echoes command " + std::to_string(meas_.applied.seq)
                          : std::string("echoes none: the plant is on its safe command"));
  }
  if (r.command) Publish(cmd_, out);
}

void PlantSession::OnTarget(std::string_view payload, std::int64_t now_us) {
  counters_.Add(Counter::kTargetsReceived);
  proto::DecodeResult<proto::Target> r = proto::decode_target(payload, limits_);
  if (!r.ok()) {
    Reject(Counter::kTargetsRejected, now_us,
           [&] { return "target: " + proto::to_string(r.error()); });
    return;
  }
  const proto::Target& t = r.value();
  const int nu = config_.controller.model.nu;
  if (!t.r_axes.empty() && static_cast<int>(t.r_axes.size()) != nu) {
    Reject(Counter::kTargetsRejected, now_us, [&] {
      return "target: r has " + std::to_string(t.r_axes.size()) + " entries; this plant has " +
             std::to_string(nu) +
             " reference axes (one per input): give that many, or one number for axis 0";
    });
    return;
  }
  spdlog::info("plant {}: target r = {} ({})", config_.id, t.r, proto::to_string(t.mode));
  loop::Target lt;
  lt.r = t.r;
  lt.axes = static_cast<int>(t.r_axes.size());
  for (std::size_t i = 0; i < t.r_axes.size(); ++i) lt.r_axes[i] = t.r_axes[i];
  lt.mode = t.mode == proto::Target::Mode::kVelocity ? control::TargetMode::kVelocity
                                                     : control::TargetMode::kPosition;
  if (t.limits) {
    lt.v_max = t.limits->v_max;
    lt.a_max = t.limits->a_max;
  }
  loop_.SetTarget(lt, now_us);
  SyncCounters();
}

void PlantSession::Publish(const loop::Command& c, Outbox* out) {
  histograms_.command_lead.Observe(static_cast<double>(c.lead_us) * 1e-6);
  proto::ToWire(c, &wire_cmd_, &spare_horizon_);
  Publication& p = out->Add();
  p.kind = Publication::Kind::kCommand;
  p.plant = index_;
  p.seq = c.seq;
  p.message.topic.assign(cmd_topic_);
  proto::encode(wire_cmd_, &p.message.payload);
  p.message.qos = 0;
  p.message.retained = false;
  p.message.message_expiry_s = static_cast<std::uint32_t>(std::min<std::int64_t>(
      (c.valid_us + 999999) / 1000000, std::numeric_limits<std::uint32_t>::max()));
}

void PlantSession::Tick(std::int64_t now_us, Outbox* out) {
  if (loop_.Tick(now_us, &cmd_)) Publish(cmd_, out);
  if (checkpoint_period_us_ > 0 && now_us >= next_checkpoint_us_) {
    // Periodic (it allocates): retained with expiry, so a successor finds the newest one and
    // a dead owner's last one goes away.
    if (const std::optional<proto::Checkpoint> c = MakeCheckpoint(now_us)) {
      Publication& p = out->Add();
      p.kind = Publication::Kind::kCheckpoint;
      p.plant = index_;
      p.message = CheckpointMessage(*c);
    }
    next_checkpoint_us_ += checkpoint_period_us_;
    if (next_checkpoint_us_ <= now_us) next_checkpoint_us_ = now_us + checkpoint_period_us_;
  }
  if (state_period_us_ > 0 && now_us >= next_state_us_) {
    // Periodic, not per measurement: the state's encoding may allocate.
    Publication& p = out->Add();
    p.kind = Publication::Kind::kState;
    p.plant = index_;
    p.message.topic.assign(state_topic_);
    p.message.payload = proto::encode(MakeState(now_us));
    next_state_us_ += state_period_us_;
    if (next_state_us_ <= now_us) next_state_us_ = now_us + state_period_us_;
  }
}

std::int64_t PlantSession::next_deadline_us() const {
  std::int64_t t = loop_.next_command_us();
  if (state_period_us_ > 0) t = std::min(t, next_state_us_);
  if (checkpoint_period_us_ > 0) t = std::min(t, next_checkpoint_us_);
  return t;
}

void PlantSession::OnPublished(const Publication& p, bool ok) {
  const Publication::Kind kind = p.kind;
  if (!ok) {
    counters_.Add(Counter::kPublishFailed);
    // The plant never gets it: the model of its buffer and the delay learner must not wait
    // for it (they would take its absence for a lost or overdue command).
    if (kind == Publication::Kind::kCommand) loop_.OnCommandNotSent(p.seq);
  } else if (kind == Publication::Kind::kCommand) {
    counters_.Add(Counter::kCommandsSent);
  } else if (kind == Publication::Kind::kCheckpoint) {
    counters_.Add(Counter::kCheckpointsPublished);
  }
}

void PlantSession::Restart(std::int64_t now_us, std::uint64_t first_seq) {
  loop_ = loop::ServerLoop(LoopConfigOf(config_), first_seq);
  loop_.StartSchedule(now_us);
  mirrored_ = loop::LoopCounters{};  // the new loop counts from zero
  echoed_none_ = false;
  next_state_us_ = now_us + state_period_us_;
}

void PlantSession::Park(std::int64_t now_us) {
  Restart(now_us, 1);
  parked_ = true;
}

void PlantSession::Acquire(std::int64_t now_us, std::uint64_t first_seq) {
  Restart(now_us, first_seq);
  parked_ = false;
  checkpoint_accept_until_us_ = now_us + checkpoint_wait_us_;
}

PlantGauges PlantSession::Gauges(std::int64_t now_us) const {
  PlantGauges g;
  const control::DelayEstimator& d = loop_.delay();
  g.delay_learned = d.learned();
  if (g.delay_learned) g.loop_delay_s = d.loop_delay_s();
  const control::ControllerUnit& unit = loop_.unit();
  const std::optional<double> ref = ReferenceAtNewest();
  g.estimate_known = ref.has_value();
  if (ref) g.estimate_error = unit.estimate()(0) - *ref;
  const bool fresh = counters_.Get(Counter::kProcessed) > 0 &&
                     now_us - loop_.newest_recv_us() <= config_.command.valid_us;
  if (!fresh) {
    g.fallback = FallbackState::kSilent;
  } else if (echoed_none_ && counters_.Get(Counter::kCommandsSent) > 0) {
    g.fallback = FallbackState::kSafeCommand;
  } else if (!d.learned() || d.suspect() || loop_.config().command.always_on_arrival) {
    g.fallback = FallbackState::kOnArrival;
  } else {
    g.fallback = FallbackState::kScheduled;
  }
  return g;
}

std::optional<double> PlantSession::ReferenceAtNewest() const {
  const control::ControllerUnit& unit = loop_.unit();
  if (!unit.initialized()) return std::nullopt;
  return unit.reference().At(unit.last_stamp_us()).p;
}

proto::State PlantSession::MakeState(std::int64_t now_us) const {
  const control::ControllerUnit& unit = loop_.unit();
  proto::State s;
  s.t_us = now_us;
  s.plant_t_us = std::max<std::int64_t>(0, unit.last_stamp_us());
  const control::VecX x = unit.estimate();
  const int nc = config_.controller.model.nc;
  for (int i = 0; i < x.size(); ++i) (i < nc ? s.x_hat : s.d_hat).push_back(x(i));
  s.T_s = std::max(0.0, unit.last_interval_s());
  const control::CVecX eo = unit.eso_eigenvalues();
  const control::CVecX ec = unit.control_eigenvalues();
  s.eig_obs.assign(eo.data(), eo.data() + eo.size());
  s.eig_ctl.assign(ec.data(), ec.data() + ec.size());
  if (loop_.delay().learned()) s.delay_s = loop_.delay().loop_delay_s();
  if (const std::optional<double> ref = ReferenceAtNewest()) {
    s.r_ref = std::vector<double>{*ref};
    for (int i = 1; i < config_.controller.model.nu; ++i) {
      s.r_ref->push_back(unit.reference(i).At(unit.last_stamp_us()).p);
    }
  }
  counters_.ForEach([&](const char* name, std::uint64_t v) { s.counters[name] = v; });
  ForEachChannelCounter([&](const std::string& name, std::uint64_t v) { s.counters[name] = v; });
  unit.counters().ForEach(
      [&](const char* name, std::uint64_t v) { s.counters[std::string("ctl_") + name] = v; });
  return s;
}

}  // namespace aemc::server
