// The C++ plant SDK with the in-process fake transport: config and its errors, the pacer's
// arithmetic, the actuator writes at apply time and on expiry, the echo and seq on the wire,
// every bad command counted by reason with the state untouched, the offline buffer, the
// retained status; and the time-driven core under the client stepped by hand.
#include <gtest/gtest.h>

#include <cmath>
#include <thread>
#include <utility>
#include <vector>

#include "aemc/plant_sdk/pacer.h"
#include "aemc/plant_sdk/plant_client.h"
#include "aemc/plant_sdk/plant_core.h"
#include "aemc/proto/codec.h"
#include "cmd_payload.h"
#include "fake_transport.h"

namespace aemc::plant_sdk {
namespace {

using nlohmann::json;
using plant_app::testing::FakeTransport;
using std::chrono::microseconds;
using std::chrono::milliseconds;
using Clock = std::chrono::steady_clock;

const char kMeas[] = "aemc/v1/plant/lab1/meas";
const char kCmd[] = "aemc/v1/plant/lab1/cmd";
const char kStatus[] = "aemc/v1/plant/lab1/status";

PlantClientConfig Config() {
  PlantClientConfig c;
  c.plant_id = "lab1";
  c.broker.client_id = "sdk-test";
  c.broker.offline_flush_wait_s = 0.0;
  c.command_buffer.safe_u = {-1.5};
  c.period_us = 5'000;
  return c;
}

using plant_app::testing::Cmd;

std::vector<proto::Meas> Measurements(const FakeTransport& t) {
  std::vector<proto::Meas> out;
  for (const auto& p : t.On(kMeas)) {
    auto r = proto::decode_meas(p.message.payload, proto::Limits{});
    EXPECT_TRUE(r.ok()) << p.message.payload;
    if (r.ok()) out.push_back(r.value());
  }
  return out;
}

// Polls until pred() or 5 s (a bound for a loaded machine, not a speed requirement).
template <typename Pred>
bool PollUntil(PlantClient& c, Pred pred) {
  const auto end = Clock::now() + std::chrono::seconds(5);
  while (Clock::now() < end) {
    c.Poll();
    if (pred()) return true;
    std::this_thread::sleep_for(microseconds(200));
  }
  return false;
}

void ExpectError(const json& j, const std::string& text) {
  try {
    ParsePlantClientConfig(j);
    ADD_FAILURE() << "accepted " << j.dump();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find(text), std::string::npos) << e.what();
  }
}

TEST(PlantSdkConfig, ParsesTheJsonForm) {
  const json j = {{"plant_id", "lab1"},
                  {"broker", {{"uri", "tcp://127.0.0.1:1999"}}},
                  {"ny", 2},
                  {"command_buffer", {{"nu", 1}, {"safe_u", {0.25}}, {"max_horizon", 8}}},
                  {"period_us", 20000},
                  {"plant_clock_offset_us", 5000}};
  const PlantClientConfig c = ParsePlantClientConfig(j);
  EXPECT_EQ(c.broker.client_id, "aemc-plant-lab1");
  EXPECT_EQ(c.broker.uri, "tcp://127.0.0.1:1999");
  EXPECT_EQ(c.ny, 2u);
  EXPECT_EQ(c.command_buffer.safe_u, std::vector<double>{0.25});
  EXPECT_EQ(c.command_buffer.max_horizon, 8u);
  EXPECT_EQ(c.period_us, 20000);
  EXPECT_EQ(c.plant_clock_offset_us, 5000);
}

TEST(PlantSdkConfig, BadFieldsAreNamedWithTheirValue) {
  ExpectError({{"ny", 0}}, "ny");
  ExpectError({{"ny", 9}}, "9");
  ExpectError({{"period_us", 5}}, "period_us");
  ExpectError({{"plant_id", "a b"}}, "plant_id: must be 1 to 64 characters");
  ExpectError({{"topic_prefix", "a//b"}}, "topic_prefix");
  ExpectError({{"broker", {{"uri", "http://x"}}}}, "broker.uri: must be");
  ExpectError({{"broker", {{"keepalive_s", 0}}}}, "broker.keepalive_s");
  ExpectError({{"command_buffer", {{"nu", 4}}}}, "command_buffer.nu: must be at most 3 (got 4)");
  ExpectError({{"command_buffer", {{"max_horizon", 40}}}}, "command_buffer.max_horizon");
  ExpectError({{"command_buffer", {{"safe_u", {1.0, 2.0}}}}}, "command_buffer.safe_u");
  ExpectError({{"logging", {{"reject_log_interval_s", -1}}}}, "logging.reject_log_interval_s");
  ExpectError({{"torque", 1}}, "torque");

  PlantClientConfig c = Config();
  c.ny = 5;
  EXPECT_THROW(c.Validate(), std::invalid_argument);
  c = Config();
  c.broker.client_id.clear();
  try {
    c.Validate();
    ADD_FAILURE() << "empty client id accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("broker.client_id"), std::string::npos) << e.what();
  }
}

TEST(PlantSdkPacer, DeadlinesOnTheGridOverrunsAndSkips) {
  const Clock::time_point t0{};
  Pacer p(microseconds(1000), microseconds(100), t0);
  EXPECT_EQ(p.next(), t0);
  p.Done(t0 + microseconds(50));  // 50 us late: within the tolerance
  EXPECT_EQ(p.next(), t0 + microseconds(1000));
  EXPECT_EQ(p.overruns(), 0u);
  p.Done(t0 + microseconds(1200));  // 200 us late: an overrun
  EXPECT_EQ(p.overruns(), 1u);
  EXPECT_EQ(p.next(), t0 + microseconds(2000));  // still on the grid, no drift
  p.Done(t0 + microseconds(4500));               // deadlines 3000 and 4000 passed entirely
  EXPECT_EQ(p.skipped(), 2u);
  EXPECT_EQ(p.next(), t0 + microseconds(5000));
  EXPECT_EQ(p.periods(), 3u);
  EXPECT_EQ(p.overruns(), 2u);
  EXPECT_THROW(Pacer(microseconds(0), microseconds(0)), std::invalid_argument);
}

TEST(PlantSdkClient, SafeCommandThenApplyAtThenFallbackWithEcho) {
  FakeTransport t;
  std::vector<std::pair<std::int64_t, double>> writes;  // (plant clock, u)
  PlantClient* self = nullptr;
  PlantClient c(
      Config(), [&](const std::vector<double>& u) { writes.emplace_back(self->NowUs(), u[0]); },
      &t);
  self = &c;
  c.Start();
  ASSERT_EQ(writes.size(), 1u);
  EXPECT_EQ(writes[0].second, -1.5);  // the safe command first
  ASSERT_EQ(t.Subscriptions().size(), 1u);
  EXPECT_EQ(t.Subscriptions()[0].first, kCmd);
  ASSERT_TRUE(t.online());
  EXPECT_TRUE(t.online()->retained);
  EXPECT_EQ(t.online()->topic, kStatus);

  ASSERT_TRUE(c.Publish({{0.5}, std::nullopt}));  // seq 1, no echo: the safe command
  const std::int64_t apply = c.NowUs() + 30'000;
  const std::int64_t valid = 60'000;
  t.Inject(kCmd, Cmd(1, apply, 2.0, valid));
  c.Poll();
  EXPECT_EQ(c.input()[0], -1.5) << "applied before its apply time";
  EXPECT_EQ(c.NextChangeUs(), apply);
  ASSERT_TRUE(PollUntil(c, [&] { return c.input()[0] == 2.0; }));
  ASSERT_EQ(writes.size(), 2u);
  EXPECT_GE(writes[1].first, apply);
  ASSERT_TRUE(c.Publish({{0.6}, std::nullopt}));                    // seq 2, echoes seq 1
  ASSERT_TRUE(PollUntil(c, [&] { return c.input()[0] == -1.5; }));  // validity over
  ASSERT_EQ(writes.size(), 3u);
  EXPECT_GE(writes[2].first, apply + valid);
  ASSERT_TRUE(c.Publish({{0.7}, std::nullopt}));  // seq 3, no echo: fallback

  const std::vector<proto::Meas> m = Measurements(t);
  ASSERT_EQ(m.size(), 3u);
  for (std::size_t i = 0; i < m.size(); ++i) EXPECT_EQ(m[i].seq, i + 1);
  EXPECT_FALSE(m[0].applied);
  ASSERT_TRUE(m[1].applied);
  EXPECT_EQ(m[1].applied->seq, 1u);
  EXPECT_GE(m[1].applied->t_us, apply);
  EXPECT_LT(*m[1].t_us, apply + valid);
  EXPECT_FALSE(m[2].applied);
  EXPECT_GE(*m[0].t_us, 0);
  EXPECT_LT(*m[0].t_us, *m[1].t_us);  // monotonic stamps
  const ClientCounters k = c.counters();
  EXPECT_EQ(k.samples, 3u);
  EXPECT_EQ(k.published, 3u);
  EXPECT_EQ(k.buffer.accepted, 1u);
  EXPECT_EQ(k.buffer.fallbacks, 1u);
  EXPECT_EQ(k.actuator_writes, 3u);

  c.Stop();
  ASSERT_TRUE(t.final_message());
  EXPECT_EQ(t.final_message()->topic, kStatus);
  EXPECT_TRUE(t.final_message()->retained);
  EXPECT_NE(t.final_message()->payload.find("offline"), std::string::npos);
}

TEST(PlantSdkClient, EveryBadCommandIsCountedByReasonAndChangesNothing) {
  FakeTransport t;
  int writes = 0;
  PlantClient c(
      Config(), [&](const std::vector<double>&) { ++writes; }, &t);
  c.Start();
  t.Inject(kCmd, Cmd(1, 0, 1.0, 10'000'000));  // a good one, in force at once
  c.Poll();
  ASSERT_EQ(c.input()[0], 1.0);
  const plant::CommandBufferCounters before = c.counters().buffer;
  const std::vector<std::pair<std::string, std::string>> bad = {
      {"malformed_json", "{\"v\":1,\"seq\":"},
      {"wrong_version", "{\"v\":2,\"seq\":5}"},
      {"too_large", "{\"v\":1,\"pad\":\"" + std::string(5000, 'x') + "\"}"},
      {"wrong_size",
       "{\"v\":1,\"seq\":5,\"in_reply_to\":1,\"t_us\":0,\"apply_at_us\":0,\"u\":[1.0,2.0],"
       "\"valid_us\":1000000}"},
      {"unknown_field",
       "{\"v\":1,\"seq\":5,\"in_reply_to\":1,\"t_us\":0,\"apply_at_us\":0,\"u\":[1.0],"
       "\"valid_us\":1000000,\"torque\":1}"},
  };
  for (const auto& [reason, payload] : bad) t.Inject(kCmd, payload);
  t.Inject(kCmd, Cmd(9, 0, 7.0, 1'000'000), /*retained=*/true);
  t.Inject("aemc/v1/plant/other/cmd", Cmd(10, 0, 7.0, 1'000'000));
  c.Poll();
  const ClientCounters k = c.counters();
  for (const auto& [reason, payload] : bad) EXPECT_EQ(k.commands.rejected.at(reason), 1u) << reason;
  EXPECT_EQ(k.commands.rejected.at("retained"), 1u);
  EXPECT_EQ(k.commands.rejected.at("wrong_topic"), 1u);
  EXPECT_EQ(k.commands.rejected_total, bad.size() + 2);
  EXPECT_EQ(k.commands.received, k.commands.decoded + k.commands.rejected_total);
  EXPECT_EQ(k.commands.decoded, 1u);
  EXPECT_EQ(k.buffer.accepted, before.accepted);
  EXPECT_EQ(k.buffer.invalid, before.invalid);
  EXPECT_EQ(c.input()[0], 1.0);  // untouched
  EXPECT_EQ(writes, 2);          // the safe command and the good one only
  // A decoded command the buffer refuses (stale seq) is the buffer's verdict, counted there.
  t.Inject(kCmd, Cmd(1, 0, 3.0, 1'000'000));
  c.Poll();
  EXPECT_EQ(c.counters().buffer.stale, 1u);
  EXPECT_EQ(c.input()[0], 1.0);
}

TEST(PlantSdkClient, NonFiniteReadingIsCountedAndUsesNoSeq) {
  FakeTransport t;
  PlantClient c(Config(), nullptr, &t);
  c.Start();
  EXPECT_FALSE(c.Publish({{std::nan("")}, std::nullopt}));
  EXPECT_THROW(c.Publish({{1.0, 2.0}, std::nullopt}), std::invalid_argument);
  const auto m = c.Publish({{1.0}, std::uint64_t{12345}});
  ASSERT_TRUE(m);
  EXPECT_EQ(m->seq, 1u);
  const ClientCounters k = c.counters();
  EXPECT_EQ(k.dropped.at("non_finite_reading"), 1u);
  EXPECT_EQ(k.samples, 2u);
  EXPECT_EQ(k.samples, k.published + k.kept_offline + k.dropped.at("non_finite_reading"));
  const auto w = Measurements(t);
  ASSERT_EQ(w.size(), 1u);
  ASSERT_TRUE(w[0].ticks);
  EXPECT_EQ(*w[0].ticks, 12345u);
  EXPECT_FALSE(w[0].t_us);  // the counter is the only stamp
}

TEST(PlantSdkClient, KeepsMeasurementsOfflineAndSendsThemInOrderAfterTheReconnect) {
  FakeTransport t;
  PlantClientConfig cfg = Config();
  cfg.broker.offline_buffer = 3;
  cfg.broker.offline_flush_wait_s = 60.0;  // only the first command releases them
  PlantClient c(cfg, nullptr, &t);
  c.Start();
  c.Poll();
  ASSERT_TRUE(c.Publish({{0.0}, std::nullopt}));  // seq 1, sent
  t.SetConnected(false);
  for (int i = 0; i < 5; ++i) c.Publish({{0.0}, std::nullopt});  // seqs 2..6: 4, 5, 6 kept
  t.SetConnected(true);
  c.Publish({{0.0}, std::nullopt});  // seq 7: kept behind them (the oldest, 4, dropped)
  EXPECT_EQ(Measurements(t).size(), 1u) << "published before the server listens again";
  t.Inject(kCmd, Cmd(1, 0, 1.0, 1'000'000));
  c.Poll();
  const auto m = Measurements(t);
  std::vector<std::uint64_t> seqs;
  for (const auto& x : m) seqs.push_back(x.seq);
  EXPECT_EQ(seqs, (std::vector<std::uint64_t>{1, 5, 6, 7}));
  const ClientCounters k = c.counters();
  EXPECT_EQ(k.dropped.at("not_connected"), 3u);
  EXPECT_EQ(k.offline_sent, 3u);
  EXPECT_EQ(k.connects, 2u);
  EXPECT_EQ(k.connection_losses, 1u);
  EXPECT_EQ(k.samples, k.published + k.kept_offline + k.dropped.at("not_connected"));
}

TEST(PlantSdkClient, RunSamplesAtThePeriodAndWritesOnChange) {
  FakeTransport t;
  std::vector<double> written;
  PlantClient c(
      Config(), [&](const std::vector<double>& u) { written.push_back(u[0]); }, &t);
  int reads = 0;
  std::thread stopper([&] {
    // A command while Run() runs: applied 20 ms after it arrives.
    std::this_thread::sleep_for(milliseconds(30));
    t.Inject(kCmd, Cmd(1, c.NowUs() + 20'000, 4.0, 10'000'000));
  });
  c.Run(
      [&] {
        ++reads;
        return Reading{{0.1 * reads}, std::nullopt};
      },
      0.2);
  stopper.join();
  const ClientCounters k = c.counters();
  EXPECT_EQ(k.samples, static_cast<std::uint64_t>(reads));
  EXPECT_EQ(k.periods, k.samples);
  // 0.2 s at 5 ms: 40 deadlines (41 if the one at 0.2 s falls just before the end), each
  // sampled once or skipped.
  EXPECT_GE(k.periods + k.skipped, 40u) << "periods " << k.periods << " skipped " << k.skipped;
  EXPECT_LE(k.periods + k.skipped, 41u) << "periods " << k.periods << " skipped " << k.skipped;
  EXPECT_EQ(written, (std::vector<double>{-1.5, 4.0}));
  const auto m = Measurements(t);
  ASSERT_FALSE(m.empty());
  ASSERT_TRUE(m.back().applied);
  EXPECT_EQ(m.back().applied->seq, 1u);
}

// ---- The SDK's time-driven core (PlantCore) stepped by hand on host time, with no clock:
// a command through a delaying downlink reaches the station at its delivery time, a sample
// through a duplicating uplink is published at each delivery, a bad command is counted by
// reason and changes nothing, the kept measurements wait for the server and go out in order.
// Every time below is one the test chose (arrival, link delays); nothing depends on the clock.

CoreConfig CoreConfigForTest() {
  CoreConfig c;
  c.plant_id = "lab1";
  c.limits.ny = 1;
  c.limits.nu = 1;
  c.station.buffer.safe_u = {-1.0};
  c.broker_uri = "tcp://fake";
  return c;
}

Inbound Message(const std::string& topic, const std::string& payload) {
  Inbound in;
  in.message = mqtt::Message{topic, payload, 0, false, 0};
  return in;
}

Inbound Connected() {
  Inbound in;
  in.kind = Inbound::Kind::kConnected;
  in.cause = "test";
  return in;
}

// The actuators: every input with the host time the model was at.
struct Model final : loop::PlantModel {
  void AdvanceTo(std::int64_t t) override { now = t; }
  void SetInput(const std::vector<double>& u) override { writes.emplace_back(now, u.at(0)); }
  std::int64_t now = 0;
  std::vector<std::pair<std::int64_t, double>> writes;
};

// Fixed delays; a second entry duplicates.
struct Delays final : LinkModel {
  explicit Delays(std::vector<std::int64_t> d) : delays(std::move(d)) {}
  std::vector<std::int64_t> Submit(std::int64_t t, std::uint64_t, int) override {
    std::vector<std::int64_t> out;
    for (std::int64_t d : delays) out.push_back(t + d);
    return out;
  }
  std::vector<std::int64_t> delays;
};

struct Kept final : CoreHooks {
  void OnKept(const UplinkItem& u) override { kept.push_back(u.seq); }
  void OnKeptDropped(const UplinkItem& u) override { dropped.push_back(u.seq); }
  std::vector<std::uint64_t> kept, dropped;
};

TEST(PlantSdkCore, CommandsAndSamplesCrossTheirLinksAtTheDeliveryTimes) {
  FakeTransport transport;
  transport.Start();  // connected
  Model model;
  Delays down({5'000});
  Delays up({1'000, 3'000});  // every measurement twice
  PlantCore core(CoreConfigForTest(), &model, transport, nullptr, &down, &up);
  core.Advance(0);
  ASSERT_EQ(model.writes.size(), 1u);
  EXPECT_EQ(model.writes[0].second, -1.0);  // the safe command

  core.Receive(Message(kCmd, Cmd(5, 0, 2.0, 1'000'000)), 10'000);
  EXPECT_EQ(core.NextEventUs(kNeverUs), 10'000);  // the arrival
  core.Tick(10'000);
  EXPECT_EQ(core.NextEventUs(kNeverUs), 15'000);  // arrival + the downlink's 5 ms
  core.Tick(14'999);
  EXPECT_EQ(model.writes.size(), 1u);
  core.Tick(15'000);
  ASSERT_EQ(model.writes.size(), 2u);
  EXPECT_EQ(model.writes[1], std::make_pair(std::int64_t{15'000}, 2.0));
  EXPECT_EQ(core.station().counters().accepted, 1u);

  const loop::Measurement m = core.Sample(20'000, control::VecY::Constant(1, 0.5));
  EXPECT_EQ(m.seq, 1u);
  EXPECT_TRUE(m.has_applied);
  EXPECT_TRUE(Measurements(transport).empty());   // still on the uplink
  EXPECT_EQ(core.NextEventUs(kNeverUs), 21'000);  // sample + 1 ms
  core.Tick(21'000);
  EXPECT_EQ(Measurements(transport).size(), 1u);
  core.Tick(23'000);  // sample + 3 ms: the copy
  const std::vector<proto::Meas> got = Measurements(transport);
  ASSERT_EQ(got.size(), 2u);
  for (const proto::Meas& g : got) {
    EXPECT_EQ(g.seq, 1u);
    ASSERT_TRUE(g.applied.has_value());
    EXPECT_EQ(g.applied->seq, 5u);
  }
  EXPECT_EQ(core.counters().published, 2u);
  // The expiry: applied at its delivery (apply_at_us 0: at once) + valid_us.
  EXPECT_EQ(core.NextEventUs(kNeverUs), 1'015'000);
}

TEST(PlantSdkCore, ABadCommandIsCountedByReasonAndChangesNothing) {
  FakeTransport transport;
  transport.Start();
  Model model;
  PlantCore core(CoreConfigForTest(), &model, transport);
  core.Advance(0);
  core.Receive(Message(kCmd, "{not json"), 1'000);
  // Two inputs for a plant with nu = 1: refused by the codec.
  core.Receive(Message(kCmd, R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,)"
                             R"("u":[1.0,2.0],"valid_us":1000})"),
               2'000);
  core.Tick(5'000);
  EXPECT_EQ(core.intake().received(), 2u);
  EXPECT_EQ(core.intake().decoded(), 0u);
  EXPECT_EQ(core.intake().rejected_total(), 2u);
  EXPECT_EQ(core.station().counters().accepted, 0u);
  EXPECT_EQ(model.writes.size(), 1u);  // only the safe command
  EXPECT_EQ(core.NextEventUs(kNeverUs), kNeverUs);
}

TEST(PlantSdkCore, KeptMeasurementsWaitForTheServerAndGoOutInOrder) {
  FakeTransport transport;
  transport.set_connect_on_start(false);
  transport.Start();  // not connected
  CoreConfig config = CoreConfigForTest();
  config.offline_buffer = 2;
  config.offline_flush_wait_s = 100.0;  // only a command says the server listens
  Kept hooks;
  PlantCore core(config, nullptr, transport, &hooks);
  core.Advance(0);
  for (std::int64_t t : {1'000, 2'000, 3'000}) core.Sample(t, control::VecY::Constant(1, 0.0));
  EXPECT_EQ(hooks.kept, (std::vector<std::uint64_t>{1, 2, 3}));
  EXPECT_EQ(hooks.dropped, (std::vector<std::uint64_t>{1}));  // room for 2: the oldest went
  EXPECT_EQ(core.counters().dropped.at("not_connected"), 1u);
  ASSERT_EQ(core.offline().size(), 2u);

  transport.SetConnected(true);
  core.Receive(Connected(), 4'000);
  core.Tick(4'000);
  core.MaybeFlush();
  EXPECT_TRUE(Measurements(transport).empty());  // the server not heard yet
  core.Receive(Message(kCmd, Cmd(1, 0, 1.0, 1'000'000)), 5'000);
  core.Tick(5'000);
  const std::vector<proto::Meas> got = Measurements(transport);
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[0].seq, 2u);
  EXPECT_EQ(got[1].seq, 3u);
  EXPECT_EQ(core.counters().offline_sent, 2u);
  EXPECT_TRUE(core.offline().empty());
}

}  // namespace
}  // namespace aemc::plant_sdk
