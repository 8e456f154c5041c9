// Event-driven simulation: plant sampling, uplink and downlink impairments, controller, and
// the plant side of the loop as a loop::PlantStation; metrics from the true state against the
// reference profile.
#include "aemc/sim/runner.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <map>
#include <optional>
#include <ostream>
#include <queue>

#include "aemc/loop/plant_station.h"
#include "aemc/plant/linear.h"
#include "aemc/plant/link.h"
#include "aemc/plant/mass.h"
#include "aemc/plant/rotary.h"

namespace aemc::sim {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

enum class EvKind { kSample, kMeasArrive, kCmdArrive, kTick, kTarget };

struct Event {
  std::int64_t t_us;
  std::uint64_t order;  // FIFO among equal times: determinism
  EvKind kind;
  std::size_t index;    // into the packet store or target list
  bool operator>(const Event& o) const {
    return t_us != o.t_us ? t_us > o.t_us : order > o.order;
  }
};

struct Stats {
  double sum = 0, sum2 = 0, max_abs = 0;
  std::uint64_t n = 0;
  void Add(double e) {
    sum += e;
    sum2 += e * e;
    max_abs = std::max(max_abs, std::abs(e));
    ++n;
  }
  double Rms() const { return n ? std::sqrt(sum2 / static_cast<double>(n)) : kNaN; }
};

// The mass as the station's model: integrated to each change of the force.
class MassModel : public loop::PlantModel {
 public:
  explicit MassModel(plant::MassPlant& p) : p_(p) {}
  void AdvanceTo(std::int64_t t_us) override { p_.advance_to(t_us); }
  void SetInput(const std::vector<double>& u) override { p_.set_force(u[0]); }

 private:
  plant::MassPlant& p_;
};

// The "matrices" plant as the station's model: integrated to each change of the input.
class LinearModel : public loop::PlantModel {
 public:
  explicit LinearModel(plant::LinearPlant* p) : p_(p) {}
  void AdvanceTo(std::int64_t t_us) override {
    if (p_ != nullptr) p_->advance_to(t_us);
  }
  void SetInput(const std::vector<double>& u) override {
    if (p_ != nullptr) p_->set_input(u);
  }

 private:
  plant::LinearPlant* p_;
};

// The rotary plant as the station's model. The run loop integrates it itself, encoder event by
// encoder event, and stops it at every station event (NextEventUs()), so the plant is already
// at the station's time whenever the station calls; the torque then acts from that exact
// instant (at an edge: the eq. 22 synchronisation).
class RotaryModel : public loop::PlantModel {
 public:
  explicit RotaryModel(plant::RotaryPlant& p) : p_(p) {}
  void AdvanceTo(std::int64_t) override {}
  void SetInput(const std::vector<double>& u) override { p_.set_torque(u[0]); }

 private:
  plant::RotaryPlant& p_;
};

}  // namespace

