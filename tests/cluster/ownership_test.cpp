// Shard ownership with three instances in this process against a real etcd: the invariants
// are checked after every round of steps, against the instances' views and etcd's own keys.
#include "aemc/cluster/ownership.h"

#include <gtest/gtest.h>
#include <spdlog/spdlog.h>

#include <map>
#include <thread>

#include "aemc/cluster/etcd_client.h"
#include "aemc/cluster/shards.h"
#include "aemc/test/etcd_server.h"

namespace aemc::cluster {
namespace {

using Clock = Ownership::Clock;
using std::chrono::milliseconds;
using std::chrono::seconds;

constexpr int kShards = 32;  // 32 = 3 * 10 + 2: an uneven split, 11/11/10

struct Instance {
  std::string id;
  std::unique_ptr<Ownership> own;
  bool stepping = true;
  Clock::time_point last_step{};
  std::vector<ShardEvent> events;
};

class OwnershipTest : public ::testing::Test {
 protected:
  void SetUp() override {
    spdlog::set_level(spdlog::level::warn);
    etcd_.Start();
    EtcdOptions o;
    o.endpoints = {etcd_.endpoint()};
    probe_ = std::make_unique<EtcdClient>(o);
  }
  void TearDown() override { EXPECT_EQ(violations_, 0) << "invariant violations, see above"; }

  OwnershipConfig Config(const std::string& id) const {
    OwnershipConfig c;
    c.etcd_endpoints = {etcd_.endpoint()};
    c.instance_id = id;
    c.shards = kShards;
    c.lease_ttl_s = 2;
    c.publish_margin_s = 0.5;
    c.poll_interval_ms = 100;
    c.request_timeout_ms = 300;
    return c;
  }

  Instance& Add(const std::string& id) {
    auto inst = std::make_unique<Instance>();
    inst->id = id;
    inst->own = std::make_unique<Ownership>(Config(id));
    instances_.push_back(std::move(inst));
    return *instances_.back();
  }

  Instance& Get(const std::string& id) {
    for (auto& i : instances_) {
      if (i->id == id) return *i;
    }
    throw std::runtime_error("no instance " + id);
  }

  void Violation(const std::string& what) {
    if (++violations_ <= 10) ADD_FAILURE() << what;
  }

  void StepOne(Instance& inst) {
    inst.last_step = Clock::now();
    for (const ShardEvent& e : inst.own->Step(inst.last_step)) {
      inst.events.push_back(e);
      if (e.kind == ShardEvent::Kind::kAcquired && e.reason == ShardEvent::Reason::kClaimed) {
        // Fencing: every new claim of a shard carries a larger epoch than any before it.
        if (e.epoch <= max_epoch_[e.shard]) {
          Violation(inst.id + " claimed shard " + std::to_string(e.shard) + " with epoch " +
                    std::to_string(e.epoch) + " <= " + std::to_string(max_epoch_[e.shard]));
        }
        max_epoch_[e.shard] = e.epoch;
      }
    }
  }

  // One round: every stepping instance steps, then the invariants are checked.
  void Round() {
    for (auto& inst : instances_) {
      if (inst->stepping) StepOne(*inst);
    }
    Check();
  }

