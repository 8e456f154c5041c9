// A two-input plant in one server session (issue 12, MIMO): config/server-2axis.json parses
// with a limit per input, the commands carry u of size 2, a target gives one reference per
// axis, bad input (a target or measurement of the wrong size, a limit list of the wrong
// length) is refused with the field named and counted, and the session closes the loop on
// the two-axis plant simulated here (exact ZOH of the configured model).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "aemc/control/discretize.h"
#include "aemc/loop/plant_station.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/controller_config.h"
#include "aemc/proto/loop_messages.h"
#include "aemc/server/config.h"
#include "aemc/server/engine.h"
#include "server_test_util.h"

namespace aemc::server {
namespace {

using nlohmann::json;

const char kMeas[] = "aemc/v1/plant/twoaxis1/meas";
const char kTarget[] = "aemc/v1/plant/twoaxis1/target";

json TwoAxisJson() { return proto::ReadJsonFile(AEMC_SOURCE_DIR "/config/server-2axis.json"); }
json TwoAxisFusedJson() {
  return proto::ReadJsonFile(AEMC_SOURCE_DIR "/config/server-2axis-fused.json");
}

using testing::ErrorOf;

TEST(TwoAxisConfig, ParsesWithALimitPerInput) {
  const ServerConfig c = ParseServerConfig(TwoAxisJson());
  const PlantConfig& p = c.plants.at(0);
  EXPECT_EQ(p.controller.model.nu, 2);
  EXPECT_EQ(p.controller.model.ny, 1);
  EXPECT_EQ(p.controller.model.F.rows(), 2);
  EXPECT_EQ(p.controller.channel_rows, (std::vector<int>{0}));
  EXPECT_EQ(p.controller.law.u_max(0), 8.0);
  EXPECT_EQ(p.controller.law.u_max(1), 4.0);
  EXPECT_EQ(p.controller.law.u_min(1), -4.0);
}

TEST(TwoAxisConfig, BadInputNamesTheField) {
  json j = TwoAxisJson();
  j["plants"][0]["controller"]["control"]["u_max"] = {8.0};
  EXPECT_NE(ErrorOf(j).find("plants[0].controller.control.u_max: must be an array of 2 numbers"),
            std::string::npos)
      << ErrorOf(j);
  j = TwoAxisJson();
  j["plants"][0]["controller"]["control"]["u_min"] = {-8.0, 5.0};
  EXPECT_NE(ErrorOf(j).find("u_min[1] = 5 > u_max[1] = 4"), std::string::npos) << ErrorOf(j);
  j = TwoAxisJson();
  j["plants"][0]["controller"]["model"]["F"] = {{1, 0, 0, 0, 0}};
  EXPECT_NE(ErrorOf(j).find("one performance output (row of F) per input"), std::string::npos)
      << ErrorOf(j);
  j = TwoAxisJson();
  j["plants"][0]["controller"]["control"]["eigenvalues_rad_s"] = {-1.0, -1.2};
  EXPECT_NE(ErrorOf(j).find("eigenvalues_rad_s: has 2 eigenvalues, expected 4"), std::string::npos)
      << ErrorOf(j);
}

struct TwoAxisLoop {
  TwoAxisLoop() : TwoAxisLoop(TwoAxisJson()) {}
  explicit TwoAxisLoop(const json& j) : config(ParseServerConfig(j)), engine(config, 0, 1) {
    limits.nu = 2;
  }

  std::uint64_t Counter(const char* name) {
    std::uint64_t v = 0;
    engine.session(0).counters().ForEach([&](const char* n, std::uint64_t c) {
      if (std::string(n) == name) v = c;
    });
    engine.session(0).ForEachChannelCounter([&](const std::string& n, std::uint64_t c) {
      if (n == name) v = c;
    });
    return v;
  }

  // Delivers channel ch's measurement y at plant time t (received at once); returns the
  // command it answered with, if any.
  std::optional<proto::Cmd> Deliver(std::int64_t t, std::uint32_t ch, std::vector<double> y) {
    proto::Meas m;
    m.seq = ++seq;
    m.t_us = t;
    m.ch = ch;
    m.y = std::move(y);
    return Inject(kMeas, proto::encode(m), t);
  }

