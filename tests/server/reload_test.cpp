// aemc-server's SIGHUP reload against a real mosquitto (a free loopback port): the binary
// starts with plants p1, p2, p3; the test's plant side measures p1..p4 every 50 ms (p4 is not
// declared yet, so the broker does not deliver its measurements). One reload then adds p4,
// changes p2's control eigenvalues, removes p3 and leaves p1 as it is; two bad files (an
// invalid field, a field that needs a restart) are refused, counted and change nothing.
// Checkpoints are on, so the changed plant's new session starts warm.
#include <gtest/gtest.h>
#include <signal.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "aemc/proto/codec.h"
#include "aemc/test/mosquitto_broker.h"
#include "aemc/test/mqtt_client.h"
#include "aemc/test/subprocess.h"
#include "server_test_util.h"

namespace aemc::server {
namespace {

using aemc::test::MosquittoBroker;
using aemc::test::ReceivedMessage;
using aemc::test::TestMqttClient;
using std::chrono::milliseconds;
using std::chrono::seconds;
using Clock = std::chrono::steady_clock;

std::string Topic(const std::string& id, const char* kind) {
  return "aemc/v1/plant/" + id + "/" + kind;
}

nlohmann::json Plant(const std::string& id) {
  nlohmann::json p = testing::PlantJson(id);
  p["command"]["valid_us"] = 2500000;
  return p;
}

nlohmann::json Config(const MosquittoBroker& broker, const std::vector<nlohmann::json>& plants) {
  nlohmann::json j = testing::ConfigJson();
  j["broker"] = {
      {"uri", broker.uri()}, {"reconnect_min_s", 1}, {"reconnect_max_s", 1}, {"keepalive_s", 5}};
  j["state_rate_hz"] = 10;
  j["counters_log_period_s"] = 0.2;
  // A changed plant's new session warms from its old one's last checkpoint.
  j["checkpoint"] = {{"rate_hz", 5.0}, {"expiry_s", 10.0}, {"wait_s", 2.0}};
  j["plants"] = plants;
  return j;
}

// The plant side: measurements of every id every 50 ms, stamps on its own clock, from one
// connection; stopped (and joined) by the destructor.
class Feeder {
 public:
  Feeder(const MosquittoBroker& broker, std::vector<std::string> ids)
      : client_(broker.uri(), "reload-plants"), ids_(std::move(ids)) {
    client_.Connect();
    thread_ = std::thread([this] {
      const auto t0 = Clock::now();
      std::uint64_t seq = 0;
      while (!stop_) {
        ++seq;
        const std::int64_t t_us =
            1000000 +
            std::chrono::duration_cast<std::chrono::microseconds>(Clock::now() - t0).count();
        proto::Meas m;
        m.seq = seq;
        m.t_us = t_us;
        m.y = {0.01};
        for (const auto& id : ids_) client_.Publish(Topic(id, "meas"), proto::encode(m));
        std::this_thread::sleep_for(milliseconds(50));
      }
    });
  }
  ~Feeder() {
    stop_ = true;
    thread_.join();
  }

