// Shared pieces of the server tests: a configuration builder and a deterministic plant model
// of the loop's timing (own clock, constant delays, the plant-side apply rule).
#pragma once

#include <algorithm>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "aemc/proto/codec.h"
#include "aemc/server/config.h"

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

/// The timing of a plant on its own clock: plant time = server time + clock_offset_us;
/// measurements every period, reaching the server after uplink_us; commands reach the plant
/// downlink_us after they are sent and take effect at max(arrival, apply_at_us) (apply_at 0:
/// on arrival), the highest seq that has taken effect being in force and echoed. Like the
/// plant's command buffer, a command whose seq is not above every seq accepted before is
/// dropped as stale (counted).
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

  /// The next measurement, with the echo of the command in force at its sample.
  Sample Next() {
    Sample s;
    s.seq = ++seq_;
    s.t_us = t0_plant_us + static_cast<std::int64_t>(s.seq) * period_us;
    s.recv_us = s.t_us - clock_offset_us + uplink_us;
    UpdateApplied(s.t_us);
    proto::Meas m;
    m.seq = s.seq;
    m.t_us = s.t_us;
    m.y = {y};
    if (applied_) m.applied = applied_;
    s.payload = proto::encode(m);
    return s;
  }

  /// A command the server published (decoded).
  void OnCommand(const proto::Cmd& c) {
    if (c.seq <= highest_accepted_) {
      ++stale_;
      return;
    }
    highest_accepted_ = c.seq;
    const std::int64_t arrival = c.t_us + downlink_us + clock_offset_us;
    pending_.push_back({c.seq, c.apply_at_us > 0 ? std::max(arrival, c.apply_at_us) : arrival});
  }

  const std::optional<proto::Applied>& applied() const { return applied_; }
  std::uint64_t seq() const { return seq_; }
  /// Commands dropped because their seq was not above the highest accepted.
  std::uint64_t stale() const { return stale_; }

 private:
  void UpdateApplied(std::int64_t t_us) {
    for (auto it = pending_.begin(); it != pending_.end();) {
      if (it->second <= t_us) {
        if (!applied_ || it->first > applied_->seq)
          applied_ = proto::Applied{it->first, it->second};
        it = pending_.erase(it);
      } else {
        ++it;
      }
    }
  }
  std::uint64_t seq_ = 0;
  std::uint64_t highest_accepted_ = 0;
  std::uint64_t stale_ = 0;
  std::optional<proto::Applied> applied_;
  std::vector<std::pair<std::uint64_t, std::int64_t>> pending_;  // seq, effect time
};

}  // namespace aemc::server::testing
