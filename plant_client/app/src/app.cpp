// aemc-plant on the plant SDK's core: the simulated plant (mass or rotary, its sensors and
// clock steps), the impairment links, the traces and the summary are a layer over
// plant_sdk::PlantCore, which schedules every event on plant time; this file paces it on the
// steady clock and records how late each event was handled.
#include "aemc/plant_app/app.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <deque>
#include <fstream>
#include <iomanip>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <utility>
#include <vector>

#include "aemc/loop/plant_station.h"
#include "aemc/plant/link.h"
#include "aemc/plant/mass.h"
#include "aemc/plant/rng.h"
#include "aemc/plant/rotary.h"
#include "aemc/plant_sdk/plant_core.h"
#include "aemc/plant_sdk/rate_limiter.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/topics.h"
#include "plant_side.h"

namespace aemc::plant_app {

namespace {

using Clock = std::chrono::steady_clock;
using plant_sdk::kNeverUs;
constexpr std::int64_t kNever = kNeverUs;
// Longest look-ahead of the rotary edge prediction [us of plant time]: the loop wakes at least
// this often while the plant runs without other events.
constexpr std::int64_t kRotaryLookaheadUs = 100'000;
// Lateness histogram: 100 us bins up to 1 s, then one overflow bin.
constexpr std::int64_t kLateBinNs = 100'000;
constexpr std::size_t kLateBins = 10'000;
// Bounds of the loops (every loop is bounded in count).
constexpr int kMaxEdgesPerAdvance = 1'000'000;
constexpr std::size_t kMaxIntervals = 4'000'000;

using plant_sdk::RateLimiter;
using plant_sdk::UplinkItem;
std::string Suffix(std::uint64_t suppressed) { return RateLimiter::Suffix(suppressed); }

std::ofstream OpenTrace(const std::string& file) {
  std::ofstream f(file, std::ios::out | std::ios::trunc);
  if (!f) throw std::invalid_argument("--trace-csv: cannot write \"" + file + "\"");
  f.precision(10);
  return f;
}

}  // namespace

// The simulated plant is the core's hooks: its samples and encoder edges are events of the
// core, the links are its impairment boundary, its counters feed the summary.
struct PlantApp::Impl final : plant_sdk::CoreHooks {
  Impl(const PlantAppConfig& c, mqtt::Transport& t, RunOptions o);

  Summary Run();
  void RequestStop() { inbox.RequestStop(); }

  // ---- the pacing: plant time <-> wall time ----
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

  // ---- plant_sdk::CoreHooks ----
  std::int64_t NextSampleUs() const override;
  void TakeSample(std::int64_t t) override { HandleMassSample(t); }
  std::int64_t NextModelEventUs(std::int64_t limit) const override;
  void AdvanceTo(std::int64_t t) override { AdvancePlantTo(t); }
  void AfterAdvance(std::int64_t t) override {
    const std::vector<double>& u = core->station().input();
    u_in_force = u[0];
    for (std::size_t k = 0; k < u.size() && k < sum.u_max_abs.size(); ++k) {
      sum.u_max_abs[k] = std::max(sum.u_max_abs[k], std::abs(u[k]));
    }
    CheckChange(t);
  }
  void OnDue(std::int64_t t, const char* what) override { NoteLateness(t, what); }
  bool OnOtherMessage(const mqtt::Message& m, std::int64_t t) override;
  void OnCommandDelivered(const loop::Command& c, std::int64_t t, plant::SubmitResult r) override;
  void OnUplinkDelivered(const UplinkItem& u) override;
  void OnPublished(const UplinkItem& u, mqtt::PublishResult r, bool from_offline) override;
  void OnKept(const UplinkItem& u) override;
  void OnKeptDropped(const UplinkItem& u) override;

  // The impairment links as the core's boundary (with their drop counts and traces).
  struct AppLink final : plant_sdk::LinkModel {
    AppLink(Impl* a, bool up) : app(a), uplink(up) {}
    std::vector<std::int64_t> Submit(std::int64_t t, std::uint64_t seq, int ch) override;
    Impl* app;
    bool uplink;
  };

