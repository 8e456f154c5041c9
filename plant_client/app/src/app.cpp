// The paced loop of aemc-plant: events on plant time, each handled at its wall time.
#include "aemc/plant_app/app.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <deque>
#include <fstream>
#include <iomanip>
#include <limits>
#include <queue>
#include <sstream>
#include <stdexcept>
#include <utility>
#include <vector>

#include "aemc/loop/plant_station.h"
#include "aemc/plant/link.h"
#include "aemc/plant/mass.h"
#include "aemc/plant/rng.h"
#include "aemc/plant/rotary.h"
#include "aemc/plant_sdk/command_intake.h"
#include "aemc/plant_sdk/rate_limiter.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/loop_messages.h"
#include "aemc/proto/topics.h"
#include "plant_side.h"

namespace aemc::plant_app {

namespace {

using Clock = std::chrono::steady_clock;
constexpr std::int64_t kNever = std::numeric_limits<std::int64_t>::max();
// Longest look-ahead of the rotary edge prediction [us of plant time]: the loop wakes at least
// this often while the plant runs without other events.
constexpr std::int64_t kRotaryLookaheadUs = 100'000;
// Lateness histogram: 100 us bins up to 1 s, then one overflow bin.
constexpr std::int64_t kLateBinNs = 100'000;
constexpr std::size_t kLateBins = 10'000;
// Bounds of the loops (every loop is bounded in count).
constexpr int kMaxEventsPerPass = 1'000'000;
constexpr int kMaxEdgesPerAdvance = 1'000'000;
constexpr std::size_t kMaxInbox = 10'000;
constexpr std::size_t kMaxIntervals = 4'000'000;

struct Inbound {
  enum class Kind { kMessage, kConnected, kLost };
  Kind kind = Kind::kMessage;
  mqtt::Message message;
  std::string cause;
  Clock::time_point at;
};

struct UpItem {
  std::int64_t t_us;    // delivery (publish) time, plant time
  std::uint64_t order;  // FIFO among equal times
  std::uint64_t seq;
  int copy;               // 0 original, 1 duplicate
  std::int64_t stamp_us;  // sample time, plant time
  int ch;                 // sensor channel
  std::string payload;
  bool operator>(const UpItem& o) const { return t_us != o.t_us ? t_us > o.t_us : order > o.order; }
};

struct DownItem {
  std::int64_t t_us;  // delivery time, plant time
  std::uint64_t order;
  loop::Command cmd;
  bool operator>(const DownItem& o) const {
    return t_us != o.t_us ? t_us > o.t_us : order > o.order;
  }
};

template <typename T>
using MinQueue = std::priority_queue<T, std::vector<T>, std::greater<T>>;

using plant_sdk::RateLimiter;
std::string Suffix(std::uint64_t suppressed) { return RateLimiter::Suffix(suppressed); }

std::ofstream OpenTrace(const std::string& file) {
  std::ofstream f(file, std::ios::out | std::ios::trunc);
  if (!f) throw std::invalid_argument("--trace-csv: cannot write \"" + file + "\"");
  f.precision(10);
  return f;
}

}  // namespace

struct PlantApp::Impl {
  Impl(const PlantAppConfig& c, mqtt::Transport& t, RunOptions o);

  Summary Run();
  void RequestStop() {
    {
      std::lock_guard<std::mutex> lock(mu);
      stop = true;
    }
    cv.notify_all();
  }

  // ---- transport side (its thread): enqueue only ----
  void Enqueue(Inbound&& in) {
    {
      std::lock_guard<std::mutex> lock(mu);
      if (inbox.size() >= kMaxInbox) {
        ++inbox_overflow;
        return;
      }
      inbox.push_back(std::move(in));
    }
    cv.notify_all();
  }

  // ---- the loop ----
  std::int64_t PlantNow() const { return PlantTimeOf(Clock::now()); }
  std::int64_t PlantTimeOf(Clock::time_point w) const {
    const auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(w - start).count();
    if (ns <= 0) return 0;
    if (config.pacing.pace == 1.0) return ns / 1000;
    return static_cast<std::int64_t>(
        std::floor(static_cast<double>(ns) * config.pacing.pace / 1000.0));
  }
  Clock::time_point WallOf(std::int64_t t_us) const {
    return start + std::chrono::nanoseconds(static_cast<std::int64_t>(
                       std::llround(static_cast<double>(t_us) * 1000.0 / config.pacing.pace)));
  }

  enum class Ev { kNone, kInbound, kDown, kBuffer, kSample, kRotary, kUp };
  struct Next {
    std::int64_t t = kNever;
    Ev kind = Ev::kNone;
  };
  Next NextEvent(std::int64_t limit) const;
  std::int64_t PredictRotary(std::int64_t limit) const;
  void ProcessDue(std::int64_t limit);

  void HandleInbound(const Inbound& in, std::int64_t t);
  void HandleCommand(const mqtt::Message& m, std::int64_t t);
  void HandleTarget(const mqtt::Message& m, std::int64_t t);
  void RejectCommand(const std::string& reason, const std::string& detail);
  void HandleDown(const DownItem& d);
  void HandleUp(const UpItem& u);
  enum class UpResult { kSent, kKeep, kDropped };
  // Publishes u: sent; to be kept (not connected, offline buffer on); or dropped (counted,
  // logged).
  UpResult PublishUp(const UpItem& u, bool from_buffer);
  // Publishes the kept measurements in order while the transport takes them.
  void FlushOffline();
  void HandleMassSample(std::int64_t t);
  void AdvancePlantTo(std::int64_t t);
  void ApplyBuffer(std::int64_t t);
  void CheckChange(std::int64_t t);
  bool CheckValidity(std::uint64_t seq, std::int64_t clock_us, const char* where);
  void OnSample(std::int64_t t, double y, double p, double v, std::optional<std::uint32_t> ticks,
                int ch = 0);
  // Config `sensors`: the sensor sampling next (the earliest; the lowest index on ties).
  std::size_t NextSensor() const;
  LinkSummary* ChannelUplink(int ch) {
    return sensor_runs.empty() ? nullptr : &sum.channels[static_cast<std::size_t>(ch)].uplink;
  }
  void NoteLateness(std::int64_t t, const char* what);
  void Housekeeping(Clock::time_point now);
  void WriteStatusLine();
  void LogCounters();
  void Finish(std::int64_t t_final);
  void HarvestLink(plant::Link& link, LinkSummary& s, std::ofstream* trace,
                   LinkSummary* channel = nullptr);