  std::optional<proto::Cmd> Inject(const char* topic, const std::string& payload,
                                   std::int64_t now) {
    out.Clear();
    engine.Handle(topic, payload, now, now, false, &out);
    std::optional<proto::Cmd> cmd;
    for (const Publication& p : out) {
      engine.OnPublished(p, true);
      if (p.kind != Publication::Kind::kCommand) continue;
      auto c = proto::decode_cmd(p.message.payload, limits);
      EXPECT_TRUE(c.ok()) << p.message.payload;
      if (c.ok()) cmd = c.value();
    }
    return cmd;
  }

  // From 1 s on, once: the target of both axes (1 m, -0.5 m).
  void TargetsFrom1s(std::int64_t t) {
    if (target_sent || t < 1'000'000) return;
    proto::Target tg;
    tg.r = 1.0;
    tg.r_axes = std::vector<double>{1.0, -0.5};
    Inject(kTarget, proto::encode(tg), t);
    target_sent = true;
  }

  // Hands the station's measurement to the session and its command, if any, to the station.
  bool Close(loop::PlantStation* station, const loop::Measurement& m, std::int64_t t) {
    const auto c = Inject(kMeas, proto::encode(proto::ToWire(m)), t);
    if (!c) return false;
    EXPECT_EQ(c->u.size(), 2u);
    loop::Command lc;
    proto::ToLoop(*c, &lc);
    station->OnCommand(lc, t);
    return true;
  }