nlohmann::json Summary::ToJson() const {
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  nlohmann::json j = {
      {"scenario", scenario},
      {"controller", controller},
      {"seed", seed},
      {"duration_s", duration_s},
      {"tracking_rms", num(tracking_rms)},
      {"tracking_max", num(tracking_max)},
      {"estimation_rms", num(estimation_rms)},
      {"estimation_rms_ratio", num(estimation_rms_ratio)},
      {"settling_time_s", num(settling_time_s)},
      {"stable", stable},
      {"samples", samples},
      {"uplink", {{"submitted", uplink_submitted}, {"dropped", uplink_dropped}}},
      {"downlink", {{"submitted", downlink_submitted}, {"dropped", downlink_dropped}}},
      {"commands", {{"sent", commands_sent}, {"applied", commands_applied}, {"stale", stale},
                    {"expired", expired}, {"fallbacks", fallbacks},
                    {"horizon_steps_used", horizon_steps_used}, {"late_applied", late_applied}}},
      {"loop_delay_s", loop_delay_s},
      {"T_i", {{"mean_s", num(Ti_mean_s)}, {"std_s", num(Ti_std_s)}, {"min_s", num(Ti_min_s)},
               {"max_s", num(Ti_max_s)}, {"p99_s", num(Ti_p99_s)}}},
  };
  nlohmann::json c = nlohmann::json::object();
  for (const auto& [k, v] : controller_counters) c[k] = v;
  j["controller_counters"] = c;
  if (!axes.empty()) {
    nlohmann::json ax = nlohmann::json::array();
    for (const AxisSummary& a : axes) {
      ax.push_back({{"tracking_rms", num(a.tracking_rms)},
                    {"tracking_max", num(a.tracking_max)},
                    {"u_min", a.u_min},
                    {"u_max", a.u_max},
                    {"u_max_abs", a.u_max_abs},
                    {"limit_samples", a.limit_samples}});
    }
    j["axes"] = ax;
    j["commands_outside_limits"] = commands_outside_limits;
    j["inputs_outside_limits"] = inputs_outside_limits;
  }
  if (multi_sensor) {
    j["rate_estimation_rms"] = num(rate_estimation_rms);
    nlohmann::json chs = nlohmann::json::array();
    for (const auto& cc : channel_counters) {
      nlohmann::json o = nlohmann::json::object();
      for (const auto& [k, v] : cc) o[k] = v;
      chs.push_back(o);
    }
    j["channel_counters"] = chs;
  }
  return j;
}