  PlantAppConfig config;
  mqtt::Transport& transport;
  RunOptions options;
  proto::Topics topics;
  std::string meas_topic, cmd_topic, target_topic;
  proto::Limits limits;
  plant_sdk::CommandIntake intake;  // decodes and counts every message taken as a command
  std::int64_t off;  // plant clock - plant time

  std::optional<plant::MassPlant> mass;
  std::optional<plant::RotaryPlant> rotary;
  plant::Link uplink;
  plant::Link downlink;
  // The plant half of the loop: command buffer, echo and seq, driving the model above.
  loop::StationConfig station_config;
  std::optional<PlantModels> model;
  std::optional<loop::PlantStation> station;
  plant::Rng sampling_rng;
  // Config `sensors`: each sensor's random streams, uplink and next sample time (aemc-sim's).
  struct SensorRun {
    plant::Rng noise;
    plant::Rng sampling;
    plant::Link link;
    std::int64_t next_us;
  };
  std::vector<SensorRun> sensor_runs;

  // Inbox, shared with the transport's thread.
  std::mutex mu;
  std::condition_variable cv;
  std::deque<Inbound> inbox;
  bool stop = false;
  std::uint64_t inbox_overflow = 0;

  // Loop state (loop thread only).
  Clock::time_point start;
  std::int64_t end_us = kNever;
  std::int64_t last_t = 0;  // latest plant time handled
  std::deque<Inbound> local_in;
  MinQueue<UpItem> up_q;
  std::deque<UpItem> offline;  // not published for want of a connection, oldest first
  bool link_up = false;        // connected, as the inbound events tell
  // The kept measurements go out once the server is known to listen again (a command arrived
  // since the connect) or offline_flush_wait_s after the connect: published before the server
  // has resubscribed, the broker would drop them.
  bool server_heard = false;
  Clock::time_point flush_at{};
  MinQueue<DownItem> down_q;
  std::uint64_t order = 0;
  std::int64_t next_sample_us = 0;
  std::size_t next_clock_step = 0;  // into config.clock_steps
  double u_in_force = 0.0;
  plant::AppliedCommand prev_applied;
  std::map<std::uint64_t, std::int64_t> expiry_by_seq;  // accepted commands: ref + valid_us
  std::int64_t fallback_since = 0;
  bool in_fallback = false;  // after a command: its validity ran out
  bool had_command = false;
  std::optional<proto::Target> target;
  std::int64_t target_since = 0;
  std::optional<std::int64_t> last_sample_t;
  double last_ti_s = std::numeric_limits<double>::quiet_NaN();
  double last_y = 0.0, last_p = 0.0, last_v = 0.0;
  double track_sum2 = 0.0, track_max = 0.0;
  std::uint64_t track_n = 0;
  std::vector<std::int64_t> ti_sampled;  // [us]
  std::vector<std::int64_t> published_stamps;
  std::vector<std::uint64_t> late_hist;
  std::int64_t late_max_ns = 0;
  RateLimiter limiter;
  Clock::time_point next_housekeeping;
  Clock::time_point next_counters_log;
  bool console_used = false;

  Summary sum;