  ServerConfig config;
  Engine engine;
  proto::Limits limits;
  Outbox out;
  std::uint64_t seq = 0;
  bool target_sent = false;
};

// Bad input on a two-input plant: a target with the wrong number of axes and a measurement
// with two outputs on a one-row channel are each refused and counted once; the loop goes on.
TEST(TwoAxisSession, WrongSizesAreRefusedAndCounted) {
  TwoAxisLoop l;
  const auto c = l.Deliver(0, 0, {0.0});
  ASSERT_TRUE(c.has_value());
  EXPECT_EQ(c->u.size(), 2u);
  proto::Target t;
  t.r_axes = std::vector<double>{1.0, -0.5, 2.0};
  t.r = 1.0;
  l.Inject(kTarget, proto::encode(t), 10);
  EXPECT_EQ(l.Counter("targets_rejected"), 1u);
  EXPECT_EQ(l.Counter("targets_applied"), 0u);
  EXPECT_EQ(l.engine.session(0).unit().reference(1).target(), 0.0);
  EXPECT_FALSE(l.Deliver(20000, 0, {0.0, 1.0}).has_value());
  EXPECT_EQ(l.Counter("rejected_wrong_size"), 1u);
  t.r_axes = std::vector<double>{1.0, -0.5};
  l.Inject(kTarget, proto::encode(t), 30000);
  EXPECT_EQ(l.Counter("targets_applied"), 1u);
  EXPECT_EQ(l.engine.session(0).unit().reference(0).target(), 1.0);
  EXPECT_EQ(l.engine.session(0).unit().reference(1).target(), -0.5);
  EXPECT_TRUE(l.Deliver(50000, 0, {0.0}).has_value());
  EXPECT_EQ(l.Counter("ch0_processed"), 2u);
  EXPECT_FALSE(l.Deliver(60000, 1, {0.0}).has_value());
  EXPECT_EQ(l.Counter("rejected_unknown_channel"), 1u);
}

// The two-axis plant for loop::PlantStation (the real plant half: command buffer, echo, seq):
// exact ZOH of the configured model under the input in force; records the inputs it is given.
struct TwoAxisPlant : loop::PlantModel {
  explicit TwoAxisPlant(const control::EmbeddedModel& m)
      : model(m), x(control::VecX::Zero(m.n())), u(control::VecU::Zero(m.nu)) {}
  void AdvanceTo(std::int64_t t_us) override {
    if (t_us <= t) return;
    control::DiscreteModel dm;
    control::Discretize(model, static_cast<double>(t_us - t) * 1e-6, control::Discretization::kZoh,
                        &dm);
    x = (dm.Phi * x + dm.Gamma * u).eval();
    t = t_us;
  }
  void SetInput(const std::vector<double>& v) override {
    sizes_ok = sizes_ok && v.size() == 2;
    for (std::size_t i = 0; i < v.size() && i < 2; ++i) {
      u(static_cast<Eigen::Index>(i)) = v[i];
      worst[i] = std::max(worst[i], std::abs(v[i]));
    }
  }
  const control::EmbeddedModel& model;
  control::VecX x;
  control::VecU u;
  std::int64_t t = 0;
  double worst[2] = {0.0, 0.0};
  bool sizes_ok = true;
};

// The session closes the loop with the plant station: p1 at 20 Hz on ch 0, commands reaching the
// plant at once (apply on arrival, then scheduled once the echoes taught the server the delay);
// after 40 s both axes are at the targets the test sets (1 m, -0.5 m), every measurement processed,
// and no input ever exceeded its own limit (8 N, 4 N).
TEST(TwoAxisSession, TracksBothTargetsWithinPerInputLimits) {
  TwoAxisLoop l;
  const control::EmbeddedModel& model = l.config.plants[0].controller.model;
  TwoAxisPlant plant(model);
  loop::StationConfig sc;
  sc.buffer.nu = 2;
  loop::PlantStation station(sc, &plant);
  int commands = 0, published = 0;
  for (std::int64_t t = 0; t <= 40'000'000; t += 50'000) {
    l.TargetsFrom1s(t);
    station.Advance(t);
    const loop::Measurement m = station.Sample(t, control::VecY::Constant(1, plant.x(0)), 0);
    ++published;
    if (l.Close(&station, m, t)) ++commands;
  }
  EXPECT_EQ(commands, published);
  EXPECT_EQ(l.Counter("targets_applied"), 1u);
  EXPECT_EQ(l.Counter("ch0_processed"), static_cast<std::uint64_t>(published));
  EXPECT_TRUE(plant.sizes_ok);
  EXPECT_NEAR(plant.x(0), 1.0, 0.01);
  EXPECT_NEAR(plant.x(2), -0.5, 0.01);
  EXPECT_LE(plant.worst[0], 8.0);
  EXPECT_LE(plant.worst[1], 4.0);
}

// Two position sensors, p1 at 20 Hz on ch 0 and p2 at 8 Hz on ch 1 (10 ms later), each seeing the
// whole state, with 1 mm noise (config/server-2axis-fused.json). Before the fused design of such
// channels (docs/config.md, sensor channels, rule 4) each channel placed all n observer
// eigenvalues on its own and alternating between them diverged within seconds (the nominal
// cycle's error map had spectral radius 4.5e3); the server now also passes each sensor's rate to
// the design. Expected: both carts within 1 cm of their targets over the last 10 s (the steady
// estimation error of this cycle is about 1.5 mm in TwoAxisFusion's closed loop), every
// measurement of each channel processed, every input within its own limit.
TEST(TwoAxisSession, TwoPositionSensorsAtTheirOwnRatesFuseAndTrack) {
  TwoAxisLoop l(TwoAxisFusedJson());
  const control::ControllerConfig& ctl = l.config.plants[0].controller;
  ASSERT_EQ(ctl.channel_rate_hz, (std::vector<double>{20.0, 8.0}));
  TwoAxisPlant plant(ctl.model);
  loop::StationConfig sc;
  sc.buffer.nu = 2;
  loop::PlantStation station(sc, &plant);
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0.0, 0.001);
  std::int64_t next[2] = {0, 10'000};
  const std::int64_t period[2] = {50'000, 125'000};
  std::uint64_t published[2] = {0, 0};
  double worst_late = 0.0;
  while (true) {
    const int ch = next[1] < next[0] ? 1 : 0;
    const std::int64_t t = next[ch];
    if (t > 40'000'000) break;
    l.TargetsFrom1s(t);
    station.Advance(t);
    const double y = plant.x(ch == 0 ? 0 : 2) + noise(rng);
    ++published[ch];
    l.Close(&station, station.Sample(t, control::VecY::Constant(1, y), ch), t);
    if (t >= 30'000'000) {
      worst_late = std::max({worst_late, std::abs(plant.x(0) - 1.0), std::abs(plant.x(2) + 0.5)});
    }
    next[ch] += period[ch];
  }
  EXPECT_EQ(l.Counter("ch0_processed"), published[0]);
  EXPECT_EQ(l.Counter("ch1_processed"), published[1]);
  EXPECT_GT(published[1], 300u);
  EXPECT_TRUE(plant.sizes_ok);
  EXPECT_LT(worst_late, 0.01) << "p1 " << plant.x(0) << ", p2 " << plant.x(2);
  EXPECT_LE(plant.worst[0], 8.0);
  EXPECT_LE(plant.worst[1], 4.0);
}

}  // namespace
}  // namespace aemc::server
