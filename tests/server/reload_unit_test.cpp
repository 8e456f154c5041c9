// Server::Reload over the in-process fake broker: which worker a new plant goes to, what is
// subscribed and unsubscribed, what is refused (and counted) without changing anything (the
// cluster state on /readyz: metrics_test.cpp, ClusterModeWithoutEtcdServesNothingAndSaysSo).
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <string>
#include <vector>

#include "aemc/proto/codec.h"
#include "aemc/server/server.h"
#include "fake_transport.h"
#include "server_test_util.h"

namespace aemc::server {
namespace {

using testing::ConfigJson;
using testing::FakeBroker;
using testing::MeasPayload;
using testing::PlantJson;

bool Subscribed(FakeBroker& t, std::size_t k, const std::string& topic) {
  const auto subs = t.connection(k).Subscriptions();
  return std::any_of(subs.begin(), subs.end(), [&](const auto& s) { return s.first == topic; });
}

std::size_t CommandsOf(const FakeBroker& t, const std::string& id) {
  const auto pub = t.Published();
  return static_cast<std::size_t>(std::count_if(pub.begin(), pub.end(), [&](const auto& m) {
    return m.topic == "aemc/v1/plant/" + id + "/cmd";
  }));
}

// The seqs of the commands published to plant `id`, in order.
std::vector<std::uint64_t> SeqsOf(const FakeBroker& t, const std::string& id) {
  std::vector<std::uint64_t> seqs;
  for (const auto& m : t.Published()) {
    if (m.topic != "aemc/v1/plant/" + id + "/cmd") continue;
    seqs.push_back(proto::decode_cmd(m.payload, proto::Limits{}).value().seq);
  }
  return seqs;
}

TEST(ServerReload, AddsToTheLeastLoadedWorkerRemovesAndRestartsChanged) {
  FakeBroker t;
  nlohmann::json j = ConfigJson({"a", "b", "c"});  // workers 2: a, c on 0; b on 1
  Server s(ParseServerConfig(j), t.Factory());
  ASSERT_TRUE(s.Start());
  ASSERT_EQ(s.WorkerOf("c"), 0u);
  t.Inject("aemc/v1/plant/b/meas", MeasPayload(1, 1000000));
  ASSERT_EQ(CommandsOf(t, "b"), 1u);

  // a removed, b unchanged, c changed, d and e new: once a left, each worker has one plant, so
  // d goes to the lowest index (0) and e to worker 1, which has fewer then.
  j["plants"] = {PlantJson("b"), PlantJson("c"), PlantJson("d"), PlantJson("e")};
  j["plants"][1]["command"]["valid_us"] = 400000;
  const Server::ReloadResult r = s.Reload(ParseServerConfig(j));
  ASSERT_TRUE(r.ok) << r.message;
  EXPECT_EQ(r.added, (std::vector<std::string>{"d", "e"}));
  EXPECT_EQ(r.removed, std::vector<std::string>{"a"});
  EXPECT_EQ(r.changed, std::vector<std::string>{"c"});
  EXPECT_EQ(r.unchanged, 1u);
  EXPECT_EQ(s.WorkerOf("d"), 0u);
  EXPECT_EQ(s.WorkerOf("e"), 1u);
  EXPECT_EQ(s.WorkerOf("b"), 1u);  // untouched
  EXPECT_FALSE(Subscribed(t, 0, "aemc/v1/plant/a/meas"));
  EXPECT_TRUE(Subscribed(t, 0, "aemc/v1/plant/d/meas"));
  EXPECT_TRUE(Subscribed(t, 1, "aemc/v1/plant/e/target"));
  EXPECT_TRUE(Subscribed(t, 0, "aemc/v1/plant/c/meas"));  // kept across the change

  // The new plants are served, the removed one is not (nothing delivered: not counted either),
  // the unchanged one numbers on from its session's last command.
  t.Inject("aemc/v1/plant/d/meas", MeasPayload(1, 1000000));
  t.Inject("aemc/v1/plant/a/meas", MeasPayload(5, 1500000));
  t.Inject("aemc/v1/plant/b/meas", MeasPayload(2, 1100000));
  EXPECT_EQ(CommandsOf(t, "d"), 1u);
  EXPECT_EQ(CommandsOf(t, "a"), 0u);
  EXPECT_EQ(CommandsOf(t, "b"), 2u);
  EXPECT_EQ(s.counters().unknown_plant, 0u);
  const std::vector<std::uint64_t> b_seqs = SeqsOf(t, "b");
  ASSERT_EQ(b_seqs.size(), 2u);
  EXPECT_EQ(b_seqs[1], b_seqs[0] + 1);

  // The retained online status lists the new plants.
  const auto pub = t.Published();
  const auto st = std::find_if(pub.rbegin(), pub.rend(), [](const mqtt::Message& m) {
    return m.topic == "aemc/v1/server/s1/status";
  });
  ASSERT_NE(st, pub.rend());
  const auto status = proto::decode_status(st->payload);
  ASSERT_TRUE(status.ok());
  EXPECT_EQ(*status.value().plants, (std::vector<std::string>{"b", "c", "d", "e"}));
  EXPECT_EQ(s.counters().config_reloads, 1u);
  EXPECT_EQ(s.counters().config_reloads_failed, 0u);
}

TEST(ServerReload, RefusesFieldsThatNeedARestartAndBadPlantsChangingNothing) {
  FakeBroker t;
  nlohmann::json j = ConfigJson({"a"});
  Server s(ParseServerConfig(j), t.Factory());
  ASSERT_TRUE(s.Start());
  nlohmann::json k = j;
  k["workers"] = 3;
  k["state_rate_hz"] = 2;
  k["plants"].push_back(PlantJson("b"));
  Server::ReloadResult r = s.Reload(ParseServerConfig(k));
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.message.find("state_rate_hz, workers"), std::string::npos) << r.message;
  EXPECT_FALSE(Subscribed(t, 0, "aemc/v1/plant/b/meas"));  // nothing of it applied
  r = s.RefuseReload("server.json: plants[0].id: missing");
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(s.counters().config_reloads_failed, 2u);
  EXPECT_EQ(s.counters().config_reloads, 0u);
  t.Inject("aemc/v1/plant/a/meas", MeasPayload(1, 1000000));
  EXPECT_EQ(CommandsOf(t, "a"), 1u);
  // The same file again: applied, nothing to do.
  r = s.Reload(ParseServerConfig(j));
  EXPECT_TRUE(r.ok);
  EXPECT_EQ(r.unchanged, 1u);
  EXPECT_TRUE(r.added.empty() && r.removed.empty() && r.changed.empty());
}

// A plant removed and added again numbers its commands on from where it stopped, so the
// plant's buffer (which takes only a seq above every one it accepted) takes the new ones. In
// single-instance mode the clock-based seq base alone already gives this (the test checks the
// property, not which of the two mechanisms holds it); the retired seq is what carries it in
// cluster mode, where a new session's first seq is its epoch's.
TEST(ServerReload, ARemovedPlantAddedAgainNumbersOnFromItsLastCommand) {
  FakeBroker t;
  nlohmann::json j = ConfigJson({"a", "b"});
  Server s(ParseServerConfig(j), t.Factory());
  ASSERT_TRUE(s.Start());
  t.Inject("aemc/v1/plant/a/meas", MeasPayload(1, 1000000));
  t.Inject("aemc/v1/plant/a/meas", MeasPayload(2, 1040000));
  nlohmann::json k = j;
  k["plants"] = {PlantJson("b")};
  ASSERT_TRUE(s.Reload(ParseServerConfig(k)).ok);
  ASSERT_TRUE(s.Reload(ParseServerConfig(j)).ok);
  t.Inject("aemc/v1/plant/a/meas", MeasPayload(3, 1080000));
  const std::vector<std::uint64_t> seqs = SeqsOf(t, "a");
  ASSERT_EQ(seqs.size(), 3u);
  EXPECT_EQ(seqs[1], seqs[0] + 1);
  EXPECT_GT(seqs[2], seqs[1]);
}

}  // namespace
}  // namespace aemc::server
