// Shared pieces of the loop-core tests: the Table II mass design, a noise-free double
// integrator behind loop::PlantModel, and a closed loop with constant link delays.
#pragma once

#include <cstdint>
#include <deque>
#include <functional>
#include <optional>
#include <vector>

#include "aemc/loop/plant_station.h"
#include "aemc/loop/server_loop.h"

namespace aemc::loop::testing {

/// The 50 kg mass with the modest bandwidths the server tests use (observer -2.5, -3, -3.5
/// rad/s; control -0.8, -1 rad/s), exact ZOH, on-measurement execution.
inline LoopConfig MassLoopConfig() {
  LoopConfig c;
  c.controller.model = control::MakeMassModel(50.0);
  c.controller.eso.eigenvalues_rad_s = {{-2.5, 0.0}, {-3.0, 0.0}, {-3.5, 0.0}};
  c.controller.law.eigenvalues_rad_s = {{-0.8, 0.0}, {-1.0, 0.0}};
  c.controller.law.u_min = control::VecU::Constant(1, -200.0);
  c.controller.law.u_max = control::VecU::Constant(1, 200.0);
  c.controller.reference = control::ReferenceLimits{0.5, 0.2};
  c.controller.interval.min_interval_s = 1e-4;
  c.controller.interval.max_interval_s = 2.0;
  c.command.valid_us = 300000;
  c.command.apply_margin_us = 20000;
  return c;
}

/// An operator target: position r [m], the configured limits.
inline Target PositionTarget(double r) {
  Target t;
  t.r = r;
  return t;
}

/// m x'' = u, integrated exactly under a piecewise-constant force (no noise).
class DoubleIntegrator final : public PlantModel {
 public:
  explicit DoubleIntegrator(double mass_kg, double p0 = 0.0) : m_(mass_kg), p_(p0) {}
  void AdvanceTo(std::int64_t t_us) override {
    if (t_us <= t_us_) return;
    const double h = static_cast<double>(t_us - t_us_) * 1e-6;
    const double a = u_ / m_;
    p_ += v_ * h + 0.5 * a * h * h;
    v_ += a * h;
    t_us_ = t_us;
  }
  void SetInput(const std::vector<double>& u) override {
    u_ = u.empty() ? 0.0 : u[0];
    ++inputs_;
  }
  double position() const { return p_; }
  double velocity() const { return v_; }
  std::uint64_t inputs() const { return inputs_; }

 private:
  double m_;
  double p_ = 0.0, v_ = 0.0, u_ = 0.0;
  std::int64_t t_us_ = 0;
  std::uint64_t inputs_ = 0;
};

/// Server, links and plant in one deterministic loop on the server's time axis (host time of
/// the station = server time; the plant clock is offset from it). Constant delays.
struct ClosedLoop {
  explicit ClosedLoop(const LoopConfig& c, std::int64_t plant_clock_offset_us = -3000000)
      : server(c), plant(50.0), station(StationFor(c, plant_clock_offset_us), &plant) {}

  static StationConfig StationFor(const LoopConfig& c, std::int64_t offset) {
    StationConfig s;
    s.buffer.nu = 1;
    s.buffer.max_horizon = control::kMaxHorizon;
    s.clock_offset_us = offset;
    if (c.controller.safe_command.size() > 0) s.buffer.safe_u = {c.controller.safe_command(0)};
    return s;
  }

  /// Runs until server time end_us: a sample every period_us, each reaching the server after
  /// uplink_us, each command the plant after downlink_us.
  void RunUntil(std::int64_t end_us) {
    while (true) {
      std::int64_t t = next_sample_us;
      if (!up.empty()) t = std::min(t, up.front().first);
      if (!down.empty()) t = std::min(t, down.front().first);
      if (t > end_us) break;
      if (!down.empty() && down.front().first == t) {
        station.OnCommand(down.front().second, t);
        down.pop_front();
      } else if (!up.empty() && up.front().first == t && before_server &&
                 !before_server(up.front().second, t)) {
        up.pop_front();  // the server is down: the sample is lost
      } else if (!up.empty() && up.front().first == t) {
        Command c;
        const MeasResult r = server.OnMeasurement(up.front().second, t, t, &c);
        up.pop_front();
        if (!r.accepted()) ++rejected;
        if (on_result) on_result(r);
        if (r.command) {
          ++commands;
          sent.push_back(c);
          if (not_sent_next_commands > 0) {
            // The host could not send it (a broker outage) and says so.
            --not_sent_next_commands;
            server.OnCommandNotSent(c.seq);
          } else if (drop_next_commands > 0) {
            --drop_next_commands;
          } else {
            down.emplace_back(t + downlink_us, c);
          }
        }
      } else {
        Measurement m = station.Sample(t, control::VecY::Constant(1, plant.position()));
        if (tamper) tamper(&m);
        up.emplace_back(t + uplink_us, m);
        next_sample_us += period_us;
      }
      now_us = t;
    }
  }

  ServerLoop server;
  DoubleIntegrator plant;
  PlantStation station;
  std::int64_t period_us = 40000;
  std::int64_t uplink_us = 400000;
  std::int64_t downlink_us = 430000;
  std::int64_t next_sample_us = 1000000;
  std::int64_t now_us = 0;
  int drop_next_commands = 0;      // lost on the way, unknown to the server
  int not_sent_next_commands = 0;  // never sent, and the server is told
  std::function<void(Measurement*)> tamper;         // changes a sample before it is sent
  std::function<void(const MeasResult&)> on_result;  // sees every server verdict
  // Sees each sample as it reaches the server (at server time t); false: lost (server down).
  std::function<bool(const Measurement&, std::int64_t)> before_server;
  std::vector<Command> sent;                          // every command the server produced
  std::uint64_t commands = 0;
  std::uint64_t rejected = 0;
  std::deque<std::pair<std::int64_t, Measurement>> up;  // constant delays keep FIFO order
  std::deque<std::pair<std::int64_t, Command>> down;
};

}  // namespace aemc::loop::testing
