// Shared pieces of the server tests: a configuration builder and a deterministic plant side of
// the loop (own clock, constant delays, the real plant station).
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <functional>
#include <limits>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <queue>
#include <string>
#include <vector>

#include "aemc/loop/plant_station.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/loop_messages.h"
#include "aemc/server/config.h"
#include "aemc/server/engine.h"

namespace aemc::server::testing {

/// One mass plant (Table II model, modest bandwidths) declared as `id`; on-measurement
/// execution, stamp timing. Tests edit the JSON before parsing.
inline nlohmann::json PlantJson(const std::string& id = "p1") {
  nlohmann::json j = nlohmann::json::parse(R"({
    "controller": {
      "model": {"kind": "mass", "mass_kg": 50.0},
      "eso": {"kind": "static", "eigenvalues_rad_s": [-2.5, -3.0, -3.5]},
      "control": {"eigenvalues_rad_s": [-0.8, -1.0], "u_min": [-200.0], "u_max": [200.0]},
      "reference": {"v_max": 0.5, "a_max": 0.2},
      "interval": {"min_interval_s": 1e-4, "max_interval_s": 2.0}
    },
    "timing": {"mode": "stamp"},
    "execution": {"mode": "on_measurement"},
    "command": {"valid_us": 300000, "apply_margin_us": 20000, "horizon_steps": 0},
    "max_payload_bytes": 1024
  })");
  j["id"] = id;
  return j;
}

inline nlohmann::json ConfigJson(const std::vector<std::string>& ids = {"p1"}) {
  nlohmann::json j = {
      {"server_id", "s1"},  {"topic_prefix", "aemc/v1"},  {"workers", 2},
      {"state_rate_hz", 0}, {"counters_log_period_s", 0}, {"plants", nlohmann::json::array()}};
  for (const auto& id : ids) {
    j["plants"].push_back(PlantJson(id));
  }
  return j;
}

inline ServerConfig Config(const nlohmann::json& j = ConfigJson()) { return ParseServerConfig(j); }