  // (1) No shard is believed owned (Owns: held and MayPublish) by two instances at once.
  // (2) Every such belief is backed by etcd: the key exists, bound to that instance's lease,
  //     created by that claim (create_revision == epoch).
  // (3) Whenever an instance may publish, etcd still has its lease.
  // The beliefs are taken at `now`, before the etcd reads: a key or lease etcd still has at
  // read time it also had at `now` (nobody else steps in between; only expiry could remove it).
  void Check() {
    const auto now = Clock::now();
    std::map<int, std::vector<const Instance*>> believers;
    std::vector<const Instance*> publishers;
    for (const auto& inst : instances_) {
      if (inst->own->MayPublish(now)) publishers.push_back(inst.get());
      for (int s : inst->own->OwnedShards()) {
        if (inst->own->Owns(s, now)) believers[s].push_back(inst.get());
      }
    }
    for (const auto& [shard, who] : believers) {
      if (who.size() > 1) {
        Violation("shard " + std::to_string(shard) + " owned by " + who[0]->id + " and " +
                  who[1]->id);
      }
    }
    const auto keys = probe_->RangePrefix("/aemc/shards/");
    if (!keys.ok()) return;  // etcd is down: nothing to compare with
    std::map<std::string, KeyValue> by_key;
    for (const KeyValue& kv : keys->kvs) by_key[kv.key] = kv;
    for (const auto& [shard, who] : believers) {
      for (const Instance* inst : who) {
        const auto it = by_key.find(inst->own->ShardKey(shard));
        if (it == by_key.end() || it->second.lease != inst->own->lease_id() ||
            it->second.create_revision != inst->own->Epoch(shard)) {
          Violation(inst->id + " believes it owns shard " + std::to_string(shard) +
                    " but etcd disagrees");
        }
      }
    }
    for (const Instance* inst : publishers) {
      const auto ttl = probe_->TimeToLive(inst->own->lease_id());
      if (ttl.ok() && *ttl < 0) {
        Violation(inst->id + " may publish but its lease " + std::to_string(inst->own->lease_id()) +
                  " is gone from etcd");
      }
    }
  }

  // All stepping instances may publish; etcd holds every shard, each bound to a stepping
  // instance that knows it with the same epoch; each holds exactly its fair share.
  bool Converged() {
    const auto now = Clock::now();
    std::vector<std::string> ids;
    std::map<std::int64_t, const Instance*> by_lease;
    for (const auto& inst : instances_) {
      if (!inst->stepping) continue;
      if (!inst->own->MayPublish(now)) return false;
      ids.push_back(inst->id);
      by_lease[inst->own->lease_id()] = inst.get();
    }
    const auto keys = probe_->RangePrefix("/aemc/shards/");
    if (!keys.ok() || keys->kvs.size() != static_cast<std::size_t>(kShards)) return false;
    for (const KeyValue& kv : keys->kvs) {
      const auto it = by_lease.find(kv.lease);
      if (it == by_lease.end()) return false;
      const int shard = std::stoi(kv.key.substr(std::string("/aemc/shards/").size()));
      if (it->second->own->Epoch(shard) != kv.create_revision) return false;
    }
    for (const auto& inst : instances_) {
      if (!inst->stepping) continue;
      const int quota = FairShare(kShards, ids, inst->id);
      if (static_cast<int>(inst->own->OwnedShards().size()) != quota) return false;
    }
    return true;
  }

  // Rounds until `done` or the deadline; every wait in these tests is bounded by this.
  template <class Pred>
  bool RunUntil(Pred done, Clock::time_point deadline) {
    while (Clock::now() < deadline) {
      Round();
      if (done()) return true;
      std::this_thread::sleep_for(milliseconds(20));
    }
    return false;
  }
  bool RunUntilConverged(Clock::duration timeout) {
    return RunUntil([this] { return Converged(); }, Clock::now() + timeout);
  }

  std::string Counts() const {
    std::string s;
    for (const auto& inst : instances_) {
      s += inst->id + ":" + std::to_string(inst->own->OwnedShards().size()) + " (" +
           inst->own->last_error() + ") ";
    }
    return s;
  }