RunResult Run(const Scenario& s, const std::string& controller_name, const RunOptions& opt) {
  RunResult res;
  Summary& sum = res.summary;
  sum.scenario = s.name;
  sum.controller = controller_name;
  sum.seed = opt.seed;
  sum.duration_s = s.duration_s;

  auto ctl = MakeController(controller_name, s);
  // mass or matrices: sampled, over the simulated network; rotary: encoder edges, no network.
  const bool mass = s.plant != PlantKind::kRotary;
  const bool linear = s.plant == PlantKind::kMatrices;
  plant::MassPlantConfig mc = s.mass;
  mc.seed = plant::run_component_seed(opt.seed, plant::RunComponent::kMass) ^ s.mass.seed;
  plant::RotaryPlantConfig rc = s.rotary;
  rc.seed = plant::run_component_seed(opt.seed, plant::RunComponent::kRotary) ^ s.rotary.seed;
  plant::LinkConfig up = s.uplink, down = s.downlink;
  up.seed = plant::run_component_seed(opt.seed, plant::RunComponent::kUplink) ^ s.uplink.seed;
  down.seed = plant::run_component_seed(opt.seed, plant::RunComponent::kDownlink) ^ s.downlink.seed;
  up.trace = down.trace = false;
  plant::MassPlant mass_plant(mc);
  std::optional<plant::LinearPlant> linear_plant;
  if (linear) {
    plant::LinearPlantConfig lc = s.matrices;
    lc.seed = plant::run_component_seed(opt.seed, plant::RunComponent::kMass) ^ s.matrices.seed;
    linear_plant.emplace(lc);
  }
  plant::RotaryPlant rotary_plant(rc);
  plant::Link uplink(up), downlink(down);
  plant::Rng sampling_rng(plant::run_component_seed(opt.seed, plant::RunComponent::kSampling) ^
                          s.sampling_seed);

  // Several sensors: each its own noise, sampling jitter and uplink, seeded from the run's
  // components and the sensor's index (derive_seed), so one seed gives one realisation.
  struct SensorRun {
    plant::Rng noise;
    plant::Rng sampling;
    plant::Link link;
  };
  std::vector<SensorRun> sensors;
  for (std::size_t i = 0; i < s.sensors.size(); ++i) {
    plant::SensorStreams st = plant::sensor_streams(opt.seed, s.sensors[i], i);
    plant::LinkConfig lc = s.sensors[i].uplink;
    lc.seed = st.uplink_seed;
    lc.trace = false;
    sensors.push_back(SensorRun{st.noise, st.sampling, plant::Link(lc)});
  }
  std::vector<std::size_t> meas_link;  // per stored packet: its sensor's link (multi-sensor)

  const std::int64_t off = s.plant_clock_offset_us;  // plant clock = sim clock + off
  MassModel mass_model(mass_plant);
  RotaryModel rotary_model(rotary_plant);
  LinearModel linear_model(linear_plant ? &*linear_plant : nullptr);
  loop::StationConfig station_config;
  station_config.buffer = s.command_buffer;
  station_config.buffer.nu = linear ? static_cast<std::size_t>(s.matrices.nu()) : 1;
  station_config.clock_offset_us = off;
  loop::PlantStation station(station_config, linear ? static_cast<loop::PlantModel*>(&linear_model)
                                             : mass ? static_cast<loop::PlantModel*>(&mass_model)
                                                    : &rotary_model);
  const std::int64_t end_us = static_cast<std::int64_t>(std::llround(s.duration_s * 1e6));

  std::priority_queue<Event, std::vector<Event>, std::greater<Event>> q;
  std::uint64_t order = 0;
  std::vector<MeasPacket> meas_store;
  std::vector<CmdPacket> cmd_store;
  auto push = [&](std::int64_t t, EvKind k, std::size_t i) { q.push(Event{t, order++, k, i}); };

  // Reference the metrics are taken against: the same profile the controllers plan.
  control::ReferenceGenerator ref(control::ReferenceLimits{s.design.v_max, s.design.a_max});
  const double y0 = linear ? linear_plant->output(s.performance_rows[0])
                    : mass ? s.mass.p0_m
                           : s.rotary.theta0_rad;
  // "matrices": one reference per axis (performance row), the input limits, per-axis metrics.
  const control::ReferenceLimits ref_limits{s.design.v_max, s.design.a_max};
  std::vector<control::ReferenceGenerator> axis_ref;
  std::vector<Stats> axis_track;
  sum.axes.resize(s.performance_rows.size());
  for (std::size_t a = 0; a < s.performance_rows.size(); ++a) {
    axis_ref.emplace_back(ref_limits);
    axis_ref.back().Reset(0, linear_plant->output(s.performance_rows[a]));
    axis_track.emplace_back();
  }
  if (linear) {
    sum.axes.resize(static_cast<std::size_t>(s.matrices.nu()));
    for (std::size_t k = 0; k < sum.axes.size(); ++k) {
      sum.axes[k].u_min = s.controller.law.u_min(static_cast<Eigen::Index>(k));
      sum.axes[k].u_max = s.controller.law.u_max(static_cast<Eigen::Index>(k));
    }
  }
  auto outside_limits = [&](const CmdPacket& c) {
    auto out = [&](Eigen::Index k, double v) {
      return !(v >= sum.axes[static_cast<std::size_t>(k)].u_min - 1e-9 &&
               v <= sum.axes[static_cast<std::size_t>(k)].u_max + 1e-9);
    };
    if (c.u.size() != static_cast<Eigen::Index>(sum.axes.size())) return true;
    for (Eigen::Index k = 0; k < c.u.size(); ++k) {
      if (out(k, c.u(k))) return true;
      for (Eigen::Index h = 0; h < c.horizon.cols(); ++h) {
        if (out(k, c.horizon(k, h))) return true;
      }
    }
    return false;
  };
  ref.Reset(0, mass ? y0 : 0.0);
  double target = mass ? y0 : 0.0;
  for (std::size_t i = 0; i < s.targets.size(); ++i) {
    push(static_cast<std::int64_t>(std::llround(s.targets[i].t_s * 1e6)), EvKind::kTarget, i);
  }
  if (mass && s.sensors.empty()) push(0, EvKind::kSample, 0);
  for (std::size_t i = 0; i < s.sensors.size(); ++i)
    push(s.sensors[i].phase_us, EvKind::kSample, i);
  const std::int64_t period_us =
      static_cast<std::int64_t>(std::llround(s.server.period_s * 1e6));
  if (s.server.periodic) push(period_us, EvKind::kTick, 0);

  // Truth at each sample, for the estimation error at the estimate's stamp.
  std::map<std::uint64_t, double> truth_at_seq;
  std::map<std::uint64_t, double> rate_at_seq;  // multi-sensor: the velocity estimate too
  Stats est_rate;
  std::vector<std::int64_t> delivered_stamps;
  std::vector<bool> delivered_seen;
  double last_change_s = 0.0;
  bool first_step_seen = false;
  double step_start_s = 0, step_target = 0, step_size = 0, settled_since = kNaN;
  Stats track, est;
  std::uint64_t cmds_sent = 0;
  bool finite = true;

  auto send_command = [&](const std::optional<CmdPacket>& c, std::int64_t t_sim) {
    if (!c) return;
    ++cmds_sent;
    if (linear && outside_limits(*c)) ++sum.commands_outside_limits;
    if (!mass) {  // rotary: no network, the command arrives and acts at the tick (eq. 22)
      station.OnCommand(*c, t_sim);
      return;
    }
    const std::size_t i = cmd_store.size();
    cmd_store.push_back(*c);
    for (std::int64_t t : downlink.submit(t_sim, c->seq)) push(t, EvKind::kCmdArrive, i);
  };

  auto record = [&](std::int64_t t_sim, std::uint64_t seq, double y_meas, double y_true,
                    double rate_true, double u, bool fallback) {
    const double t_s = static_cast<double>(t_sim) * 1e-6;
    truth_at_seq[seq] = y_true;
    const control::ReferenceSample r = ref.At(t_sim);
    const bool vel = s.target_mode == control::TargetMode::kVelocity;
    const double e = vel ? rate_true - r.v : y_true - r.p;
    if (!std::isfinite(y_true) || std::abs(y_true) > 1e9) finite = false;
    const bool settled_window = t_s >= last_change_s + s.metrics.settle_after_s;
    if (settled_window) track.Add(e);
    // Settling of the first step: the last entry into the band that it never leaves.
    if (first_step_seen) {
      const double band = s.metrics.settling_band * (step_size > 0 ? step_size : 1.0);
      const double dev = std::abs((vel ? rate_true : y_true) - step_target);
      if (dev <= band) {
        if (std::isnan(settled_since)) settled_since = t_s;
      } else {
        settled_since = kNaN;
      }
    }
    const Belief b = ctl->belief();
    TraceRow row;
    row.t_s = t_s;
    row.seq = seq;
    row.y_true = y_true;
    row.rate_true = rate_true;
    row.y_meas = y_meas;
    row.reference = vel ? r.v : r.p;
    row.target = target;
    row.u = u;
    row.fallback = fallback;
    row.has_estimate = b.has_estimate;
    row.T_i_s = b.last_interval_s;
    if (b.has_estimate) {
      row.est_stamp_s = static_cast<double>(b.stamp_us - off) * 1e-6;
      row.est_position = b.position;
      row.est_rate = b.rate;
      row.est_disturbance = b.disturbance;
      auto it = truth_at_seq.find(b.meas_seq);
      row.est_error = it != truth_at_seq.end() ? b.position - it->second : kNaN;
      if (settled_window && std::isfinite(row.est_error) && controller_name != "fixed-emc") {
        est.Add(row.est_error);
      }
      if (!s.sensors.empty()) {
        auto rt = rate_at_seq.find(b.meas_seq);
        if (settled_window && rt != rate_at_seq.end() && controller_name != "fixed-emc") {
          est_rate.Add(b.rate - rt->second);
        }
      }
    }
    if (!b.eso_eigs.empty()) {
      row.eso_eig_re = b.eso_eigs[0].real();
      row.eso_eig_im = b.eso_eigs[0].imag();
    }
    if (!b.ctl_eigs.empty()) {
      row.ctl_eig_re = b.ctl_eigs[0].real();
      row.ctl_eig_im = b.ctl_eigs[0].imag();
    }
    if (opt.keep_trace) res.trace.push_back(row);
    ++sum.samples;
  };

  auto wall0 = std::chrono::steady_clock::now();
  auto wall_last = wall0;
  std::int64_t now = 0;
  while (now <= end_us) {
    // Next event: the queue, or a change of the command in force (the station's own events:
    // a pending command taking effect, a horizon step, an expiry), or the plant's own encoder
    // events (rotary).
    std::int64_t t_next = q.empty() ? end_us + 1 : q.top().t_us;
    const std::int64_t station_next = station.NextEventUs();
    if (mass) {
      if (station_next < t_next && station_next >= now) {
        now = station_next;
        station.Advance(now);
        continue;
      }
    } else {
      const std::int64_t limit = std::min({t_next, end_us, station_next});
      const auto ev = rotary_plant.next_event(limit);
      if (ev) {
        now = ev->t_us;
        const plant::RotaryState st = rotary_plant.true_state();
        MeasPacket m = station.SampleTicks(now, ev->raw_counter,
                                           control::VecY::Constant(1, ev->y_rad));
        // No network and no clock of its own beyond the encoder timer: the paper's rotary
        // controller gets no echo (commands act at the tick that answered them).
        m.has_applied = false;
        delivered_stamps.push_back(static_cast<std::int64_t>(std::llround(ev->t_s * 1e6)));
        record(now, m.seq, ev->y_rad, st.theta_rad, st.omega_rad_s, st.torque_Nm,
               station.applied().fallback);
        send_command(ctl->OnMeasurement(m, now), now);
        continue;
      }
      if (station_next <= limit && station_next < t_next && station_next >= now) {
        now = station_next;  // the plant stopped there: e.g. an expiry between two edges
        station.Advance(now);
        continue;
      }
    }
    if (q.empty() || q.top().t_us > end_us) break;
    const Event e = q.top();
    q.pop();
    now = e.t_us;
    switch (e.kind) {
      case EvKind::kSample: {
        if (!s.sensors.empty()) {
          const SensorSpec& sp = s.sensors[e.index];
          SensorRun& sr = sensors[e.index];
          station.Advance(now);
          const double u = station.input()[0];
          double y = 0.0, p_true = 0.0, v_true = kNaN;
          std::vector<double> ys;  // one per row of the sensor (a multi-row one: several)
          if (linear) {
            linear_plant->advance_to(now);
            const std::vector<double>& x = linear_plant->state();
            ys = plant::sensor_readings(sp, x, sr.noise);
            p_true = linear_plant->output(s.performance_rows[0]);
            const bool settled =
                static_cast<double>(now) * 1e-6 >= last_change_s + s.metrics.settle_after_s;
            for (std::size_t a = 0; a < axis_ref.size(); ++a) {
              const double err =
                  linear_plant->output(s.performance_rows[a]) - axis_ref[a].At(now).p;
              if (settled) axis_track[a].Add(err);
            }
            const std::vector<double>& ui = station.input();
            for (std::size_t k = 0; k < sum.axes.size() && k < ui.size(); ++k) {
              AxisSummary& ax = sum.axes[k];
              ax.u_max_abs = std::max(ax.u_max_abs, std::abs(ui[k]));
              if (ui[k] <= ax.u_min + 1e-9 || ui[k] >= ax.u_max - 1e-9) ++ax.limit_samples;
              if (ui[k] < ax.u_min - 1e-9 || ui[k] > ax.u_max + 1e-9) ++sum.inputs_outside_limits;
            }
          } else {
            mass_plant.advance_to(now);
            const plant::MassState st = mass_plant.true_state();
            ys = plant::sensor_readings(sp, st.p_m, st.v_m_s, sr.noise);
            p_true = st.p_m;
            v_true = st.v_m_s;
          }
          y = ys[0];
          const MeasPacket m = station.Sample(now,
                                              control::VecY(Eigen::Map<const control::VecY>(
                                                  ys.data(), static_cast<Eigen::Index>(ys.size()))),
                                              static_cast<int>(e.index));
          const std::size_t i = meas_store.size();
          meas_store.push_back(m);
          delivered_seen.push_back(false);
          if (!linear) rate_at_seq[m.seq] = v_true;
          for (std::int64_t t : sr.link.submit(now, m.seq)) push(t, EvKind::kMeasArrive, i);
          record(now, m.seq, y, p_true, v_true, u, station.applied().fallback);
          push(now + plant::sensor_interval_us(sp, sr.sampling), EvKind::kSample, e.index);
          break;
        }
        station.Advance(now);  // the force in force at the sample, then the sensor
        const double u = station.input()[0];
        const double y = mass_plant.sample(now);
        const plant::MassState st = mass_plant.true_state();
        const MeasPacket m = station.Sample(now, control::VecY::Constant(1, y));
        const std::size_t i = meas_store.size();
        meas_store.push_back(m);
        delivered_seen.push_back(false);
        for (std::int64_t t : uplink.submit(now, m.seq)) push(t, EvKind::kMeasArrive, i);
        record(now, m.seq, y, st.p_m, st.v_m_s, u, station.applied().fallback);
        std::int64_t dt = s.sample_period_us;
        if (s.sample_jitter_us > 0) {
          dt += static_cast<std::int64_t>(sampling_rng.uniform01() *
                                          static_cast<double>(s.sample_jitter_us));
        }
        push(now + dt, EvKind::kSample, 0);
        break;
      }
      case EvKind::kMeasArrive: {
        const MeasPacket& m = meas_store[e.index];
        if (!delivered_seen[e.index]) {
          delivered_seen[e.index] = true;
          delivered_stamps.push_back(m.t_us - off);
        }
        send_command(ctl->OnMeasurement(m, now), now);
        break;
      }
      case EvKind::kCmdArrive:
        station.OnCommand(cmd_store[e.index], now);
        break;
      case EvKind::kTick:
        send_command(ctl->OnTick(now), now);
        push(now + period_us, EvKind::kTick, 0);
        break;
      case EvKind::kTarget: {
        const TargetStep& ts = s.targets[e.index];
        ref.SetTarget(now, ts.r, s.target_mode);
        if (linear) {
          const std::vector<double> rr = ts.r_axes.empty() ? std::vector<double>{ts.r} : ts.r_axes;
          for (std::size_t a = 0; a < axis_ref.size() && a < rr.size(); ++a)
            axis_ref[a].SetTarget(now, rr[a], s.target_mode);
          ctl->SetTargetAxes(rr, now);
        } else {
          ctl->SetTarget(ts.r, now);
        }
        last_change_s = static_cast<double>(now) * 1e-6;
        if (!first_step_seen) {
          first_step_seen = true;
          step_start_s = last_change_s;
          step_size = std::abs(ts.r - target);
          step_target = ts.r;
        }
        target = ts.r;
        break;
      }
    }
    if (opt.progress) {
      const auto w = std::chrono::steady_clock::now();
      if (w - wall_last > std::chrono::seconds(1)) {
        wall_last = w;
        opt.progress(static_cast<double>(now) * 1e-6, s.duration_s);
      }
    }
  }

  for (std::size_t a = axis_track.size(); a < sum.axes.size(); ++a) {
    sum.axes[a].tracking_rms = sum.axes[a].tracking_max = kNaN;  // an input without an axis
  }
  for (std::size_t a = 0; a < axis_track.size(); ++a) {
    sum.axes[a].tracking_rms = axis_track[a].Rms();
    sum.axes[a].tracking_max = axis_track[a].n ? axis_track[a].max_abs : kNaN;
  }
  sum.tracking_rms = track.Rms();
  sum.tracking_max = track.n ? track.max_abs : kNaN;
  sum.estimation_rms = est.Rms();
  sum.estimation_rms_ratio = mass ? kNaN : sum.estimation_rms / s.rotary.encoder_step_rad;
  sum.settling_time_s = std::isnan(settled_since) ? kNaN : settled_since - step_start_s;
  sum.stable = finite && track.n > 0 && std::isfinite(sum.tracking_max) &&
               sum.tracking_max < s.metrics.divergence_limit;
  sum.uplink_submitted = uplink.counters().submitted;
  sum.uplink_dropped = uplink.counters().dropped;
  for (const SensorRun& sr : sensors) {
    sum.uplink_submitted += sr.link.counters().submitted;
    sum.uplink_dropped += sr.link.counters().dropped;
  }
  if (!s.sensors.empty()) {
    sum.multi_sensor = true;
    sum.rate_estimation_rms = est_rate.Rms();
    sum.channel_counters = ctl->channel_counters();
  }
  sum.downlink_submitted = downlink.counters().submitted;
  sum.downlink_dropped = downlink.counters().dropped;
  sum.commands_sent = cmds_sent;
  const auto& bcnt = station.counters();
  sum.commands_applied = bcnt.accepted - bcnt.superseded - bcnt.overflow;
  sum.stale = bcnt.stale;
  sum.expired = bcnt.expired;
  sum.fallbacks = bcnt.fallbacks;
  sum.horizon_steps_used = bcnt.horizon_steps_used;
  sum.late_applied = bcnt.late_applied;
  sum.loop_delay_s = ctl->belief().loop_delay_s;
  sum.controller_counters = ctl->counters();
  std::sort(delivered_stamps.begin(), delivered_stamps.end());
  std::vector<double> Ti;
  for (std::size_t i = 1; i < delivered_stamps.size(); ++i) {
    Ti.push_back(static_cast<double>(delivered_stamps[i] - delivered_stamps[i - 1]) * 1e-6);
  }
  if (!Ti.empty()) {
    double m = 0, m2 = 0;
    for (double v : Ti) m += v;
    m /= static_cast<double>(Ti.size());
    for (double v : Ti) m2 += (v - m) * (v - m);
    sum.Ti_mean_s = m;
    sum.Ti_std_s = std::sqrt(m2 / static_cast<double>(Ti.size()));
    std::vector<double> sorted = Ti;
    std::sort(sorted.begin(), sorted.end());
    sum.Ti_min_s = sorted.front();
    sum.Ti_max_s = sorted.back();
    sum.Ti_p99_s = sorted[std::min(sorted.size() - 1,
                                   static_cast<std::size_t>(0.99 * static_cast<double>(sorted.size())))];
  }
  return res;
}

void WriteTraceCsv(std::ostream& os, const std::vector<TraceRow>& trace) {
  os << "t_s,seq,y_true,rate_true,y_meas,reference,target,u,fallback,has_estimate,est_stamp_s,"
        "est_position,est_rate,est_disturbance,est_error,T_i_s,eso_eig_re,eso_eig_im,"
        "ctl_eig_re,ctl_eig_im\n";
  os.precision(10);
  for (const TraceRow& r : trace) {
    os << r.t_s << ',' << r.seq << ',' << r.y_true << ',' << r.rate_true << ',' << r.y_meas
       << ',' << r.reference << ',' << r.target << ',' << r.u << ',' << (r.fallback ? 1 : 0)
       << ',' << (r.has_estimate ? 1 : 0) << ',' << r.est_stamp_s << ',' << r.est_position << ','
       << r.est_rate << ',' << r.est_disturbance << ',' << r.est_error << ',' << r.T_i_s << ','
       << r.eso_eig_re << ',' << r.eso_eig_im << ',' << r.ctl_eig_re << ',' << r.ctl_eig_im
       << '\n';
  }
}

}  // namespace aemc::sim