  void HandleTarget(const mqtt::Message& m, std::int64_t t);
  void HandleMassSample(std::int64_t t);
  void AdvancePlantTo(std::int64_t t);
  void CheckChange(std::int64_t t);
  bool CheckValidity(std::uint64_t seq, std::int64_t clock_us, const char* where);
  // y: the sensor's reading, one value per row (a multi-row sensor: several).
  void OnSample(std::int64_t t, const control::VecY& y, double p, double v,
                std::optional<std::uint32_t> ticks, int ch = 0);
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
  void TracePublish(const UplinkItem& u, const char* result) {
    if (tracing) {
      trace_pub << u.seq << ',' << u.copy << ',' << u.t_us << ',' << u.stamp_us << ',' << result
                << '\n';
    }
  }

  PlantAppConfig config;
  mqtt::Transport& transport;
  RunOptions options;
  proto::Topics topics;
  std::string cmd_topic, target_topic;
  std::int64_t off;  // plant clock - plant time

  std::optional<plant::MassPlant> mass;
  std::optional<plant::RotaryPlant> rotary;
  std::optional<plant::LinearPlant> linear;
  plant::Link uplink;
  plant::Link downlink;
  AppLink uplink_model{this, true};
  AppLink downlink_model{this, false};
  std::optional<PlantModels> model;
  // The plant half of the loop: command buffer, echo and seq (the station), the command
  // intake, the publishing and the offline buffer, driving the model above.
  std::optional<plant_sdk::PlantCore> core;
  plant::Rng sampling_rng;
  // Config `sensors`: each sensor's random streams, uplink and next sample time (aemc-sim's).
  struct SensorRun {
    plant::Rng noise;
    plant::Rng sampling;
    plant::Link link;
    std::int64_t next_us;
  };
  std::vector<SensorRun> sensor_runs;

  plant_sdk::Inbox inbox;  // shared with the transport's thread