  test::EtcdServer etcd_{AEMC_ETCD_EXE};
  std::unique_ptr<EtcdClient> probe_;
  std::vector<std::unique_ptr<Instance>> instances_;
  std::map<int, std::int64_t> max_epoch_;
  int violations_ = 0;
};

TEST_F(OwnershipTest, JoinsSpreadShardsEvenly) {
  Add("a");
  ASSERT_TRUE(RunUntilConverged(seconds(10))) << Counts();
  EXPECT_EQ(Get("a").own->OwnedShards().size(), static_cast<std::size_t>(kShards));
  Add("b");
  ASSERT_TRUE(RunUntilConverged(seconds(10))) << Counts();
  EXPECT_EQ(Get("a").own->OwnedShards().size(), 16u);
  Add("c");
  ASSERT_TRUE(RunUntilConverged(seconds(10))) << Counts();
  // FairShare: the two first ids in byte order take the remainder of 32 = 3 * 10 + 2.
  EXPECT_EQ(Get("a").own->OwnedShards().size(), 11u);
  EXPECT_EQ(Get("b").own->OwnedShards().size(), 11u);
  EXPECT_EQ(Get("c").own->OwnedShards().size(), 10u);
  // a gave up 16 then 5 shards, each released for rebalancing.
  int rebalanced = 0;
  for (const ShardEvent& e : Get("a").events) {
    rebalanced +=
        e.kind == ShardEvent::Kind::kReleased && e.reason == ShardEvent::Reason::kRebalance;
  }
  EXPECT_EQ(rebalanced, 21);
  // The member keys name the three.
  EXPECT_EQ(Get("c").own->members(), (std::vector<std::string>{"a", "b", "c"}));
}

TEST_F(OwnershipTest, PausedInstanceStopsPublishingLosesShardsAndRejoins) {
  for (const char* id : {"a", "b", "c"}) Add(id);
  ASSERT_TRUE(RunUntilConverged(seconds(15))) << Counts();
  // A steady state for longer than a keep-alive period (TTL / 3), so that b's publish deadline
  // comes from a keep-alive and not from its grant; nothing moves meanwhile.
  for (auto& inst : instances_) inst->events.clear();
  RunUntil([] { return false; }, Clock::now() + milliseconds(1500));
  EXPECT_TRUE(Converged()) << Counts();
  for (const auto& inst : instances_) {
    EXPECT_TRUE(inst->events.empty()) << inst->id << " moved shards in a steady state";
    EXPECT_GT(inst->own->counters().keepalives, 0u) << inst->id;
  }
  Instance& b = Get("b");
  const std::vector<int> b_shards = b.own->OwnedShards();
  const std::int64_t b_lease = b.own->lease_id();
  ASSERT_FALSE(b_shards.empty());

  // b stops stepping (as if SIGSTOPped). The others must hold all shards within TTL + 1 s of
  // b's last step (its last keep-alive was no later than that).
  b.stepping = false;
  const Clock::time_point paused = b.last_step;
  const auto ttl = seconds(b.own->granted_ttl_s());
  bool false_while_alive = false;  // b.MayPublish false while etcd still had its lease
  const bool handed = RunUntil(
      [&] {
        const bool may = b.own->MayPublish(Clock::now());
        const auto left = probe_->TimeToLive(b_lease);
        if (!may && left.ok() && *left >= 0) false_while_alive = true;
        return Converged();
      },
      paused + ttl + seconds(1));
  const double took_s = std::chrono::duration<double>(Clock::now() - paused).count();
  ASSERT_TRUE(handed) << "not handed over within TTL + 1 s: " << Counts();
  std::printf("hand-over after a pause: %.2f s after the last step (TTL %lld s)\n", took_s,
              static_cast<long long>(ttl.count()));
  EXPECT_TRUE(false_while_alive) << "b's MayPublish did not turn false before its lease expired";
  EXPECT_EQ(*probe_->TimeToLive(b_lease), -1);

  // b comes back: before its first step it already refuses to publish (deadline passed) and
  // believes it owns nothing; its first step learns the lease is gone and drops the shards.
  const auto back = Clock::now();
  EXPECT_FALSE(b.own->MayPublish(back));
  for (int s = 0; s < kShards; ++s) EXPECT_FALSE(b.own->Owns(s, back)) << s;
  EXPECT_EQ(b.own->OwnedShards(), b_shards);  // stale view, but not believed (Owns is false)
  b.stepping = true;
  b.events.clear();
  StepOne(b);
  Check();
  std::vector<int> lost;
  for (const ShardEvent& e : b.events) {
    if (e.kind == ShardEvent::Kind::kReleased && e.reason == ShardEvent::Reason::kLeaseLost) {
      lost.push_back(e.shard);
    }
  }
  EXPECT_EQ(lost, b_shards);
  EXPECT_EQ(b.own->counters().leases_lost, 1u);
  EXPECT_NE(b.own->lease_id(), b_lease);
  // And it rejoins: the spread is even again.
  ASSERT_TRUE(RunUntilConverged(seconds(10))) << Counts();
  EXPECT_EQ(b.own->OwnedShards().size(), 11u);
}

TEST_F(OwnershipTest, EtcdRestartReestablishesLeases) {
  for (const char* id : {"a", "b", "c"}) Add(id);
  ASSERT_TRUE(RunUntilConverged(seconds(15))) << Counts();
  std::map<std::string, std::map<int, std::int64_t>> before;
  for (const auto& inst : instances_) {
    for (int s : inst->own->OwnedShards()) before[inst->id][s] = inst->own->Epoch(s);
  }
  etcd_.Kill();
  RunUntil([] { return false; }, Clock::now() + milliseconds(1500));
  for (const auto& inst : instances_) {
    EXPECT_GT(inst->own->counters().keepalive_failures + inst->own->counters().poll_failures, 0u)
        << inst->id;
    EXPECT_FALSE(inst->own->last_error().empty()) << inst->id;
  }
  etcd_.Start();  // same data dir and ports
  ASSERT_TRUE(RunUntilConverged(seconds(15))) << Counts();
  int kept = 0;
  for (const auto& inst : instances_) {
    EXPECT_TRUE(inst->own->MayPublish(Clock::now())) << inst->id;
    for (int s : inst->own->OwnedShards())
      kept += before[inst->id].count(s) != 0 && before[inst->id][s] == inst->own->Epoch(s);
  }
  std::printf("after the etcd restart: %d of %d shards kept with their epoch\n", kept, kShards);
}

TEST_F(OwnershipTest, GracefulStopHandsOverAtOnce) {
  for (const char* id : {"a", "b", "c"}) Add(id);
  ASSERT_TRUE(RunUntilConverged(seconds(15))) << Counts();
  Instance& c = Get("c");
  const std::int64_t lease = c.own->lease_id();
  const std::size_t held = c.own->OwnedShards().size();
  const auto events = c.own->Stop(Clock::now());
  c.stepping = false;
  EXPECT_EQ(events.size(), held);
  for (const ShardEvent& e : events) EXPECT_EQ(e.reason, ShardEvent::Reason::kStopped);
  EXPECT_FALSE(c.own->MayPublish(Clock::now()));
  // The revoke removed c's keys at once, without waiting for the TTL.
  EXPECT_EQ(*probe_->TimeToLive(lease), -1);
  const auto left = probe_->RangePrefix("/aemc/");
  ASSERT_TRUE(left.ok()) << left.error;
  for (const KeyValue& kv : left->kvs) EXPECT_NE(kv.lease, lease);
  ASSERT_TRUE(RunUntilConverged(seconds(5))) << Counts();
  EXPECT_EQ(Get("a").own->OwnedShards().size(), 16u);
}

TEST_F(OwnershipTest, SecondInstanceWithTheSameIdClaimsNothing) {
  Add("a");
  ASSERT_TRUE(RunUntilConverged(seconds(10))) << Counts();
  auto twin = std::make_unique<Instance>();
  twin->id = "a";
  twin->own = std::make_unique<Ownership>(Config("a"));
  instances_.push_back(std::move(twin));
  Instance& t = *instances_.back();
  t.stepping = true;
  // Not part of Converged(): it is expected to hold nothing.
  const auto until = Clock::now() + milliseconds(1000);
  while (Clock::now() < until) {
    StepOne(t);
    StepOne(*instances_.front());
    Check();
    std::this_thread::sleep_for(milliseconds(20));
  }
  EXPECT_TRUE(t.own->OwnedShards().empty());
  EXPECT_GT(t.own->counters().duplicate_id, 0u);
  EXPECT_NE(t.own->last_error().find("members/a is held by lease"), std::string::npos)
      << t.own->last_error();
  EXPECT_EQ(instances_.front()->own->OwnedShards().size(), static_cast<std::size_t>(kShards));
}

}  // namespace
}  // namespace aemc::cluster