/// The message ParseServerConfig refuses `j` with, or "(accepted)".
inline std::string ErrorOf(const nlohmann::json& j) {
  try {
    ParseServerConfig(j);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "(accepted)";
}

/// A measurement payload: seq, stamp t_us, output y, no echo.
inline std::string MeasPayload(std::uint64_t seq, std::int64_t t_us, double y = 0.0) {
  proto::Meas m;
  m.seq = seq;
  m.t_us = t_us;
  m.y = {y};
  return proto::encode(m);
}

/// The timing of a plant on its own clock: plant time = server time + clock_offset_us;
/// measurements every period, reaching the server after uplink_us; commands reach the plant
/// downlink_us after they are sent. The plant half is the real one, a loop::PlantStation (its
/// command buffer: apply at max(arrival, apply_at_us), apply_at 0 on arrival, horizon steps,
/// expiry to the safe command, stale seqs dropped; its echo and its seq), with no model: the
/// measured output is the field `y`.
class LoopSim {
 public:
  std::int64_t clock_offset_us = -3000000;  // plant clock 3 s behind the server's
  std::int64_t uplink_us = 400000;
  std::int64_t downlink_us = 430000;  // 0.83 s round trip, as Table II
  std::int64_t period_us = 40000;
  std::int64_t t0_plant_us = 7000000;
  double y = 0.0;  // the measured output (tests set it)

  struct Sample {
    std::string payload;
    std::uint64_t seq = 0;
    std::int64_t t_us = 0;     // plant clock
    std::int64_t recv_us = 0;  // server clock
  };

  LoopSim() : station_(StationConfig(), nullptr) {}

  /// The next measurement, with the echo of the command in force at its sample.
  Sample Next() {
    Sample s;
    s.t_us = t0_plant_us + static_cast<std::int64_t>(station_.next_seq()) * period_us;
    s.recv_us = s.t_us - clock_offset_us + uplink_us;
    // The commands that have reached the plant by then, in their order of arrival.
    while (!in_flight_.empty() && in_flight_.top().arrival_us <= s.t_us) {
      station_.OnCommand(in_flight_.top().cmd, in_flight_.top().arrival_us);
      in_flight_.pop();
    }
    const loop::Measurement m = station_.Sample(s.t_us, control::VecY::Constant(1, y));
    s.seq = m.seq;
    s.payload = proto::encode(proto::ToWire(m));
    return s;
  }

  /// A command the server published (decoded): it reaches the plant downlink_us later.
  void OnCommand(const proto::Cmd& c) {
    InFlight f;
    f.arrival_us = c.t_us + downlink_us + clock_offset_us;
    f.order = order_++;
    proto::ToLoop(c, &f.cmd);
    in_flight_.push(std::move(f));
  }

  /// The command that last took effect (still named after it ran out of validity, when the
  /// plant is on its safe command and echoes nothing).
  std::optional<proto::Applied> applied() const {
    const plant::AppliedCommand& a = station_.applied();
    if (!a.has_command) return std::nullopt;
    return proto::Applied{a.seq, a.t_us};
  }
  std::uint64_t seq() const { return station_.next_seq() - 1; }
  /// Commands dropped, or still in flight and certain to be dropped, because their seq is not
  /// above the highest the plant accepted.
  std::uint64_t stale() const {
    std::uint64_t n = station_.counters().stale;
    const plant::CommandBuffer& b = station_.buffer();
    if (!b.has_accepted()) return n;
    auto q = in_flight_;
    for (; !q.empty(); q.pop()) n += q.top().cmd.seq <= b.highest_seq() ? 1 : 0;
    return n;
  }
  const loop::PlantStation& station() const { return station_; }

 private:
  struct InFlight {
    std::int64_t arrival_us = 0;  // plant clock
    std::uint64_t order = 0;
    loop::Command cmd;
    bool operator>(const InFlight& o) const {
      return arrival_us != o.arrival_us ? arrival_us > o.arrival_us : order > o.order;
    }
  };
  // Host time is the plant clock (offset 0); one output, one input, the safe command 0.
  static loop::StationConfig StationConfig() {
    loop::StationConfig c;
    c.buffer.nu = 1;
    return c;
  }
  loop::PlantStation station_;
  std::priority_queue<InFlight, std::vector<InFlight>, std::greater<InFlight>> in_flight_;
  std::uint64_t order_ = 0;
};

/// An engine and a simulated plant, closing the loop through the encoded commands; the timed
/// work (Tick) as the worker runs it, and the checkpoints published on the way.
struct EngineLoop {
  explicit EngineLoop(const ServerConfig& c, std::uint64_t first_seq = 1)
      : config(c), engine(std::make_unique<Engine>(c, 0, first_seq)) {}

  /// The server process restarts: a new engine (sessions from scratch) on the same plant.
  void RestartServer(std::int64_t now_us, std::uint64_t first_seq) {
    engine = std::make_unique<Engine>(config, now_us, first_seq);
  }

  std::vector<Publication> Deliver(const LoopSim::Sample& s) {
    return Inject("aemc/v1/plant/p1/meas", s.payload, s.recv_us);
  }

  std::vector<Publication> Inject(const std::string& topic, const std::string& payload,
                                  std::int64_t now_us, bool retained = false) {
    out.Clear();
    engine->Handle(topic, payload, now_us, now_us, retained, &out);
    Take(out);
    return std::vector<Publication>(out.begin(), out.end());
  }

  std::vector<Publication> Step() { return Deliver(sim.Next()); }

  /// One sample delivered, then the timed work due at its arrival.
  void StepAndTick() {
    const LoopSim::Sample s = sim.Next();
    Deliver(s);
    out.Clear();
    engine->Tick(s.recv_us, &out);
    Take(out);
  }

  template <typename Publications>
  void Take(const Publications& published) {
    for (const Publication& p : published) {
      engine->OnPublished(p, true);
      if (p.kind == Publication::Kind::kCheckpoint) {
        checkpoints.push_back(p.message);
        at_checkpoint.emplace_back(session().next_command_seq(), session().unit().last_stamp_us());
      }
      if (p.kind != Publication::Kind::kCommand) continue;
      auto c = proto::decode_cmd(p.message.payload, proto::Limits{});
      ASSERT_TRUE(c.ok()) << p.message.payload;
      sim.OnCommand(c.value());
      cmds.push_back(c.value());
    }
  }

  PlantSession& session() { return engine->session(0); }

  ServerConfig config;
  std::unique_ptr<Engine> engine;
  LoopSim sim;
  std::vector<proto::Cmd> cmds;
  std::vector<mqtt::Message> checkpoints;
  /// The session's next command seq and newest stamp when each checkpoint was made.
  std::vector<std::pair<std::uint64_t, std::int64_t>> at_checkpoint;
  Outbox out;  // reused, as the server's worker does
};

}  // namespace aemc::server::testing
