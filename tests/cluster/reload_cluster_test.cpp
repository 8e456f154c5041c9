// One cluster instance (aemc::server::Server in-process, the real Paho transport) on a real etcd
// and mosquitto (loopback ports the test picks): a reload adds a plant, which is commanded under
// its shard's claim (the epoch in its seqs is the create_revision of the shard key in etcd);
// Ready() (/readyz) says the lease and etcd state while held, and is not ready once etcd is
// gone and the lease has run out.
#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>

#include "aemc/cluster/etcd_client.h"
#include "aemc/cluster/fencing.h"
#include "aemc/cluster/shards.h"
#include "aemc/proto/codec.h"
#include "aemc/server/config.h"
#include "aemc/server/server.h"
#include "aemc/test/etcd_server.h"
#include "aemc/test/mosquitto_broker.h"
#include "aemc/test/mqtt_client.h"
#include "server_test_util.h"

namespace aemc {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

constexpr int kShards = 4;

// The server tests' mass plant, with a validity long enough for a loaded machine.
nlohmann::json Plant(const std::string& id) {
  nlohmann::json p = server::testing::PlantJson(id);
  p["command"]["valid_us"] = 2500000;
  return p;
}

template <typename F>
bool Eventually(F f, std::chrono::milliseconds timeout) {
  const auto deadline = Clock::now() + timeout;
  while (Clock::now() < deadline) {
    if (f()) return true;
    std::this_thread::sleep_for(20ms);
  }
  return f();
}

TEST(ClusterReload, AddedPlantServedUnderItsShardsClaimAndReadyFollowsTheLease) {
  test::EtcdServer etcd(AEMC_ETCD_EXE);
  etcd.Start();
  test::MosquittoBroker broker;
  broker.Start();
  nlohmann::json j = {{"server_id", "r1"},
                      {"broker", {{"uri", broker.uri()}, {"reconnect_min_s", 1}}},
                      {"state_rate_hz", 0},
                      {"counters_log_period_s", 0},
                      {"cluster",
                       {{"etcd_endpoints", {etcd.endpoint()}},
                        {"shards", kShards},
                        {"lease_ttl_s", 2},
                        {"publish_margin_s", 0.5},
                        {"request_timeout_ms", 200},
                        {"poll_interval_ms", 100}}},
                      {"plants", {Plant("a")}}};
  server::ServerConfig config = server::ParseServerConfig(j);
  server::Server s(config, server::PahoTransportFactory(server::MakeClientOptions(config)));
  ASSERT_TRUE(s.Start());
  // The only instance: it claims every shard.
  ASSERT_TRUE(Eventually([&] { return s.Ready().ok; }, 10s)) << s.Ready().reason;
  const std::string reason = s.Ready().reason;
  EXPECT_NE(reason.find("lease held, 4 of 4 shard(s) held, 1 member(s), etcd reachable"),
            std::string::npos)
      << reason;

  j["plants"].push_back(Plant("b"));
  const server::Server::ReloadResult r = s.Reload(server::ParseServerConfig(j));
  ASSERT_TRUE(r.ok) << r.message;
  ASSERT_EQ(r.added, std::vector<std::string>{"b"});

  test::TestMqttClient plant(broker.uri(), "reload-plant-b");
  plant.Connect();
  plant.Subscribe("aemc/v1/plant/b/cmd", 0);
  std::optional<test::ReceivedMessage> cmd;
  for (std::uint64_t k = 1; k <= 40 && !cmd; ++k) {
    proto::Meas m;
    m.seq = k;
    m.t_us = 1000000 + static_cast<std::int64_t>(k) * 50000;
    m.y = {0.0};
    plant.Publish("aemc/v1/plant/b/meas", proto::encode(m));
    cmd = plant.WaitForTopic("aemc/v1/plant/b/cmd", 50ms);
  }
  ASSERT_TRUE(cmd) << "the added plant got no command";
  const auto decoded = proto::decode_cmd(cmd->payload, proto::Limits{});
  ASSERT_TRUE(decoded.ok());
  cluster::EtcdClient client(cluster::EtcdOptions{{etcd.endpoint()}, 500ms, 250ms});
  const auto keys = client.RangePrefix("/aemc/shards/");
  ASSERT_TRUE(keys.ok()) << keys.error;
  char key[32];
  std::snprintf(key, sizeof(key), "/aemc/shards/%05d", cluster::ShardOf("b", kShards));
  std::int64_t epoch = 0;
  for (const auto& kv : keys->kvs) {
    if (kv.key == key) epoch = kv.create_revision;
  }
  ASSERT_NE(epoch, 0) << key << " not in etcd";
  EXPECT_EQ(cluster::EpochOfSeq(decoded.value().seq), epoch);

  // etcd gone: no keep-alive succeeds, and once the publish deadline passed (TTL - margin after
  // the last one) the instance is not ready and says why.
  etcd.Kill();
  ASSERT_TRUE(Eventually([&] { return !s.Ready().ok; }, 5s)) << s.Ready().reason;
  const std::string lost = s.Ready().reason;
  EXPECT_NE(lost.find("cluster instance r1: no valid lease (expired or lost)"), std::string::npos)
      << lost;
  EXPECT_TRUE(Eventually(
      [&] { return s.Ready().reason.find("etcd unreachable") != std::string::npos; }, 3s))
      << s.Ready().reason;
  s.Stop();
}

}  // namespace
}  // namespace aemc
