// The server's model of the plant's command buffer (control::CommandHistory, inside the
// controller) equals the buffer (plant::CommandBuffer, inside loop::PlantStation) at every
// instant, on random command streams: late, lost, reordered, on arrival, with horizons and
// validity. The model learns only what the protocol tells it: the commands it sent and the
// echo in each measurement. The expected values are the buffer's own (the definition of what
// the plant does); the property holds wherever the samples have told the model, i.e. up to the
// newest echoed sample, when a sample falls between any two changes (a 10 ms event grid,
// samples in between).
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <random>
#include <sstream>
#include <vector>

#include "aemc/control/history.h"
#include "aemc/loop/plant_station.h"

namespace aemc::loop {
namespace {

constexpr std::int64_t kGrid = 10000;        // every time in a stream is a multiple of this
constexpr std::int64_t kOffset = 2'500'000;  // plant clock = host time + offset
constexpr double kSafe = -1.5;

struct Sent {
  Command cmd;
  std::int64_t send_us = 0;     // host time
  std::int64_t arrival_us = 0;  // host time; lost: never
  bool lost = false;
  std::int64_t planned_us = 0;  // the model's guess of its effect time (plant clock)
};

std::vector<Sent> RandomStream(std::mt19937_64& rng, int n) {
  auto pick = [&](int lo, int hi) { return std::uniform_int_distribution<int>(lo, hi)(rng); };
  auto chance = [&](double p) { return std::uniform_real_distribution<double>(0, 1)(rng) < p; };
  std::vector<Sent> out;
  std::int64_t t = 10 * kGrid;
  for (int k = 1; k <= n; ++k) {
    Sent s;
    t += kGrid * pick(1, 3);
    s.send_us = t;
    Command& c = s.cmd;
    c.seq = static_cast<std::uint64_t>(k);
    c.t_us = t;
    const bool on_arrival = chance(0.2);
    const std::int64_t nominal = kGrid * 5;  // what the server expects the downlink to take
    c.apply_at_us = on_arrival ? 0 : t + kOffset + nominal + kGrid * pick(0, 3);
    c.u = control::VecU::Constant(1, static_cast<double>(k));
    const int h = pick(0, 3) == 0 ? 0 : pick(1, 4);
    c.horizon.resize(1, h);
    for (int i = 0; i < h; ++i) c.horizon(0, i) = static_cast<double>(k) + 0.1 * (i + 1);
    c.horizon_dt_us = h > 0 ? kGrid * pick(1, 3) : 0;
    c.valid_us = kGrid * pick(2, 14);
    s.lost = chance(0.2);
    s.arrival_us = t + kGrid * pick(1, 10);  // late, early, reordered
    s.planned_us = on_arrival ? t + kOffset + nominal : c.apply_at_us;
    out.push_back(s);
  }
  return out;
}

control::CommandEntry ModelEntry(const Sent& s) {
  control::CommandEntry e;
  e.seq = s.cmd.seq;
  e.ref_us = s.planned_us;
  e.effect_us = s.planned_us;
  e.u = s.cmd.u;
  e.horizon = s.cmd.horizon;
  e.horizon_dt_us = s.cmd.horizon_dt_us;
  e.valid_us = s.cmd.valid_us;
  e.on_arrival = s.cmd.apply_at_us == 0;
  return e;
}

// The end-of-horizon rule, one value per side (the plant's and the server's enums).
struct Rule {
  plant::EndOfHorizon plant;
  control::EndOfHorizon model;
};
constexpr Rule kRules[] = {{plant::EndOfHorizon::kHold, control::EndOfHorizon::kHold},
                           {plant::EndOfHorizon::kRamp, control::EndOfHorizon::kRamp},
                           {plant::EndOfHorizon::kSafe, control::EndOfHorizon::kSafe}};

// Runs one stream; returns "" or a description of the first disagreement.
std::string RunStream(std::uint64_t seed, int n, const Rule& rule) {
  std::mt19937_64 rng(seed);
  const std::vector<Sent> stream = RandomStream(rng, n);
  // Ramp times from none to five 10 ms steps, mostly not a multiple of the horizon step.
  const std::int64_t ramp_us = 1000 * std::uniform_int_distribution<int>(0, 50)(rng);
  StationConfig sc;
  sc.buffer.nu = 1;
  sc.buffer.max_horizon = 8;
  sc.buffer.max_pending = 64;
  sc.buffer.safe_u = {kSafe};
  sc.buffer.end_of_horizon = rule.plant;
  sc.buffer.ramp_us = ramp_us;
  sc.clock_offset_us = kOffset;
  PlantStation station(sc, nullptr);
  control::CommandHistory model(256, 1);
  model.set_safe(control::VecU::Constant(1, kSafe));
  model.set_end_of_horizon(rule.model, ramp_us);

  const std::int64_t uplink = 3 * kGrid;  // an echo reaches the model this much later
  const std::int64_t end = stream.back().send_us + 40 * kGrid;
  struct Echo {
    std::int64_t at_us;  // host time it reaches the model
    Measurement m;
  };
  std::vector<Echo> echoes;
  std::size_t next_echo = 0, next_send = 0;
  std::vector<double> truth;  // buffer value at every half grid step, from host time 0
  std::vector<std::int64_t> truth_t;
  std::int64_t told_until = INT64_MIN;  // newest sample the model has the echo of (plant)
  for (std::int64_t t = 0; t <= end; t += kGrid / 2) {
    const bool on_grid = t % kGrid == 0;
    if (on_grid) {
      // Server side first at a grid instant: echoes that arrive, then commands sent.
      while (next_echo < echoes.size() && echoes[next_echo].at_us <= t) {
        const Measurement& m = echoes[next_echo++].m;
        if (m.has_applied) {
          model.Confirm(m.applied.seq, m.applied.t_us, m.t_us);
        } else {
          model.ConfirmNone(m.t_us);  // on the safe command: nothing in force
        }
        told_until = m.t_us;
      }
      while (next_send < stream.size() && stream[next_send].send_us == t) {
        model.Record(ModelEntry(stream[next_send++]));
      }
      // Plant side: arrivals at this instant, in seq order.
      for (const Sent& s : stream) {
        if (!s.lost && s.arrival_us == t) station.OnCommand(s.cmd, t);
      }
      station.Advance(t);
    } else {
      // A sample between grid instants: its echo reaches the model `uplink` later.
      const Measurement m = station.Sample(t, control::VecY::Constant(1, 0.0));
      echoes.push_back({t + uplink, m});
    }
    truth.push_back(station.input()[0]);
    truth_t.push_back(t);
    // Everything up to the newest sample the model has heard of must agree.
    for (std::size_t i = 0; i < truth.size(); ++i) {
      const std::int64_t tp = truth_t[i] + kOffset;
      if (tp > told_until) break;
      const double want = truth[i];
      const double got = model.At(tp)(0);
      if (got != want) {
        std::ostringstream os;
        os << "seed " << seed << ", rule " << plant::to_string(rule.plant) << ", ramp " << ramp_us
           << " us: at plant time " << tp << " (host " << truth_t[i] << ", checked at host " << t
           << ") the buffer applies " << want << " but the model says " << got << "\n";
        for (const Sent& s : stream) {
          os << "  seq " << s.cmd.seq << " send " << s.send_us << " arrive "
             << (s.lost ? -1 : s.arrival_us) << " apply_at " << s.cmd.apply_at_us - kOffset
             << " valid " << s.cmd.valid_us << " H " << s.cmd.horizon.cols() << " dt "
             << s.cmd.horizon_dt_us << "\n";
        }
        return os.str();
      }
    }
  }
  return "";
}

TEST(BufferModel, EqualsThePlantBufferAtEveryInstantOnRandomStreams) {
  // 1000 streams under each end-of-horizon rule (the same seeds: the same streams).
  for (const Rule& rule : kRules) {
    int failures = 0;
    for (std::uint64_t seed = 1; seed <= 1000; ++seed) {
      const std::string why = RunStream(seed, 40, rule);
      if (!why.empty()) {
        ADD_FAILURE() << why;
        if (++failures >= 3) break;
      }
    }
  }
}

}  // namespace
}  // namespace aemc::loop