  // Loop state (loop thread only).
  Clock::time_point start;
  std::int64_t end_us = kNever;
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

// A sensor's readings (one per row) as the measurement's y.
control::VecY Readings(const std::vector<double>& y) {
  return Eigen::Map<const control::VecY>(y.data(), static_cast<Eigen::Index>(y.size()));
}

plant_sdk::CoreConfig CoreOf(const PlantAppConfig& c) {
  c.Validate();
  plant_sdk::CoreConfig k;
  k.plant_id = c.plant_id;
  k.topic_prefix = c.topic_prefix;
  k.limits.ny = 1;
  k.limits.nu = c.kind == PlantKind::kMatrices ? c.matrices.nu() : 1;
  k.limits.max_horizon = std::max<std::size_t>(1, c.command_buffer.max_horizon);
  k.station.buffer = c.command_buffer;
  k.station.clock_offset_us = c.plant_clock_offset_us;
  k.offline_buffer = c.broker.offline_buffer;
  k.offline_flush_wait_s = c.broker.offline_flush_wait_s;
  k.broker_uri = c.broker.uri;
  k.reject_log_interval_s = c.reject_log_interval_s;
  return k;
}

}  // namespace

PlantApp::Impl::Impl(const PlantAppConfig& c, mqtt::Transport& t, RunOptions o)
    : config(c),
      transport(t),
      options(std::move(o)),
      topics(c.topic_prefix),
      cmd_topic(topics.cmd(c.plant_id)),
      target_topic(topics.target(c.plant_id)),
      off(c.plant_clock_offset_us),
      uplink(Seeded(c.uplink, c.seed, plant::RunComponent::kUplink)),
      downlink(Seeded(c.downlink, c.seed, plant::RunComponent::kDownlink)),
      sampling_rng(plant::run_component_seed(c.seed, plant::RunComponent::kSampling) ^
                   c.sampling.seed),
      late_hist(kLateBins + 1, 0),
      limiter(c.reject_log_interval_s) {
  const plant_sdk::CoreConfig core_config = CoreOf(c);
  if (c.kind == PlantKind::kMass) {
    plant::MassPlantConfig m = c.mass;
    m.seed = plant::run_component_seed(c.seed, plant::RunComponent::kMass) ^ m.seed;
    mass.emplace(m);
  } else if (c.kind == PlantKind::kMatrices) {
    plant::LinearPlantConfig m = c.matrices;
    m.seed = plant::run_component_seed(c.seed, plant::RunComponent::kMass) ^ m.seed;
    linear.emplace(m);
    sum.u_max_abs.assign(static_cast<std::size_t>(m.nu()), 0.0);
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
  model.emplace(mass ? &*mass : nullptr, rotary ? &*rotary : nullptr, linear ? &*linear : nullptr);
  core.emplace(core_config, &*model, transport, this, &downlink_model, &uplink_model);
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
  sum.commands.rejected = core->intake().rejected();
}

// ---------------------------------------------------------------------------------------------
// Scheduling: the plant's own events, for the core

std::int64_t PlantApp::Impl::NextSampleUs() const {
  if (!mass && !linear) return kNever;
  return sensor_runs.empty() ? next_sample_us : sensor_runs[NextSensor()].next_us;
}

std::int64_t PlantApp::Impl::NextModelEventUs(std::int64_t limit) const {
  if (!rotary) return kNever;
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
  if (linear) {
    linear->advance_to(t);
    return;
  }
  for (int i = 0; i < kMaxEdgesPerAdvance; ++i) {
    const auto ev = rotary->next_event(t);
    if (!ev) return;
    NoteLateness(ev->t_us, "encoder event");
    const plant::RotaryState st = rotary->true_state();
    OnSample(ev->t_us, control::VecY::Constant(1, ev->y_rad), st.theta_rad, st.omega_rad_s,
             ev->raw_counter);
  }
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
  const plant::AppliedCommand& a = core->station().applied();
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
    core->station().StepClock(d);
    off += d;
    // The buffer's times moved with the clock (real-time meaning kept): so do the expiries the
    // validity check compares with.
    for (auto& e : expiry_by_seq) e.second += d;
    spdlog::warn("clock step (--clock-step): plant clock {:+.6f} s at plant time {:.6f} s",
                 static_cast<double>(d) * 1e-6, static_cast<double>(t) * 1e-6);
  }
  core->Advance(t);
  if (!sensor_runs.empty()) {
    // As aemc-sim: the force in force at t, the true state at t, the sensor's own noise.
    const std::size_t i = NextSensor();
    SensorRun& sr = sensor_runs[i];
    const plant::SensorSpec& sp = config.sensors[i];
    if (linear) {
      // "matrices": the trace's position and velocity columns are x[0] and x[1].
      const std::vector<double>& x = linear->state();
      const std::vector<double> y = plant::sensor_readings(sp, x, sr.noise);
      OnSample(t, Readings(y), x[0], x.size() > 1 ? x[1] : 0.0, std::nullopt, static_cast<int>(i));
    } else {
      const plant::MassState st = mass->true_state();
      const std::vector<double> y = plant::sensor_readings(sp, st.p_m, st.v_m_s, sr.noise);
      OnSample(t, Readings(y), st.p_m, st.v_m_s, std::nullopt, static_cast<int>(i));
    }
    sr.next_us = t + plant::sensor_interval_us(sp, sr.sampling);
    return;
  }
  const double y = mass->sample(t);
  const plant::MassState st = mass->true_state();
  OnSample(t, control::VecY::Constant(1, y), st.p_m, st.v_m_s, std::nullopt);
  std::int64_t dt = config.sampling.period_us;
  if (config.sampling.jitter_us > 0) {
    dt += static_cast<std::int64_t>(sampling_rng.uniform01() *
                                    static_cast<double>(config.sampling.jitter_us));
  }
  next_sample_us = t + dt;
}

void PlantApp::Impl::OnSample(std::int64_t t, const control::VecY& yv, double p, double v,
                              std::optional<std::uint32_t> ticks, int ch) {
  const double y = yv(0);  // the trace and the summary: the sensor's first row
  ++sum.samples;
  if (!sensor_runs.empty()) ++sum.channels[static_cast<std::size_t>(ch)].samples;
  // Stamped, encoded and sent through the (channel's) uplink by the core.
  const loop::Measurement lm = core->Sample(
      t, yv, ch, ticks ? std::optional<std::uint64_t>(*ticks) : std::optional<std::uint64_t>());
  const std::uint64_t seq = lm.seq;
  const plant::AppliedCommand& a = core->station().applied();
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
// The links and the network side's accounting (the core publishes, keeps and flushes)

std::vector<std::int64_t> PlantApp::Impl::AppLink::Submit(std::int64_t t, std::uint64_t seq,
                                                          int ch) {
  plant::Link* link = &app->downlink;
  if (uplink) {
    link = app->sensor_runs.empty() ? &app->uplink
                                    : &app->sensor_runs[static_cast<std::size_t>(ch)].link;
  }
  const plant::Deliveries d = link->submit(t, seq);
  if (uplink) {
    app->HarvestLink(*link, app->sum.uplink, app->tracing ? &app->trace_up : nullptr,
                     app->ChannelUplink(ch));
  } else {
    app->HarvestLink(*link, app->sum.downlink, app->tracing ? &app->trace_down : nullptr);
  }
  return std::vector<std::int64_t>(d.begin(), d.end());
}

bool PlantApp::Impl::OnOtherMessage(const mqtt::Message& m, std::int64_t t) {
  const auto pt = topics.parse(m.topic);
  if (!pt || pt->plant_id != config.plant_id || pt->kind != proto::TopicKind::kTarget) {
    // Cannot happen with the two subscriptions made; the intake counts it as wrong_topic if a
    // broker delivers it anyway.
    return false;
  }
  HandleTarget(m, t);
  return true;
}

void PlantApp::Impl::OnCommandDelivered(const loop::Command& c, std::int64_t t,
                                        plant::SubmitResult r) {
  ++sum.downlink.delivered;
  if (r == plant::SubmitResult::kAccepted) {
    const std::int64_t ref = c.apply_at_us != 0 ? c.apply_at_us : t + off;
    expiry_by_seq[c.seq] = ref + c.valid_us;
  }
}

void PlantApp::Impl::OnUplinkDelivered(const UplinkItem& u) {
  ++sum.uplink.delivered;
  if (LinkSummary* c = ChannelUplink(u.ch)) ++c->delivered;
}

void PlantApp::Impl::OnPublished(const UplinkItem& u, mqtt::PublishResult r, bool from_offline) {
  TracePublish(u, mqtt::to_string(r));
  if (r == mqtt::PublishResult::kOk) {
    ++sum.published;
    if (from_offline) ++sum.uplink.offline_sent;
    if (u.copy == 1) ++sum.published_duplicates;
    if (!sensor_runs.empty()) {
      ChannelSummary& c = sum.channels[static_cast<std::size_t>(u.ch)];
      ++c.published;
      if (from_offline) ++c.uplink.offline_sent;
      if (u.copy == 1) ++c.published_duplicates;
    }
    if (published_stamps.size() < kMaxIntervals) published_stamps.push_back(u.stamp_us);
    return;
  }
  ++sum.uplink.dropped[mqtt::to_string(r)];
  ++sum.uplink.dropped_total;
  if (LinkSummary* c = ChannelUplink(u.ch)) {
    ++c->dropped[mqtt::to_string(r)];
    ++c->dropped_total;
  }
}

void PlantApp::Impl::OnKept(const UplinkItem& u) {
  ++sum.uplink.offline_buffered;
  if (LinkSummary* c = ChannelUplink(u.ch)) ++c->offline_buffered;
}

void PlantApp::Impl::OnKeptDropped(const UplinkItem& u) {
  TracePublish(u, "not_connected");
  ++sum.uplink.dropped["not_connected"];
  ++sum.uplink.dropped_total;
  if (LinkSummary* c = ChannelUplink(u.ch)) {
    ++c->dropped["not_connected"];
    ++c->dropped_total;
  }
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

// ---------------------------------------------------------------------------------------------
// Console, logs, the run

void PlantApp::Impl::WriteStatusLine() {
  std::ostream& os = *options.console;
  console_used = true;
  const double t = static_cast<double>(core->last_us()) * 1e-6;
  os << "\r[aemc-plant] t " << std::fixed << std::setprecision(2) << t << " s  ";
  if (!rotary) {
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
     << "  rej " << core->intake().rejected_total() << "  fallback "
     << (!had_command  ? "waiting"
         : in_fallback ? "YES"
                       : "no")
     << "  overruns " << sum.pacing.overruns << "   " << std::defaultfloat << std::flush;
}

void PlantApp::Impl::LogCounters() {
  const plant::CommandBufferCounters& b = core->station().counters();
  spdlog::info(
      "t {:.1f} s: samples {}, published {}, uplink dropped {}, commands received {} "
      "rejected {} accepted {} stale {} expired {}, downlink dropped {}, fallbacks {}, "
      "overruns {}",
      static_cast<double>(core->last_us()) * 1e-6, sum.samples, sum.published,
      sum.uplink.dropped_total, core->intake().received(), core->intake().rejected_total(),
      b.accepted, b.stale, b.expired, sum.downlink.dropped_total, b.fallbacks, sum.pacing.overruns);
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
  inbox.Attach(transport);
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
  prev_applied = core->station().applied();
  core->Advance(0);  // the safe command until the first command
  std::string stopped_by = "stop";
  std::int64_t t_final = 0;
  std::deque<plant_sdk::Inbound> arrived;
  while (true) {
    const bool stop_now = inbox.Drain(arrived);
    for (plant_sdk::Inbound& in : arrived) {
      const std::int64_t t = PlantTimeOf(in.at);
      core->Receive(std::move(in), t);
    }
    arrived.clear();
    const std::int64_t now = PlantNow();
    if (stop_now) {
      t_final = std::min(now, end_us);
      break;
    }
    core->Tick(std::min(now, end_us));
    if (now >= end_us) {
      stopped_by = "duration";
      t_final = end_us;
      break;
    }
    Housekeeping(Clock::now());
    Clock::time_point deadline = next_housekeeping;
    const std::int64_t t_next = std::min(core->NextEventUs(end_us), end_us);
    if (t_next != kNever) deadline = std::min(deadline, WallOf(t_next));
    inbox.WaitUntil(deadline);
  }
  sum.stopped_by = stopped_by;
  sum.wall_s = std::chrono::duration<double>(Clock::now() - start).count();
  Finish(std::max(t_final, core->last_us()));
  sum.connect_error = transport.last_connect_error();
  return sum;
}

void PlantApp::Impl::Finish(std::int64_t t_final) {
  // Stop first: the retained offline status goes out at once, the files after.
  transport.Stop(StatusMessage(config, proto::Status::State::kOffline),
                 std::chrono::milliseconds(2000));
  sum.inbox_overflow = inbox.overflow();
  sum.connects = core->counters().connects;
  sum.connection_losses = core->counters().connection_losses;
  if (console_used) {
    WriteStatusLine();
    *options.console << "\n" << std::flush;
  }
  sum.duration_s = static_cast<double>(t_final) * 1e-6;
  if (linear) {
    linear->advance_to(t_final);
    sum.final_state = linear->state();
  }
  if (in_fallback) sum.fallback.total_s += static_cast<double>(t_final - fallback_since) * 1e-6;
  if (!had_command) sum.fallback.waiting_s = sum.duration_s;
  sum.fallback.at_end = core->station().applied().fallback;
  const std::deque<UplinkItem> kept = core->TakeOffline();
  const std::vector<UplinkItem> pending = core->TakePendingUplink();
  sum.uplink.pending_at_end = pending.size();
  sum.uplink.offline_at_end = kept.size();
  for (const UplinkItem& u : kept) {
    if (LinkSummary* c = ChannelUplink(u.ch)) ++c->offline_at_end;
    TracePublish(u, "kept");
  }
  for (const UplinkItem& u : pending) {
    if (LinkSummary* c = ChannelUplink(u.ch)) ++c->pending_at_end;
    TracePublish(u, "not_sent");
  }
  sum.downlink.pending_at_end = core->pending_downlink();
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
  const plant::CommandBufferCounters& b = core->station().counters();
  sum.commands.accepted = b.accepted;
  sum.commands.stale = b.stale;
  sum.commands.invalid = b.invalid;
  sum.commands.expired = b.expired;
  sum.commands.superseded = b.superseded;
  sum.commands.overflow = b.overflow;
  sum.commands.late_applied = b.late_applied;
  sum.commands.horizon_steps_used = b.horizon_steps_used;
  sum.fallback.count = b.fallbacks;
  const plant_sdk::CommandIntake& in = core->intake();
  sum.commands.received = in.received();
  sum.commands.decoded = in.decoded();
  sum.commands.rejected = in.rejected();
  sum.commands.rejected_total = in.rejected_total();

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