  // Trace files (open when options.trace_csv is set).
  bool tracing = false;
  std::ofstream trace_samples, trace_up, trace_down, trace_pub;
};

namespace {

plant::LinkConfig Seeded(plant::LinkConfig l, std::uint64_t seed, plant::RunComponent c) {
  l.seed = plant::run_component_seed(seed, c) ^ l.seed;
  l.trace = true;  // read back and cleared after every submit (drop reasons, trace files)
  return l;
}

proto::Limits PlantLimits(const PlantAppConfig& c) {
  proto::Limits l;
  l.ny = 1;
  l.nu = 1;
  l.max_horizon = std::max<std::size_t>(1, c.command_buffer.max_horizon);
  return l;
}

loop::StationConfig Checked(const PlantAppConfig& c) {
  c.Validate();
  loop::StationConfig s;
  s.buffer = c.command_buffer;
  s.clock_offset_us = c.plant_clock_offset_us;
  return s;
}

}  // namespace

PlantApp::Impl::Impl(const PlantAppConfig& c, mqtt::Transport& t, RunOptions o)
    : config(c),
      transport(t),
      options(std::move(o)),
      topics(c.topic_prefix),
      meas_topic(topics.meas(c.plant_id)),
      cmd_topic(topics.cmd(c.plant_id)),
      target_topic(topics.target(c.plant_id)),
      limits(PlantLimits(c)),
      intake(cmd_topic, limits),
      off(c.plant_clock_offset_us),
      uplink(Seeded(c.uplink, c.seed, plant::RunComponent::kUplink)),
      downlink(Seeded(c.downlink, c.seed, plant::RunComponent::kDownlink)),
      station_config(Checked(c)),
      sampling_rng(plant::run_component_seed(c.seed, plant::RunComponent::kSampling) ^
                   c.sampling.seed),
      late_hist(kLateBins + 1, 0),
      limiter(c.reject_log_interval_s) {
  if (c.kind == PlantKind::kMass) {
    plant::MassPlantConfig m = c.mass;
    m.seed = plant::run_component_seed(c.seed, plant::RunComponent::kMass) ^ m.seed;
    mass.emplace(m);
  } else {
    plant::RotaryPlantConfig r = c.rotary;
    r.seed = plant::run_component_seed(c.seed, plant::RunComponent::kRotary) ^ r.seed;
    rotary.emplace(r);
  }
  for (std::size_t i = 0; i < c.sensors.size(); ++i) {
    const plant::SensorSpec& sp = c.sensors[i];
    plant::SensorStreams st = plant::sensor_streams(c.seed, sp, i);
    plant::LinkConfig lc = sp.uplink;
    lc.seed = st.uplink_seed;
    lc.trace = true;  // read back and cleared after every submit, as the uplink's
    sensor_runs.push_back(SensorRun{st.noise, st.sampling, plant::Link(lc), sp.phase_us});
  }
  sum.channels.resize(c.sensors.size());
  model.emplace(mass ? &*mass : nullptr, rotary ? &*rotary : nullptr);
  station.emplace(station_config, &*model);
  if (!options.trace_csv.empty()) {
    tracing = true;
    trace_samples = OpenTrace(options.trace_csv);
    trace_up = OpenTrace(options.trace_csv + ".uplink.csv");
    trace_down = OpenTrace(options.trace_csv + ".downlink.csv");
    trace_pub = OpenTrace(options.trace_csv + ".publish.csv");
    trace_samples << "t_us,clock_us,seq,position,velocity,y,u,applied_seq,applied_t_us,fallback,"
                     "ticks,target,lateness_us,ch\n";
    plant::Link::write_trace_csv_header(trace_up);
    plant::Link::write_trace_csv_header(trace_down);
    trace_pub << "seq,copy,t_us,stamp_us,result\n";
  }
  ti_sampled.reserve(4096);
  published_stamps.reserve(4096);
  sum.version = Version();
  sum.plant_id = c.plant_id;
  sum.kind = c.kind;
  sum.pace = c.pacing.pace;
  sum.seed = c.seed;
  sum.plant_clock_offset_us = off;
  sum.tracking.settle_after_s = c.settle_after_s;
  sum.pacing.tolerance_ms = static_cast<double>(c.pacing.overrun_tolerance_us) * 1e-3;
  for (const char* r : {"loss_bernoulli", "loss_ge_good", "loss_ge_bad"}) {
    sum.uplink.dropped[r] = 0;
    sum.downlink.dropped[r] = 0;
  }
  for (mqtt::PublishResult r : {mqtt::PublishResult::kNotConnected,
                                mqtt::PublishResult::kBackpressure, mqtt::PublishResult::kError}) {
    sum.uplink.dropped[mqtt::to_string(r)] = 0;
  }
  for (ChannelSummary& ch : sum.channels) ch.uplink.dropped = sum.uplink.dropped;
  sum.commands.rejected = intake.rejected();
}

// ---------------------------------------------------------------------------------------------
// Scheduling

std::int64_t PlantApp::Impl::PredictRotary(std::int64_t limit) const {
  // The edge times depend only on the state and the torque, which changes at scheduled events
  // only: integrate a copy up to the next of them.
  const std::int64_t now = rotary->now_us();
  const std::int64_t cap = std::min(limit, now + kRotaryLookaheadUs);
  if (cap <= now) return now + 1;
  plant::RotaryPlant copy = *rotary;
  const auto ev = copy.next_event(cap);
  // Strictly after the current whole microsecond, so advancing to it always makes progress.
  return std::max(ev ? ev->t_us : cap, now + 1);
}

PlantApp::Impl::Next PlantApp::Impl::NextEvent(std::int64_t limit) const {
  Next n;
  auto consider = [&](std::int64_t t, Ev kind) {
    if (t < n.t) n = Next{t, kind};  // strict: ties go to the earlier kind below
  };
  if (!local_in.empty()) consider(std::max(PlantTimeOf(local_in.front().at), last_t), Ev::kInbound);
  if (!down_q.empty()) consider(down_q.top().t_us, Ev::kDown);
  const std::int64_t change = station->NextEventUs();
  if (change != kNever) consider(std::max(change, last_t), Ev::kBuffer);
  if (mass) {
    consider(sensor_runs.empty() ? next_sample_us : sensor_runs[NextSensor()].next_us, Ev::kSample);
  }
  if (!up_q.empty()) consider(up_q.top().t_us, Ev::kUp);
  if (rotary) {
    const std::int64_t t = PredictRotary(std::min(n.t, limit));
    // Ties go to the other events: AdvancePlantTo() handles the edges before them anyway.
    if (t < n.t) n = Next{t, Ev::kRotary};
  }
  return n;
}

void PlantApp::Impl::ProcessDue(std::int64_t limit) {
  for (int i = 0; i < kMaxEventsPerPass; ++i) {
    const Next n = NextEvent(limit);
    if (n.kind == Ev::kNone || n.t > limit) return;
    switch (n.kind) {
      case Ev::kInbound: {
        const Inbound in = std::move(local_in.front());
        local_in.pop_front();
        HandleInbound(in, n.t);
        break;
      }
      case Ev::kDown: {
        const DownItem d = down_q.top();
        down_q.pop();
        HandleDown(d);
        break;
      }
      case Ev::kBuffer:
        NoteLateness(n.t, "command buffer change");
        ApplyBuffer(n.t);
        break;
      case Ev::kSample:
        HandleMassSample(n.t);
        break;
      case Ev::kRotary:
        AdvancePlantTo(n.t);
        break;
      case Ev::kUp: {
        const UpItem u = up_q.top();
        up_q.pop();
        HandleUp(u);
        break;
      }
      case Ev::kNone:
        return;
    }
    last_t = std::max(last_t, n.t);
  }
  spdlog::error("more than {} events due at once: the loop cannot keep up", kMaxEventsPerPass);
}

void PlantApp::Impl::NoteLateness(std::int64_t t, const char* what) {
  const Clock::time_point now = Clock::now();
  const std::int64_t late_ns = std::max<std::int64_t>(
      0, std::chrono::duration_cast<std::chrono::nanoseconds>(now - WallOf(t)).count());
  ++sum.pacing.events;
  ++late_hist[std::min<std::size_t>(kLateBins, static_cast<std::size_t>(late_ns / kLateBinNs))];
  late_max_ns = std::max(late_max_ns, late_ns);
  if (late_ns > config.pacing.overrun_tolerance_us * 1000) {
    ++sum.pacing.overruns;
    std::uint64_t suppressed = 0;
    if (limiter.Allow("overrun", now, &suppressed)) {
      spdlog::warn("overrun: {} at plant time {:.6f} s handled {:.3f} ms late (tolerance {} ms){}",
                   what, static_cast<double>(t) * 1e-6, static_cast<double>(late_ns) * 1e-6,
                   sum.pacing.tolerance_ms, Suffix(suppressed));
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Plant, buffer and samples

void PlantApp::Impl::AdvancePlantTo(std::int64_t t) {
  if (mass) {
    mass->advance_to(t);
    return;
  }
  for (int i = 0; i < kMaxEdgesPerAdvance; ++i) {
    const auto ev = rotary->next_event(t);
    if (!ev) return;
    NoteLateness(ev->t_us, "encoder event");
    const plant::RotaryState st = rotary->true_state();
    OnSample(ev->t_us, ev->y_rad, st.theta_rad, st.omega_rad_s, ev->raw_counter);
  }
}

void PlantApp::Impl::ApplyBuffer(std::int64_t t) {
  AdvancePlantTo(t);  // the rotary plant's edges before t are samples
  station->Advance(t);
  u_in_force = station->input()[0];
  CheckChange(t);
}

bool PlantApp::Impl::CheckValidity(std::uint64_t seq, std::int64_t clock_us, const char* where) {
  const auto it = expiry_by_seq.find(seq);
  if (it != expiry_by_seq.end() && clock_us < it->second) return true;
  ++sum.applied_after_validity;
  spdlog::error("command seq {} in force at plant clock {} us ({}) {}", seq, clock_us, where,
                it == expiry_by_seq.end()
                    ? std::string("was never accepted")
                    : "after its validity ended at " + std::to_string(it->second) + " us");
  return false;
}

void PlantApp::Impl::CheckChange(std::int64_t t) {
  const plant::AppliedCommand& a = station->applied();
  const plant::AppliedCommand& p = prev_applied;
  if (a.has_command == p.has_command && a.seq == p.seq && a.horizon_index == p.horizon_index &&
      a.fallback == p.fallback && a.since_us == p.since_us) {
    return;
  }
  const bool in_force = a.has_command && !a.fallback;
  if (in_force && (!p.has_command || p.fallback || a.seq != p.seq)) ++sum.commands.took_effect;
  if (a.has_command && !had_command) {
    had_command = true;
    sum.fallback.waiting_s = static_cast<double>(t) * 1e-6;
    spdlog::info("first command in force: seq {} at plant time {:.6f} s, u = {}", a.seq,
                 static_cast<double>(t) * 1e-6, u_in_force);
  }
  if (had_command && a.fallback && !in_fallback) {
    in_fallback = true;
    fallback_since = t;
    spdlog::warn(
        "fallback: command seq {} ran out of validity at plant time {:.6f} s; safe "
        "command u = {} in force until a valid command arrives",
        a.seq, static_cast<double>(t) * 1e-6, u_in_force);
  } else if (in_fallback && !a.fallback) {
    in_fallback = false;
    const double d = static_cast<double>(t - fallback_since) * 1e-6;
    sum.fallback.total_s += d;
    spdlog::info(
        "fallback ended: command seq {} in force at plant time {:.6f} s after {:.3f} s "
        "on the safe command",
        a.seq, static_cast<double>(t) * 1e-6, d);
  }
  if (in_force) {
    CheckValidity(a.seq, t + off, "at a change of the value in force");
    // Older commands can no longer take effect (seqs only increase).
    expiry_by_seq.erase(expiry_by_seq.begin(), expiry_by_seq.lower_bound(a.seq));
  }
  prev_applied = a;
}

std::size_t PlantApp::Impl::NextSensor() const {
  std::size_t best = 0;
  for (std::size_t i = 1; i < sensor_runs.size(); ++i) {
    if (sensor_runs[i].next_us < sensor_runs[best].next_us) best = i;
  }
  return best;
}

void PlantApp::Impl::HandleMassSample(std::int64_t t) {
  NoteLateness(t, "sample");
  // Fault injection (--clock-step): the plant clock steps just before the sample at or after T.
  for (; next_clock_step < config.clock_steps.size() &&
         config.clock_steps[next_clock_step].at_us <= t;
       ++next_clock_step) {
    const std::int64_t d = config.clock_steps[next_clock_step].delta_us;
    station->StepClock(d);
    off += d;
    // The buffer's times moved with the clock (real-time meaning kept): so do the expiries the
    // validity check compares with.
    for (auto& e : expiry_by_seq) e.second += d;
    spdlog::warn("clock step (--clock-step): plant clock {:+.6f} s at plant time {:.6f} s",
                 static_cast<double>(d) * 1e-6, static_cast<double>(t) * 1e-6);
  }
  ApplyBuffer(t);
  if (!sensor_runs.empty()) {
    // As aemc-sim: the force in force at t, the true state at t, the sensor's own noise.
    const std::size_t i = NextSensor();
    SensorRun& sr = sensor_runs[i];
    const plant::SensorSpec& sp = config.sensors[i];
    const plant::MassState st = mass->true_state();
    const double y = plant::sensor_reading(sp, st.p_m, st.v_m_s, sr.noise);
    OnSample(t, y, st.p_m, st.v_m_s, std::nullopt, static_cast<int>(i));
    sr.next_us = t + plant::sensor_interval_us(sp, sr.sampling);
    return;
  }
  const double y = mass->sample(t);
  const plant::MassState st = mass->true_state();
  OnSample(t, y, st.p_m, st.v_m_s, std::nullopt);
  std::int64_t dt = config.sampling.period_us;
  if (config.sampling.jitter_us > 0) {
    dt += static_cast<std::int64_t>(sampling_rng.uniform01() *
                                    static_cast<double>(config.sampling.jitter_us));
  }
  next_sample_us = t + dt;
}

void PlantApp::Impl::OnSample(std::int64_t t, double y, double p, double v,
                              std::optional<std::uint32_t> ticks, int ch) {
  ++sum.samples;
  if (!sensor_runs.empty()) ++sum.channels[static_cast<std::size_t>(ch)].samples;
  const control::VecY yv = control::VecY::Constant(1, y);
  const loop::Measurement lm =
      ticks ? station->SampleTicks(t, *ticks, yv) : station->Sample(t, yv, ch);
  const std::uint64_t seq = lm.seq;
  const plant::AppliedCommand& a = station->applied();
  // The echo names the command in force; on the safe command there is none.
  const bool in_force = lm.has_applied;
  if (in_force) CheckValidity(a.seq, t + off, "at a sample");
  if (last_sample_t) {
    last_ti_s = static_cast<double>(t - *last_sample_t) * 1e-6;
    if (ti_sampled.size() < kMaxIntervals) ti_sampled.push_back(t - *last_sample_t);
  }
  last_sample_t = t;
  last_y = y;
  last_p = p;
  last_v = v;
  if (target &&
      t >= target_since + static_cast<std::int64_t>(std::llround(config.settle_after_s * 1e6))) {
    const double x = target->mode == proto::Target::Mode::kVelocity ? v : p;
    const double e = x - target->r;
    track_sum2 += e * e;
    track_max = std::max(track_max, std::abs(e));
    ++track_n;
  }

  std::string payload = proto::encode(proto::ToWire(lm));
  plant::Link& link = sensor_runs.empty() ? uplink : sensor_runs[static_cast<std::size_t>(ch)].link;
  const plant::Deliveries d = link.submit(t, seq);
  HarvestLink(link, sum.uplink, tracing ? &trace_up : nullptr, ChannelUplink(ch));
  for (std::size_t i = 0; i < d.size(); ++i) {
    up_q.push(UpItem{d[i], order++, seq, static_cast<int>(i), t, ch, payload});
  }

  const Clock::time_point wall = Clock::now();
  if (tracing) {
    trace_samples << t << ',' << t + off << ',' << seq << ',' << p << ',' << v << ',' << y << ','
                  << u_in_force << ',';
    if (in_force) trace_samples << a.seq;
    trace_samples << ',';
    if (in_force) trace_samples << a.t_us;
    trace_samples << ',' << (a.fallback ? 1 : 0) << ',';
    if (ticks) trace_samples << *ticks;
    trace_samples << ',';
    if (target) trace_samples << target->r;
    trace_samples
        << ','
        << std::max<std::int64_t>(
               0, std::chrono::duration_cast<std::chrono::microseconds>(wall - WallOf(t)).count())
        << ',' << ch << '\n';
  }
  if (options.on_sample) {
    SampleRecord r;
    r.seq = seq;
    r.ch = ch;
    r.t_us = t;
    r.clock_us = t + off;
    r.ticks = ticks;
    r.y = y;
    r.position = p;
    r.velocity = v;
    r.u = u_in_force;
    r.has_applied = in_force;
    r.applied_seq = in_force ? a.seq : 0;
    r.applied_t_us = in_force ? a.t_us : 0;
    r.fallback = a.fallback;
    r.wall = wall;
    options.on_sample(r);
  }
}

void PlantApp::Impl::HarvestLink(plant::Link& link, LinkSummary& s, std::ofstream* trace,
                                 LinkSummary* channel) {
  for (const plant::LinkTraceEntry& e : link.trace()) {
    if (e.dropped) {
      ++s.dropped[plant::to_string(e.reason)];
      ++s.dropped_total;
      if (channel) {
        ++channel->dropped[plant::to_string(e.reason)];
        ++channel->dropped_total;
      }
    }
    if (trace) link.write_trace_csv_row(*trace, e);
  }
  link.clear_trace();
}

// ---------------------------------------------------------------------------------------------
// Network side

void PlantApp::Impl::HandleUp(const UpItem& u) {
  NoteLateness(u.t_us, "measurement publish");
  ++sum.uplink.delivered;
  if (LinkSummary* c = ChannelUplink(u.ch)) ++c->delivered;
  // Kept ones first, so that the server gets the samples in stamp order.
  if (!offline.empty() && (server_heard || Clock::now() >= flush_at)) FlushOffline();
  if (offline.empty() && PublishUp(u, false) != UpResult::kKeep) return;
  if (offline.size() >= config.broker.offline_buffer) {
    const UpItem& oldest = offline.front();
    if (tracing) {
      trace_pub << oldest.seq << ',' << oldest.copy << ',' << oldest.t_us << ','
                << oldest.stamp_us << ",not_connected\n";
    }
    ++sum.uplink.dropped["not_connected"];
    ++sum.uplink.dropped_total;
    if (LinkSummary* c = ChannelUplink(oldest.ch)) {
      ++c->dropped["not_connected"];
      ++c->dropped_total;
    }
    offline.pop_front();
  }
  if (offline.empty()) {
    spdlog::info("keeping measurements while disconnected (up to {}), from seq {}",
                 config.broker.offline_buffer, u.seq);
  }
  ++sum.uplink.offline_buffered;
  if (LinkSummary* c = ChannelUplink(u.ch)) ++c->offline_buffered;
  offline.push_back(u);
}

void PlantApp::Impl::FlushOffline() {
  std::size_t sent = 0;
  while (!offline.empty() && transport.connected()) {
    const UpResult r = PublishUp(offline.front(), true);
    if (r == UpResult::kKeep) break;
    if (r == UpResult::kSent) ++sent;
    offline.pop_front();
  }
  if (sent > 0) {
    spdlog::info("published {} measurement(s) kept while disconnected{}", sent,
                 offline.empty() ? std::string() : fmt::format("; {} still kept", offline.size()));
  }
}

PlantApp::Impl::UpResult PlantApp::Impl::PublishUp(const UpItem& u, bool from_buffer) {
  const mqtt::PublishResult r = transport.Publish(meas_topic, u.payload, 0, false);
  const bool keep = r == mqtt::PublishResult::kNotConnected && config.broker.offline_buffer > 0;
  if (keep) return UpResult::kKeep;
  if (tracing) {
    trace_pub << u.seq << ',' << u.copy << ',' << u.t_us << ',' << u.stamp_us << ','
              << mqtt::to_string(r) << '\n';
  }
  if (r == mqtt::PublishResult::kOk) {
    ++sum.published;
    if (from_buffer) ++sum.uplink.offline_sent;
    if (u.copy == 1) ++sum.published_duplicates;
    if (!sensor_runs.empty()) {
      ChannelSummary& c = sum.channels[static_cast<std::size_t>(u.ch)];
      ++c.published;
      if (from_buffer) ++c.uplink.offline_sent;
      if (u.copy == 1) ++c.published_duplicates;
    }
    if (published_stamps.size() < kMaxIntervals) published_stamps.push_back(u.stamp_us);
    return UpResult::kSent;
  }
  ++sum.uplink.dropped[mqtt::to_string(r)];
  ++sum.uplink.dropped_total;
  if (LinkSummary* c = ChannelUplink(u.ch)) {
    ++c->dropped[mqtt::to_string(r)];
    ++c->dropped_total;
  }
  std::uint64_t suppressed = 0;
  if (limiter.Allow(std::string("publish_") + mqtt::to_string(r), Clock::now(), &suppressed)) {
    spdlog::warn("measurement seq {} not published: {}{}", u.seq, mqtt::to_string(r),
                 Suffix(suppressed));
  }
  return UpResult::kDropped;
}

void PlantApp::Impl::HandleInbound(const Inbound& in, std::int64_t t) {
  switch (in.kind) {
    case Inbound::Kind::kConnected:
      ++sum.connects;
      link_up = true;
      server_heard = false;
      flush_at = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                    std::chrono::duration<double>(config.broker.offline_flush_wait_s));
      spdlog::info("connected to {} ({}); status online", config.broker.uri, in.cause);
      if (config.broker.offline_flush_wait_s <= 0.0) FlushOffline();
      return;
    case Inbound::Kind::kLost:
      // A lost connection, or a failed attempt (the transport reports the first of an outage,
      // then changes of cause and every 10 s).
      if (link_up) ++sum.connection_losses;
      link_up = false;
      spdlog::warn("broker connection lost or refused: {}; {}", in.cause,
                   config.broker.offline_buffer > 0
                       ? fmt::format("measurements are kept (up to {}) until the transport "
                                     "reconnects",
                                     config.broker.offline_buffer)
                       : std::string("measurements are dropped (not_connected) until the "
                                     "transport reconnects"));
      return;
    case Inbound::Kind::kMessage:
      break;
  }
  const auto pt = topics.parse(in.message.topic);
  if (pt && pt->plant_id == config.plant_id && pt->kind == proto::TopicKind::kCmd) {
    HandleCommand(in.message, t);
  } else if (pt && pt->plant_id == config.plant_id && pt->kind == proto::TopicKind::kTarget) {
    HandleTarget(in.message, t);
  } else {
    // Cannot happen with the two subscriptions made; the intake counts it as wrong_topic if a
    // broker delivers it anyway.
    HandleCommand(in.message, t);
  }
}

void PlantApp::Impl::RejectCommand(const std::string& reason, const std::string& detail) {
  sum.commands.rejected = intake.rejected();
  sum.commands.rejected_total = intake.rejected_total();
  std::uint64_t suppressed = 0;
  if (limiter.Allow("reject_" + reason, Clock::now(), &suppressed)) {
    spdlog::warn("command rejected ({}): {}{}", reason, detail, Suffix(suppressed));
  }
}

void PlantApp::Impl::HandleCommand(const mqtt::Message& msg, std::int64_t t) {
  if (!server_heard && !msg.retained && msg.topic == cmd_topic) {
    server_heard = true;  // its subscriptions are in place again (one connection, in order)
    if (!offline.empty()) FlushOffline();
  }
  plant_sdk::CommandIntake::Verdict v = intake.Take(msg);
  sum.commands.received = intake.received();
  if (!v.command) {
    RejectCommand(v.reason, v.detail);
    return;
  }
  sum.commands.decoded = intake.decoded();
  const loop::Command& pc = *v.command;
  const plant::Deliveries d = downlink.submit(t, pc.seq);
  HarvestLink(downlink, sum.downlink, tracing ? &trace_down : nullptr);
  for (std::size_t i = 0; i < d.size(); ++i) down_q.push(DownItem{d[i], order++, pc});
}

void PlantApp::Impl::HandleTarget(const mqtt::Message& msg, std::int64_t t) {
  ++sum.targets.received;
  proto::DecodeResult<proto::Target> r = proto::decode_target(msg.payload);
  if (!r.ok()) {
    ++sum.targets.rejected;
    std::uint64_t suppressed = 0;
    if (limiter.Allow("target", Clock::now(), &suppressed)) {
      spdlog::warn("target rejected: {}{}", proto::to_string(r.error()), Suffix(suppressed));
    }
    return;
  }
  const proto::Target& nt = r.value();
  if (!target || target->r != nt.r || target->mode != nt.mode) {
    ++sum.targets.changes;
    target_since = t;
    // The tracking window restarts with every change.
    track_sum2 = 0.0;
    track_max = 0.0;
    track_n = 0;
    spdlog::info("target r = {} ({}) at plant time {:.6f} s", nt.r, proto::to_string(nt.mode),
                 static_cast<double>(t) * 1e-6);
  }
  target = nt;
}

void PlantApp::Impl::HandleDown(const DownItem& d) {
  NoteLateness(d.t_us, "command delivery");
  AdvancePlantTo(d.t_us);
  ++sum.downlink.delivered;
  const std::int64_t clock = d.t_us + off;
  const plant::SubmitResult res = station->OnCommand(d.cmd, d.t_us);
  if (res == plant::SubmitResult::kAccepted) {
    const std::int64_t ref = d.cmd.apply_at_us != 0 ? d.cmd.apply_at_us : clock;
    expiry_by_seq[d.cmd.seq] = ref + d.cmd.valid_us;
  } else {
    std::uint64_t suppressed = 0;
    if (limiter.Allow(std::string("buffer_") + plant::to_string(res), Clock::now(), &suppressed)) {
      spdlog::info(
          "command seq {} {} by the command buffer (apply_at {} us, valid {} us, "
          "arrived {} us){}",
          d.cmd.seq, plant::to_string(res), d.cmd.apply_at_us, d.cmd.valid_us, clock,
          Suffix(suppressed));
    }
  }
  ApplyBuffer(d.t_us);
}

// ---------------------------------------------------------------------------------------------
// Console, logs, the run

void PlantApp::Impl::WriteStatusLine() {
  std::ostream& os = *options.console;
  console_used = true;
  const double t = static_cast<double>(last_t) * 1e-6;
  os << "\r[aemc-plant] t " << std::fixed << std::setprecision(2) << t << " s  ";
  if (mass) {
    os << "p " << std::setprecision(3) << last_p << " m  v " << last_v << " m/s  ";
  } else {
    os << "theta " << std::setprecision(3) << last_p << " rad  omega " << last_v << " rad/s  ";
  }
  os << "r ";
  if (target) {
    os << target->r;
  } else {
    os << "-";
  }
  os << "  T_i ";
  if (std::isfinite(last_ti_s)) {
    os << std::setprecision(1) << last_ti_s * 1e3 << " ms";
  } else {
    os << "-";
  }
  os << "  drops up " << sum.uplink.dropped_total << " dn " << sum.downlink.dropped_total
     << "  rej " << sum.commands.rejected_total << "  fallback "
     << (!had_command  ? "waiting"
         : in_fallback ? "YES"
                       : "no")
     << "  overruns " << sum.pacing.overruns << "   " << std::defaultfloat << std::flush;
}

void PlantApp::Impl::LogCounters() {
  const plant::CommandBufferCounters& b = station->counters();
  spdlog::info(
      "t {:.1f} s: samples {}, published {}, uplink dropped {}, commands received {} "
      "rejected {} accepted {} stale {} expired {}, downlink dropped {}, fallbacks {}, "
      "overruns {}",
      static_cast<double>(last_t) * 1e-6, sum.samples, sum.published, sum.uplink.dropped_total,
      sum.commands.received, sum.commands.rejected_total, b.accepted, b.stale, b.expired,
      sum.downlink.dropped_total, b.fallbacks, sum.pacing.overruns);
}

void PlantApp::Impl::Housekeeping(Clock::time_point now) {
  if (now < next_housekeeping) return;
  const auto period = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(config.status_period_s));
  next_housekeeping += period;
  if (next_housekeeping <= now) next_housekeeping = now + period;
  if (options.console) WriteStatusLine();
  if (tracing) {
    trace_samples.flush();
    trace_up.flush();
    trace_down.flush();
    trace_pub.flush();
  }
  if (config.counters_log_period_s > 0 && now >= next_counters_log) {
    const auto p = std::chrono::duration_cast<Clock::duration>(
        std::chrono::duration<double>(config.counters_log_period_s));
    if (next_counters_log != Clock::time_point{}) LogCounters();
    next_counters_log = now + p;
  }
}

Summary PlantApp::Impl::Run() {
  transport.SetMessageHandler([this](mqtt::Message&& m) {
    Enqueue(Inbound{Inbound::Kind::kMessage, std::move(m), {}, Clock::now()});
  });
  transport.SetConnectionHandler([this](bool connected, const std::string& cause) {
    Enqueue(Inbound{
        connected ? Inbound::Kind::kConnected : Inbound::Kind::kLost, {}, cause, Clock::now()});
  });
  transport.Subscribe(cmd_topic, 0);
  transport.Subscribe(target_topic, 1);  // retained, read-only: for the tracking error
  transport.SetOnlineMessage(StatusMessage(config, proto::Status::State::kOnline));
  spdlog::info(
      "plant {} ({}): broker {}, pace {}, duration {}, uplink delay {} s, downlink "
      "delay {} s, plant clock offset {} us",
      config.plant_id, to_string(config.kind), config.broker.uri, config.pacing.pace,
      config.duration_s > 0 ? fmt::format("{} s", config.duration_s)
                            : std::string("until a signal"),
      config.uplink.delay_s, config.downlink.delay_s, off);
  transport.Start();
  const auto wait = std::chrono::milliseconds(
      static_cast<std::int64_t>(std::llround(config.broker.connect_wait_s * 1000.0)));
  if (!transport.WaitConnected(wait)) {
    spdlog::warn(
        "no broker connection after {} s: starting anyway (the transport keeps "
        "retrying; measurements are kept up to broker.offline_buffer until it connects)",
        config.broker.connect_wait_s);
  }

  start = Clock::now();
  sum.start = start;
  next_housekeeping = start;
  end_us = config.duration_s > 0 ? static_cast<std::int64_t>(std::llround(config.duration_s * 1e6))
                                 : kNever;
  prev_applied = station->applied();
  ApplyBuffer(0);  // the safe command until the first command
  std::string stopped_by = "stop";
  std::int64_t t_final = 0;
  while (true) {
    bool stop_now = false;
    {
      std::lock_guard<std::mutex> lock(mu);
      stop_now = stop;
      while (!inbox.empty()) {
        local_in.push_back(std::move(inbox.front()));
        inbox.pop_front();
      }
    }
    const std::int64_t now = PlantNow();
    if (stop_now) {
      t_final = std::min(now, end_us);
      break;
    }
    ProcessDue(std::min(now, end_us));
    if (now >= end_us) {
      stopped_by = "duration";
      t_final = end_us;
      break;
    }
    Housekeeping(Clock::now());
    const Next n = NextEvent(end_us);
    Clock::time_point deadline = next_housekeeping;
    const std::int64_t t_next = std::min(n.t, end_us);
    if (t_next != kNever) deadline = std::min(deadline, WallOf(t_next));
    std::unique_lock<std::mutex> lock(mu);
    cv.wait_until(lock, deadline, [this] { return stop || !inbox.empty(); });
  }
  sum.stopped_by = stopped_by;
  sum.wall_s = std::chrono::duration<double>(Clock::now() - start).count();
  Finish(std::max(t_final, last_t));
  sum.connect_error = transport.last_connect_error();
  return sum;
}

void PlantApp::Impl::Finish(std::int64_t t_final) {
  // Stop first: the retained offline status goes out at once, the files after.
  transport.Stop(StatusMessage(config, proto::Status::State::kOffline),
                 std::chrono::milliseconds(2000));
  {
    std::lock_guard<std::mutex> lock(mu);
    sum.inbox_overflow = inbox_overflow;
  }
  if (console_used) {
    WriteStatusLine();
    *options.console << "\n" << std::flush;
  }
  sum.duration_s = static_cast<double>(t_final) * 1e-6;
  if (in_fallback) sum.fallback.total_s += static_cast<double>(t_final - fallback_since) * 1e-6;
  if (!had_command) sum.fallback.waiting_s = sum.duration_s;
  sum.fallback.at_end = station->applied().fallback;
  sum.uplink.pending_at_end = up_q.size();
  sum.uplink.offline_at_end = offline.size();
  for (const UpItem& u : offline) {
    if (LinkSummary* c = ChannelUplink(u.ch)) ++c->offline_at_end;
    if (tracing) {
      trace_pub << u.seq << ',' << u.copy << ',' << u.t_us << ',' << u.stamp_us << ",kept\n";
    }
  }
  offline.clear();
  while (!up_q.empty()) {
    const UpItem& u = up_q.top();
    if (LinkSummary* c = ChannelUplink(u.ch)) ++c->pending_at_end;
    if (tracing) {
      trace_pub << u.seq << ',' << u.copy << ',' << u.t_us << ',' << u.stamp_us << ",not_sent\n";
    }
    up_q.pop();
  }
  sum.downlink.pending_at_end = down_q.size();
  for (auto [link, s] : {std::pair{&uplink, &sum.uplink}, std::pair{&downlink, &sum.downlink}}) {
    s->submitted = link->counters().submitted;
    s->duplicated = link->counters().duplicated;
    s->reordered = link->counters().reordered;
  }
  for (std::size_t i = 0; i < sensor_runs.size(); ++i) {
    const plant::LinkCounters& lc = sensor_runs[i].link.counters();
    LinkSummary& c = sum.channels[i].uplink;
    c.submitted = lc.submitted;
    c.duplicated = lc.duplicated;
    c.reordered = lc.reordered;
    sum.uplink.submitted += lc.submitted;
    sum.uplink.duplicated += lc.duplicated;
    sum.uplink.reordered += lc.reordered;
  }
  const plant::CommandBufferCounters& b = station->counters();
  sum.commands.accepted = b.accepted;
  sum.commands.stale = b.stale;
  sum.commands.invalid = b.invalid;
  sum.commands.expired = b.expired;
  sum.commands.superseded = b.superseded;
  sum.commands.overflow = b.overflow;
  sum.commands.late_applied = b.late_applied;
  sum.commands.horizon_steps_used = b.horizon_steps_used;
  sum.fallback.count = b.fallbacks;

  // Lateness p99 from the histogram (bin upper edge), max exact.
  std::uint64_t seen = 0;
  const auto need =
      static_cast<std::uint64_t>(std::ceil(0.99 * static_cast<double>(sum.pacing.events)));
  for (std::size_t i = 0; i < late_hist.size() && sum.pacing.events > 0; ++i) {
    seen += late_hist[i];
    if (seen >= need) {
      sum.pacing.p99_lateness_ms =
          static_cast<double>((static_cast<std::int64_t>(i) + 1) * kLateBinNs) * 1e-6;
      break;
    }
  }
  sum.pacing.p99_lateness_ms =
      std::min(sum.pacing.p99_lateness_ms, static_cast<double>(late_max_ns) * 1e-6);
  sum.pacing.max_lateness_ms = static_cast<double>(late_max_ns) * 1e-6;

  sum.tracking.has_target = target.has_value();
  if (target) {
    sum.tracking.target = target->r;
    sum.tracking.mode = proto::to_string(target->mode);
    sum.tracking.last_change_s = static_cast<double>(target_since) * 1e-6;
  }
  sum.tracking.samples = track_n;
  sum.tracking.rms = track_n ? std::sqrt(track_sum2 / static_cast<double>(track_n)) : 0.0;
  sum.tracking.max = track_max;

  sum.ti_sampled = IntervalStats::From(std::move(ti_sampled));
  std::sort(published_stamps.begin(), published_stamps.end());
  published_stamps.erase(std::unique(published_stamps.begin(), published_stamps.end()),
                         published_stamps.end());
  std::vector<std::int64_t> ti_pub;
  for (std::size_t i = 1; i < published_stamps.size(); ++i) {
    ti_pub.push_back(published_stamps[i] - published_stamps[i - 1]);
  }
  sum.ti_published = IntervalStats::From(std::move(ti_pub));

  if (tracing) {
    for (std::ofstream* f : {&trace_samples, &trace_up, &trace_down, &trace_pub}) {
      f->flush();
      if (!*f) spdlog::error("trace: write failed for a file of --trace-csv {}", options.trace_csv);
      f->close();
    }
  }
  spdlog::info("stopped ({}) at plant time {:.3f} s", sum.stopped_by, sum.duration_s);
}

// ---------------------------------------------------------------------------------------------

PlantApp::PlantApp(const PlantAppConfig& config, mqtt::Transport& transport, RunOptions options)
    : impl_(std::make_unique<Impl>(config, transport, std::move(options))) {}

PlantApp::~PlantApp() = default;

Summary PlantApp::Run() {
  try {
    return impl_->Run();
  } catch (...) {
    // The transport's handlers point into this object: stop it before anything unwinds.
    impl_->transport.Stop(StatusMessage(impl_->config, proto::Status::State::kOffline),
                          std::chrono::milliseconds(2000));
    throw;
  }
}

void PlantApp::RequestStop() { impl_->RequestStop(); }

}  // namespace aemc::plant_app