 private:
  TestMqttClient client_;
  std::vector<std::string> ids_;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

// The commands of `id` received from message index `from` on.
std::vector<proto::Cmd> Cmds(const TestMqttClient& c, const std::string& id, std::size_t from = 0) {
  std::vector<proto::Cmd> v;
  const std::vector<ReceivedMessage> all = c.Messages();
  for (std::size_t i = from; i < all.size(); ++i) {
    if (all[i].topic != Topic(id, "cmd")) continue;
    auto d = proto::decode_cmd(all[i].payload, proto::Limits{});
    if (d.ok()) v.push_back(d.value());
  }
  return v;
}

// The newest counters message from index `from` on (null if none).
nlohmann::json LastCounters(const TestMqttClient& c, std::size_t from = 0) {
  const std::vector<ReceivedMessage> all = c.Messages();
  for (std::size_t i = all.size(); i-- > from;) {
    if (all[i].topic == "aemc/v1/server/s1/counters") return nlohmann::json::parse(all[i].payload);
  }
  return nullptr;
}

// A counters message from index `from` on (waiting up to 3 s).
nlohmann::json WaitCounters(TestMqttClient& c, std::size_t from) {
  const auto m = c.WaitForTopic("aemc/v1/server/s1/counters", seconds(3), from);
  if (!m) return nullptr;
  return nlohmann::json::parse(m->payload);
}

// Whether `id`'s state from index `from` on shows the control eigenvalues `rad_s` mapped with
// the zero-order hold at the state's own T_s (z = exp(lambda T_s), the design's "exact"
// mapping, the default: control/poles.h), within 1e-3 (about 1/50 of the gap between the
// old and new sets at T_s = 50 ms), waiting up to 3 s for one.
bool WaitEigenvalues(TestMqttClient& c, const std::string& id, std::vector<double> rad_s,
                     std::size_t from) {
  const auto m = c.WaitFor(
      [&](const ReceivedMessage& r) {
        if (r.topic != Topic(id, "state")) return false;
        const auto s = proto::decode_state(r.payload);
        if (!s.ok() || s.value().T_s <= 0.0 || s.value().eig_ctl.size() != rad_s.size()) {
          return false;
        }
        std::vector<double> got, want;
        for (const auto& z : s.value().eig_ctl) got.push_back(std::abs(z));
        for (double l : rad_s) want.push_back(std::exp(l * s.value().T_s));
        std::sort(got.begin(), got.end());
        std::sort(want.begin(), want.end());
        for (std::size_t k = 0; k < got.size(); ++k) {
          if (std::abs(got[k] - want[k]) > 1e-3) return false;
        }
        return true;
      },
      seconds(3), from);
  return m.has_value();
}

// Waits up to 5 s for `text` in the daemon's log after byte `from`; its position or npos.
std::size_t WaitLog(aemc::test::Subprocess& daemon, const std::string& text, std::size_t from) {
  const auto deadline = Clock::now() + seconds(5);
  while (Clock::now() < deadline) {
    const std::size_t at = daemon.ReadLog().find(text, from);
    if (at != std::string::npos) return at;
    std::this_thread::sleep_for(milliseconds(20));
  }
  return std::string::npos;
}

// Every command of `id` over the run numbered one above the one before: the session was never
// restarted or renumbered (a plant's buffer would also take each one).
void ExpectContiguous(const TestMqttClient& c, const std::string& id) {
  const std::vector<proto::Cmd> cmds = Cmds(c, id);
  ASSERT_FALSE(cmds.empty()) << id;
  for (std::size_t k = 1; k < cmds.size(); ++k) {
    ASSERT_EQ(cmds[k].seq, cmds[k - 1].seq + 1) << id << " command " << k;
  }
}

TEST(ServerReload, SighupAddsChangesRemovesAndRefusesBadFilesChangingNothing) {
  MosquittoBroker broker;
  broker.Start();
  aemc::test::TempDir dir;
  const std::string file =
      dir.Write("server.json", Config(broker, {Plant("p1"), Plant("p2"), Plant("p3")}).dump(2));
  TestMqttClient obs(broker.uri(), "reload-observer");
  obs.Connect();
  obs.Subscribe("aemc/v1/#", 0);
  aemc::test::Subprocess daemon({AEMC_SERVER_EXE, "--config", file, "--log-level", "info"},
                                dir.path() + "/server.log");
  Feeder feeder(broker, {"p1", "p2", "p3", "p4"});
  for (const char* id : {"p1", "p2", "p3"}) {
    ASSERT_TRUE(obs.WaitForTopic(Topic(id, "cmd"), seconds(10))) << id << "\n" << daemon.ReadLog();
  }
  // PlantJson's control eigenvalues.
  ASSERT_TRUE(WaitEigenvalues(obs, "p2", {-0.8, -1.0}, 0)) << "no state of p2 before the reload";
  const std::size_t before = obs.Mark();
  ASSERT_FALSE(WaitCounters(obs, before).is_null());
  const nlohmann::json c0 = LastCounters(obs);
  EXPECT_EQ(c0["server"]["config_reloads"], 0);
  EXPECT_EQ(c0["server"]["config_reloads_failed"], 0);
  const std::uint64_t p1_processed = c0["plants"]["p1"]["processed"];

  // p1 as it is, p2 with other control eigenvalues, p3 gone, p4 new.
  nlohmann::json p2 = Plant("p2");
  p2["controller"]["control"]["eigenvalues_rad_s"] = {-2.0, -2.5};
  dir.Write("server.json", Config(broker, {Plant("p1"), p2, Plant("p4")}).dump(2));
  const std::size_t reload = obs.Mark();
  const std::size_t log_reload = daemon.ReadLog().size();
  daemon.Signal(SIGHUP);
  ASSERT_NE(
      WaitLog(daemon, "config reloaded: added p4, removed p3, changed p2, unchanged 1", log_reload),
      std::string::npos)
      << daemon.ReadLog();
  ASSERT_TRUE(obs.WaitForTopic(Topic("p4", "cmd"), seconds(5), reload)) << "p4 got no command";
  EXPECT_TRUE(WaitEigenvalues(obs, "p2", {-2.0, -2.5}, reload)) << "p2 has not its new gains";
  // Other gains, the same state: the checkpoint fits the new config.
  EXPECT_NE(WaitLog(daemon, "plant p2: session warmed from the checkpoint", log_reload),
            std::string::npos)
      << daemon.ReadLog();
  EXPECT_FALSE(Cmds(obs, "p2", reload).empty());

  // p3: nothing delivered any more (a delivered measurement of an undeclared plant would count
  // unknown_plant), no command; the counters no longer list it.
  std::this_thread::sleep_for(milliseconds(300));  // in flight at the reload
  const std::size_t quiet = obs.Mark();
  const nlohmann::json c1 = WaitCounters(obs, quiet);
  ASSERT_FALSE(c1.is_null());
  std::this_thread::sleep_for(seconds(1));
  const nlohmann::json c2 = LastCounters(obs, quiet);
  EXPECT_TRUE(Cmds(obs, "p3", quiet).empty()) << "p3 still commanded after its removal";
  EXPECT_EQ(c2["server"]["unknown_plant"], c1["server"]["unknown_plant"]) << c2.dump();
  EXPECT_FALSE(c2["plants"].contains("p3")) << c2.dump();
  EXPECT_TRUE(c2["plants"].contains("p4")) << c2.dump();
  EXPECT_EQ(c2["server"]["config_reloads"], 1);
  // p1 untouched: its counters went on from where they were.
  EXPECT_GT(c2["plants"]["p1"]["processed"].get<std::uint64_t>(), p1_processed);

  // Bad files: refused with the field and value, counted, nothing changes.
  nlohmann::json bad = Config(broker, {Plant("p1"), p2});
  bad["plants"][0]["timing"]["mode"] = "tick";
  dir.Write("server.json", bad.dump(2));
  std::size_t log_at = daemon.ReadLog().size();
  daemon.Signal(SIGHUP);
  EXPECT_NE(WaitLog(daemon, "plants[0].timing.mode", log_at), std::string::npos)
      << daemon.ReadLog();
  nlohmann::json restart = Config(broker, {Plant("p1"), p2});
  restart["workers"] = 3;
  dir.Write("server.json", restart.dump(2));
  log_at = daemon.ReadLog().size();
  daemon.Signal(SIGHUP);
  EXPECT_NE(WaitLog(daemon, "field(s) workers changed", log_at), std::string::npos)
      << daemon.ReadLog();
  const std::size_t after_bad = obs.Mark();
  const nlohmann::json c3 = WaitCounters(obs, after_bad);
  ASSERT_FALSE(c3.is_null());
  EXPECT_EQ(c3["server"]["config_reloads"], 1);
  EXPECT_EQ(c3["server"]["config_reloads_failed"], 2);
  for (const char* id : {"p1", "p2", "p4"}) {
    EXPECT_TRUE(obs.WaitForTopic(Topic(id, "cmd"), seconds(3), after_bad)) << id;
    EXPECT_TRUE(c3["plants"].contains(id)) << id;
  }
  EXPECT_FALSE(c3["plants"].contains("p3"));
  EXPECT_TRUE(Cmds(obs, "p3", quiet).empty());

  // p1's commands were numbered on, one by one, across all of it; p2's new session numbered on
  // from its old one (a plant's buffer drops a seq not above the last it took).
  ExpectContiguous(obs, "p1");
  const std::vector<proto::Cmd> p2_cmds = Cmds(obs, "p2");
  for (std::size_t k = 1; k < p2_cmds.size(); ++k) EXPECT_GT(p2_cmds[k].seq, p2_cmds[k - 1].seq);

  daemon.Signal(SIGTERM);
  const auto rc = daemon.Wait(seconds(10));
  ASSERT_TRUE(rc.has_value()) << daemon.ReadLog();
  EXPECT_EQ(*rc, 0);
}

}  // namespace
}  // namespace aemc::server
