// Three ownership instances as processes; one is SIGSTOPped past its lease, then SIGCONTed.
#include <gtest/gtest.h>
#include <signal.h>

#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>

#include "aemc/cluster/etcd_client.h"
#include "aemc/test/etcd_server.h"

namespace aemc::cluster {
namespace {

using Clock = std::chrono::steady_clock;
using std::chrono::milliseconds;
using std::chrono::seconds;

constexpr int kShards = 24;  // 8 each

template <class Pred>
bool WaitFor(Pred done, Clock::time_point deadline) {
  while (Clock::now() < deadline) {
    if (done()) return true;
    std::this_thread::sleep_for(milliseconds(20));
  }
  return done();
}

std::vector<nlohmann::json> Lines(const std::string& log) {
  std::vector<nlohmann::json> out;
  std::istringstream in(log);
  for (std::string line; std::getline(in, line);) {
    auto j = nlohmann::json::parse(line, nullptr, false);
    if (!j.is_discarded()) out.push_back(j);
  }
  return out;
}

TEST(ClusterProcesses, SigstoppedInstanceLosesItsShardsAndKnowsItOnWaking) {
  test::EtcdServer etcd(AEMC_ETCD_EXE);
  etcd.Start();
  EtcdOptions o;
  o.endpoints = {etcd.endpoint()};
  EtcdClient probe(o);
  test::TempDir dir;
  std::map<std::string, test::Subprocess> members;
  for (const char* id : {"a", "b", "c"}) {
    members.emplace(id, test::Subprocess(
                            {AEMC_CLUSTER_MEMBER_EXE, etcd.endpoint(), id, std::to_string(kShards)},
                            dir.path() + "/" + id + ".log"));
  }
  // Shards per owner, from etcd's keys (the value names the owner).
  const auto spread = [&] {
    std::map<std::string, int> n;
    const auto r = probe.RangePrefix("/aemc/shards/");
    if (r.ok()) {
      for (const KeyValue& kv : r->kvs) ++n[kv.value];
    }
    return n;
  };
  const std::map<std::string, int> even = {{"a", 8}, {"b", 8}, {"c", 8}};
  ASSERT_TRUE(WaitFor([&] { return spread() == even; }, Clock::now() + seconds(15)));
  // Steady for longer than a keep-alive period (TTL / 3).
  std::this_thread::sleep_for(milliseconds(1000));
  ASSERT_EQ(spread(), even);

  test::Subprocess& b = members.at("b");
  b.Signal(SIGSTOP);
  const auto stopped = Clock::now();
  // Once stopped it writes nothing more: what follows this offset is from after the SIGCONT.
  std::this_thread::sleep_for(milliseconds(50));
  const std::size_t before_stop = b.ReadLog().size();
  // TTL 2 s (the default): the others hold everything within TTL + 1 s.
  const bool handed = WaitFor(
      [&] {
        const auto n = spread();
        return n.count("b") == 0 && n.count("a") && n.count("c") &&
               n.at("a") + n.at("c") == kShards;
      },
      stopped + seconds(3));
  std::printf("hand-over after SIGSTOP: %.2f s\n",
              std::chrono::duration<double>(Clock::now() - stopped).count());
  EXPECT_TRUE(handed) << "a, c: " << spread()["a"] << ", " << spread()["c"];

  b.Signal(SIGCONT);
  ASSERT_TRUE(
      WaitFor([&] { return b.ReadLog().find("\"reason\":\"lease lost\"") != std::string::npos; },
              Clock::now() + seconds(5)))
      << b.ReadLog();
  // The first thing b printed on waking, before its first step: it may not publish and
  // believes it owns nothing, though it still lists the shards it held.
  const auto woke = Lines(b.ReadLog().substr(before_stop));
  ASSERT_FALSE(woke.empty());
  EXPECT_EQ(woke.front().value("may_publish", true), false) << woke.front().dump();
  EXPECT_TRUE(woke.front().at("owns").empty()) << woke.front().dump();
  EXPECT_EQ(woke.front().at("held").size(), 8u) << woke.front().dump();
  int lost = 0;
  for (const auto& j : woke) lost += j.value("reason", "") == "lease lost";
  EXPECT_EQ(lost, 8);
  // And it rejoins.
  EXPECT_TRUE(WaitFor([&] { return spread() == even; }, Clock::now() + seconds(10)));
}

}  // namespace
}  // namespace aemc::cluster
