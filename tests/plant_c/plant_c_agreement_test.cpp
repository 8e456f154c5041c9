// The C API against the C++ station it wraps: random command streams (valid, stale, late,
// expired, horizons longer than kept, malformed payloads, clock steps) through the C driver
// (plant_c_driver.c, compiled as C) and through loop::PlantStation with the protocol codec
// directly; every call must give the same status, buffer result, command in force, echo, next
// event and measurement payload, and the same counters at the end.
#include <gtest/gtest.h>

#include <cstdint>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "aemc/loop/plant_station.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/loop_messages.h"
#include "command_stream.h"
#include "plant_c_driver.h"

namespace aemc {
namespace {

struct Case {
  std::size_t nu = 1, ny = 1, max_horizon = 4, max_pending = 4;
  plant::EndOfHorizon rule = plant::EndOfHorizon::kRamp;
  std::int64_t ramp_us = 2000;
  std::int64_t offset_us = 1'000'000;
};

std::string ConfigJson(const Case& c) {
  std::string safe = "[";
  for (std::size_t i = 0; i < c.nu; ++i)
    safe += (i ? "," : "") + std::to_string(0.25 * double(i) - 0.5);
  safe += "]";
  return "{\"command_buffer\": {\"nu\": " + std::to_string(c.nu) +
         ", \"max_horizon\": " + std::to_string(c.max_horizon) +
         ", \"max_pending\": " + std::to_string(c.max_pending) + ", \"safe_u\": " + safe +
         ", \"end_of_horizon\": \"" + plant::to_string(c.rule) +
         "\", \"ramp_us\": " + std::to_string(c.ramp_us) + "}, \"ny\": " + std::to_string(c.ny) +
         ", \"plant_clock_offset_us\": " + std::to_string(c.offset_us) + "}";
}

// The same events through the C++ station and codec.
std::vector<drive_output> Reference(const Case& c, const std::vector<drive_event>& events,
                                    plant::CommandBufferCounters* counters) {
  loop::StationConfig sc;
  sc.buffer.nu = c.nu;
  sc.buffer.max_horizon = c.max_horizon;
  sc.buffer.max_pending = c.max_pending;
  for (std::size_t i = 0; i < c.nu; ++i) sc.buffer.safe_u.push_back(0.25 * double(i) - 0.5);
  sc.buffer.end_of_horizon = c.rule;
  sc.buffer.ramp_us = c.ramp_us;
  sc.clock_offset_us = c.offset_us;
  loop::PlantStation st(sc, nullptr);
  proto::Limits limits;
  limits.nu = c.nu;
  limits.ny = c.ny;
  limits.max_horizon = std::max<std::size_t>(1, c.max_horizon);
  std::vector<drive_output> out(events.size());
  for (std::size_t i = 0; i < events.size(); ++i) {
    const drive_event& e = events[i];
    drive_output& o = out[i];
    std::memset(&o, 0, sizeof o);
    o.result = -1;
    o.status = AEMC_OK;
    if (e.kind == DRIVE_COMMAND_PAYLOAD) {
      auto r = proto::decode_cmd(std::string_view(e.payload, e.len), limits);
      if (r.ok()) {
        o.result = static_cast<int>(st.OnCommand(proto::ToLoop(r.value()), e.t_us));
      } else {
        o.status = AEMC_ERR_DECODE;
      }
    } else if (e.kind == DRIVE_U_NOW) {
      st.Advance(e.t_us);
      for (std::size_t k = 0; k < c.nu; ++k) o.u[k] = st.input()[k];
    } else if (e.kind == DRIVE_SAMPLE) {
      control::VecY y(static_cast<Eigen::Index>(c.ny));
      for (std::size_t k = 0; k < c.ny; ++k) y[static_cast<Eigen::Index>(k)] = e.y[k];
      const std::string p = proto::encode(proto::ToWire(st.Sample(e.t_us, y)));
      std::memcpy(o.meas, p.c_str(), p.size() + 1);
    } else {
      st.StepClock(e.t_us);
    }
    const plant::AppliedCommand& a = st.applied();
    o.applied = aemc_applied{a.has_command ? 1 : 0, a.fallback ? 1 : 0, a.seq,     a.t_us,
                             a.horizon_index,       a.end_step,         a.since_us};
    o.next_event_us = st.NextEventUs();
  }
  *counters = st.counters();
  return out;
}

TEST(PlantCAgreement, RandomStreamsGiveWhatTheCppStationGives) {
  std::mt19937_64 pick(7);
  const plant::EndOfHorizon rules[] = {plant::EndOfHorizon::kHold, plant::EndOfHorizon::kRamp,
                                       plant::EndOfHorizon::kSafe};
  std::uint64_t accepted = 0, stale = 0, expired = 0, decode = 0, fallbacks = 0, horizon = 0;
  for (std::uint64_t seed = 1; seed <= 24; ++seed) {
    Case c;
    c.nu = 1 + pick() % 3;
    c.ny = 1 + pick() % 4;
    c.max_horizon = pick() % 9;
    c.max_pending = 1 + pick() % 4;
    c.rule = rules[pick() % 3];
    c.ramp_us = static_cast<std::int64_t>(pick() % 6000);
    const Stream s = MakeStream({c.nu, c.ny, c.max_horizon, c.offset_us}, seed, 400);
    std::vector<drive_output> got(s.events.size());
    aemc_counters gc{};
    ASSERT_EQ(
        drive_station(ConfigJson(c).c_str(), s.events.data(), s.events.size(), got.data(), &gc), 0)
        << aemc_last_error();
    plant::CommandBufferCounters wc;
    const std::vector<drive_output> want = Reference(c, s.events, &wc);
    for (std::size_t i = 0; i < s.events.size(); ++i) {
      SCOPED_TRACE("seed " + std::to_string(seed) + " event " + std::to_string(i));
      const drive_output& g = got[i];
      const drive_output& w = want[i];
      ASSERT_EQ(g.status, w.status);
      ASSERT_EQ(g.result, w.result);
      for (std::size_t k = 0; k < c.nu; ++k) ASSERT_EQ(g.u[k], w.u[k]);
      ASSERT_STREQ(g.meas, w.meas);
      ASSERT_EQ(g.next_event_us, w.next_event_us);
      ASSERT_EQ(g.applied.has_command, w.applied.has_command);
      ASSERT_EQ(g.applied.fallback, w.applied.fallback);
      ASSERT_EQ(g.applied.seq, w.applied.seq);
      ASSERT_EQ(g.applied.t_us, w.applied.t_us);
      ASSERT_EQ(g.applied.horizon_index, w.applied.horizon_index);
      ASSERT_EQ(g.applied.end_step, w.applied.end_step);
      ASSERT_EQ(g.applied.since_us, w.applied.since_us);
      if (g.status == AEMC_ERR_DECODE) ++decode;
    }
    EXPECT_EQ(gc.accepted, wc.accepted);
    EXPECT_EQ(gc.stale, wc.stale);
    EXPECT_EQ(gc.invalid, wc.invalid);
    EXPECT_EQ(gc.expired, wc.expired);
    EXPECT_EQ(gc.superseded, wc.superseded);
    EXPECT_EQ(gc.overflow, wc.overflow);
    EXPECT_EQ(gc.late_applied, wc.late_applied);
    EXPECT_EQ(gc.fallbacks, wc.fallbacks);
    EXPECT_EQ(gc.horizon_steps_used, wc.horizon_steps_used);
    EXPECT_EQ(gc.horizon_ends, wc.horizon_ends);
    accepted += wc.accepted;
    stale += wc.stale;
    expired += wc.expired;
    fallbacks += wc.fallbacks;
    horizon += wc.horizon_steps_used;
  }
  // The streams reach every outcome the comparison is about.
  EXPECT_GT(accepted, 100u);
  EXPECT_GT(stale, 10u);
  EXPECT_GT(expired, 10u);
  EXPECT_GT(decode, 10u);
  EXPECT_GT(fallbacks, 10u);
  EXPECT_GT(horizon, 10u);
}

}  // namespace
}  // namespace aemc
