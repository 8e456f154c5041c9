// The Server over an in-process fake broker (one fake connection per worker): subscriptions,
// online/offline status, per-plant order across workers, publish failures, draining on Stop.
#include "aemc/server/server.h"

#include <gtest/gtest.h>

#include <map>
#include <thread>

#include "aemc/proto/codec.h"
#include "aemc/server/engine.h"
#include "fake_transport.h"
#include "server_test_util.h"

namespace aemc::server {
namespace {

using testing::Config;
using testing::ConfigJson;
using testing::FakeBroker;

using testing::MeasPayload;

std::vector<proto::Cmd> Commands(const std::vector<mqtt::Message>& pub, const std::string& topic) {
  std::vector<proto::Cmd> out;
  for (const auto& m : pub) {
    if (m.topic != topic) continue;
    auto c = proto::decode_cmd(m.payload, proto::Limits{});
    if (c.ok()) out.push_back(c.value());
  }
  return out;
}

TEST(ServerRuntime, SubscribesPublishesStatusAndAnswers) {
  FakeBroker t;
  Server s(Config(), t.Factory());
  ASSERT_TRUE(s.Start());
  // The declared plant's own topics only (no wildcard unless watch_undeclared_plants).
  const auto subs = t.connection(0).Subscriptions();
  ASSERT_EQ(subs.size(), 2u);
  EXPECT_EQ(subs[0], std::make_pair(std::string("aemc/v1/plant/p1/meas"), 0));
  EXPECT_EQ(subs[1], std::make_pair(std::string("aemc/v1/plant/p1/target"), 1));
  auto pub = t.Published();
  ASSERT_FALSE(pub.empty());
  EXPECT_EQ(pub[0].topic, "aemc/v1/server/s1/status");
  EXPECT_TRUE(pub[0].retained);
  auto st = proto::decode_status(pub[0].payload);
  ASSERT_TRUE(st.ok());
  EXPECT_EQ(st.value().state, proto::Status::State::kOnline);
  EXPECT_EQ(*st.value().plants, std::vector<std::string>{"p1"});

  t.Inject("aemc/v1/plant/p1/meas", MeasPayload(1, 1000000));
  ASSERT_TRUE(
      t.WaitUntil([](const auto& p) { return !Commands(p, "aemc/v1/plant/p1/cmd").empty(); },
                  std::chrono::seconds(5)));
  const auto cmds = Commands(t.Published(), "aemc/v1/plant/p1/cmd");
  EXPECT_EQ(cmds[0].in_reply_to, 1u);
  s.Stop();
  pub = t.Published();
  EXPECT_EQ(pub.back().topic, "aemc/v1/server/s1/status");
  st = proto::decode_status(pub.back().payload);
  ASSERT_TRUE(st.ok());
  EXPECT_EQ(st.value().state, proto::Status::State::kOffline);
  EXPECT_TRUE(pub.back().retained);
  EXPECT_TRUE(t.stopped());
}

TEST(ServerRuntime, KeepsEachPlantsOrderAcrossWorkers) {
  FakeBroker t;
  const std::vector<std::string> ids = {"a", "b", "c", "d", "e"};
  const std::uint64_t clock_before = CommandSeqBaseNow();
  Server s(Config(ConfigJson(ids)), t.Factory());
  const std::uint64_t clock_after = CommandSeqBaseNow();
  ASSERT_TRUE(s.Start());
  EXPECT_NE(s.WorkerOf("a"), s.WorkerOf("b"));  // round robin over the 2 workers
  const int n = 200;
  for (int k = 1; k <= n; ++k) {
    for (const auto& id : ids) {
      t.Inject("aemc/v1/plant/" + id + "/meas",
               MeasPayload(static_cast<std::uint64_t>(k), 1000000 + k * 20000));
    }
  }
  ASSERT_TRUE(t.WaitUntil(
      [&](const auto& p) {
        return Commands(p, "aemc/v1/plant/e/cmd").size() == static_cast<std::size_t>(n);
      },
      std::chrono::seconds(20)));
  s.Stop();
  const auto pub = t.Published();
  for (const auto& id : ids) {
    const auto cmds = Commands(pub, "aemc/v1/plant/" + id + "/cmd");
    ASSERT_EQ(cmds.size(), static_cast<std::size_t>(n)) << id;
    // Command seqs start at the wall clock in us when the sessions were created, +1 each.
    const std::uint64_t first = cmds[0].seq;
    EXPECT_GE(first, clock_before) << id;
    EXPECT_LE(first, clock_after) << id;
    for (int k = 0; k < n; ++k) {
      // In order: command k answers measurement k, none dropped as out of order.
      ASSERT_EQ(cmds[static_cast<std::size_t>(k)].in_reply_to, static_cast<std::uint64_t>(k + 1));
      ASSERT_EQ(cmds[static_cast<std::size_t>(k)].seq, first + static_cast<std::uint64_t>(k));
    }
  }
  const std::string counters = s.CountersJson(0);
  const auto j = nlohmann::json::parse(counters);
  EXPECT_EQ(j["plants"]["c"]["processed"], n);
  EXPECT_EQ(j["plants"]["c"]["late_replayed"], 0);
}

// Watched: the wildcard delivers undeclared plants' messages, which are counted.
ServerConfig WatchingConfig(nlohmann::json j = ConfigJson()) {
  j["watch_undeclared_plants"] = true;
  return Config(j);
}

TEST(ServerRuntime, CountsUnknownPlantsAndPublishFailures) {
  FakeBroker t;
  Server s(WatchingConfig(), t.Factory());
  ASSERT_TRUE(s.Start());
  t.Inject("aemc/v1/plant/ghost/meas", MeasPayload(1, 1000000));
  // Delivered by the plant wildcard, but not a valid plant id: an unknown topic. (The fake,
  // like a broker, delivers only what a subscription matches.)
  t.Inject("aemc/v1/plant/bad.id/meas", "{}");
  t.set_refuse(true);
  t.Inject("aemc/v1/plant/p1/meas", MeasPayload(1, 1000000));
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (std::chrono::steady_clock::now() < deadline) {
    const auto j = nlohmann::json::parse(s.CountersJson(0));
    if (j["plants"]["p1"]["publish_failed"] == 1 && j["server"]["unknown_plant"] == 1 &&
        j["server"]["unknown_topic"] == 1) {
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  const auto j = nlohmann::json::parse(s.CountersJson(0));
  EXPECT_EQ(j["plants"]["p1"]["publish_failed"], 1);
  EXPECT_EQ(j["plants"]["p1"]["commands_sent"], 0);
  EXPECT_EQ(j["server"]["unknown_plant"], 1);
  EXPECT_EQ(j["server"]["unknown_topic"], 1);
  EXPECT_EQ(s.counters().unknown_plant, 1u);
}

TEST(ServerRuntime, StopDrainsWhatWasQueued) {
  FakeBroker t;
  Server s(Config(), t.Factory());
  ASSERT_TRUE(s.Start());
  const int n = 500;
  for (int k = 1; k <= n; ++k) {
    t.Inject("aemc/v1/plant/p1/meas",
             MeasPayload(static_cast<std::uint64_t>(k), 1000000 + k * 20000));
  }
  s.Stop();  // right away: the queue is still full
  const auto pub = t.Published();
  EXPECT_EQ(Commands(pub, "aemc/v1/plant/p1/cmd").size(), static_cast<std::size_t>(n));
  // The offline status is the last thing published, after the drained commands.
  EXPECT_EQ(pub.back().topic, "aemc/v1/server/s1/status");
  t.Inject("aemc/v1/plant/p1/meas", MeasPayload(n + 1, 1000000 + (n + 1) * 20000));
  EXPECT_EQ(s.counters().dropped_stopping, 1u);
}

// Watching, worker 0 subscribes to every plant's topics (undeclared ones are counted there);
// the others subscribe to their own plants only, and each plant is answered once, by its worker.
TEST(ServerRuntime, OneConnectionPerWorkerSubscribedToItsPlants) {
  FakeBroker t;
  Server s(WatchingConfig(ConfigJson({"a", "b", "c"})), t.Factory());
  ASSERT_TRUE(s.Start());
  ASSERT_EQ(t.size(), 2u);
  ASSERT_EQ(s.workers(), 2u);
  EXPECT_EQ(s.WorkerOf("b"), 1u);
  EXPECT_EQ(s.WorkerOf("ghost"), 0u);
  const auto subs1 = t.connection(1).Subscriptions();
  ASSERT_EQ(subs1.size(), 2u);
  EXPECT_EQ(subs1[0], std::make_pair(std::string("aemc/v1/plant/b/meas"), 0));
  EXPECT_EQ(subs1[1], std::make_pair(std::string("aemc/v1/plant/b/target"), 1));
  for (const char* id : {"a", "b", "c"}) {
    t.Inject(std::string("aemc/v1/plant/") + id + "/meas", MeasPayload(1, 1000000));
  }
  s.Stop();
  const auto pub = t.Published();
  for (const char* id : {"a", "b", "c"}) {
    EXPECT_EQ(Commands(pub, std::string("aemc/v1/plant/") + id + "/cmd").size(), 1u) << id;
  }
  EXPECT_EQ(s.counters().unknown_plant, 0u);
  EXPECT_TRUE(t.stopped());
}

// By default (no watch) worker 0 subscribes to its own plants too: nothing is delivered
// twice, and undeclared plants' messages are not delivered at all.
TEST(ServerRuntime, WithoutTheWatchEveryWorkerSubscribesToItsOwnPlants) {
  FakeBroker t;
  Server s(Config(ConfigJson({"a", "b"})), t.Factory());
  ASSERT_TRUE(s.Start());
  const auto subs0 = t.connection(0).Subscriptions();
  ASSERT_EQ(subs0.size(), 2u);
  EXPECT_EQ(subs0[0].first, "aemc/v1/plant/a/meas");
  t.Inject("aemc/v1/plant/ghost/meas", MeasPayload(1, 1000000));
  EXPECT_EQ(s.counters().unknown_plant, 0u);  // not received at all
}

// Timed work runs on the worker's timer thread: states at state_rate_hz without any message.
TEST(ServerRuntime, TimerPublishesStatesWithoutMessages) {
  FakeBroker t;
  nlohmann::json j = ConfigJson();
  j["state_rate_hz"] = 50;
  Server s(Config(j), t.Factory());
  ASSERT_TRUE(s.Start());
  t.Inject("aemc/v1/plant/p1/meas", MeasPayload(1, 1000000));
  EXPECT_TRUE(t.WaitUntil(
      [](const auto& p) {
        int states = 0;
        for (const auto& m : p) states += m.topic == "aemc/v1/plant/p1/state";
        return states >= 3;
      },
      std::chrono::seconds(5)));
}

TEST(ServerRuntime, RequireBrokerFailsWithoutAConnection) {
  FakeBroker t;
  t.set_connect_on_start(false);
  ServerOptions o;
  o.require_broker = true;
  o.broker_wait = std::chrono::milliseconds(50);
  Server s(Config(), t.Factory(), o);
  EXPECT_FALSE(s.Start());
  EXPECT_TRUE(t.stopped());
}

TEST(ServerRuntime, RunReturnsOnRequestStop) {
  FakeBroker t;
  nlohmann::json j = ConfigJson();
  j["counters_log_period_s"] = 0.01;
  Server s(Config(j), t.Factory());
  ASSERT_TRUE(s.Start());
  std::thread stopper([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    s.RequestStop();
  });
  s.Run();
  stopper.join();
  s.Stop();
  // The counters topic went out on its period while Run() ran.
  int counters = 0;
  for (const auto& m : t.Published()) counters += m.topic == "aemc/v1/server/s1/counters";
  EXPECT_GE(counters, 3);
}

}  // namespace
}  // namespace aemc::server
