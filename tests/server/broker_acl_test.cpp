// The shipped hardened broker set-up (config/mosquitto-acl.conf, config/mosquitto.acl, a
// password file made with mosquitto_passwd) on a free loopback port: a plant user reaches only
// its own topics, the operator sets targets, and the daemon still controls every plant.
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <atomic>
#include <cstdio>
#include <fstream>
#include <memory>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "aemc/mqtt/paho_transport.h"
#include "aemc/proto/codec.h"
#include "aemc/server/server.h"
#include "aemc/test/subprocess.h"
#include "server_test_util.h"

namespace aemc::server {
namespace {

using std::chrono::milliseconds;
using std::chrono::seconds;

std::string ReadFile(const std::string& path) {
  std::ifstream in(path);
  std::ostringstream os;
  os << in.rdbuf();
  return os.str();
}

// Replaces the line starting with `key ` by `key value`; fails the test if there is none.
void SetLine(std::string* conf, const std::string& key, const std::string& value) {
  const std::string head = "\n" + key + " ";
  const auto p = conf->find(head);
  ASSERT_NE(p, std::string::npos) << "no \"" << key << "\" line in config/mosquitto-acl.conf";
  const auto end = conf->find('\n', p + 1);
  conf->replace(p + 1, end - p - 1, key + " " + value);
}

void RunTool(const std::vector<std::string>& argv, const std::string& log) {
  test::Subprocess p(argv, log);
  const auto rc = p.Wait(seconds(30));
  ASSERT_TRUE(rc.has_value() && *rc == 0) << argv[0] << " failed:\n" << p.ReadLog();
}

// One MQTT user (aemc::mqtt's Paho transport) that keeps what it receives.
class User {
 public:
  User(const std::string& uri, const std::string& name, const std::string& password,
       const std::vector<std::string>& subscriptions) {
    mqtt::ClientOptions o;
    o.uri = uri;
    o.client_id = "acl-" + name;
    o.username = name;
    o.password = password;
    o.reconnect_min_s = 1;
    o.reconnect_max_s = 1;
    t_ = mqtt::MakePahoTransport(o);
    t_->SetMessageHandler([this](mqtt::Message&& m) {
      std::lock_guard<std::mutex> lock(mu_);
      got_.push_back(std::move(m));
    });
    for (const auto& s : subscriptions) t_->Subscribe(s, 0);
    t_->Start();
    EXPECT_TRUE(t_->WaitConnected(seconds(10))) << name << ": " << t_->last_connect_error();
  }
  ~User() { t_->Stop(std::nullopt, seconds(2)); }

  mqtt::Transport& t() { return *t_; }
  std::size_t Count(const std::string& topic) {
    std::lock_guard<std::mutex> lock(mu_);
    std::size_t n = 0;
    for (const auto& m : got_) n += m.topic == topic;
    return n;
  }

 private:
  std::unique_ptr<mqtt::Transport> t_;
  std::mutex mu_;
  std::vector<mqtt::Message> got_;
};

std::string Meas(std::uint64_t seq) {
  proto::Meas m;
  m.seq = seq;
  m.t_us = 1000000 + static_cast<std::int64_t>(seq) * 40000;
  m.y = {0.0};
  return proto::encode(m);
}

bool WaitUntil(const std::function<bool()>& done, milliseconds timeout = milliseconds(5000)) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    if (done()) return true;
    std::this_thread::sleep_for(milliseconds(10));
  }
  return done();
}

TEST(BrokerAcl, PlantsReachOnlyTheirOwnTopicsTheOperatorSetsTargetsTheServerControls) {
  test::TempDir dir;
  const std::string d = dir.path();
  const std::vector<std::pair<std::string, std::string>> users = {
      {"aemc-server", "srv-pw"}, {"aemc-operator", "op-pw"}, {"p1", "p1-pw"}, {"p2", "p2-pw"}};
  dir.Write("aemc.passwd", "");
  for (const auto& [name, pw] : users) {
    RunTool({"/usr/bin/mosquitto_passwd", "-b", d + "/aemc.passwd", name, pw}, d + "/pw.log");
  }
  // mosquitto drops root privileges before it reads these.
  ::chmod(d.c_str(), 0755);
  const std::string acl = dir.Write("aemc.acl", ReadFile(AEMC_SOURCE_DIR "/config/mosquitto.acl"));
  ::chmod(acl.c_str(), 0644);
  ::chmod((d + "/aemc.passwd").c_str(), 0644);
  std::string conf = "\n" + ReadFile(AEMC_SOURCE_DIR "/config/mosquitto-acl.conf");
  const int port = test::FreeLoopbackPort();
  SetLine(&conf, "listener", std::to_string(port) + " 127.0.0.1");
  SetLine(&conf, "password_file", d + "/aemc.passwd");
  SetLine(&conf, "acl_file", acl);
  const std::string conf_file = dir.Write("mosquitto.conf", conf);
  test::Subprocess broker({"/usr/sbin/mosquitto", "-c", conf_file}, d + "/mosquitto.log");
  ASSERT_TRUE(WaitUntil([&] { return !broker.running() || test::CanConnect(port); }));
  ASSERT_TRUE(broker.running()) << broker.ReadLog();
  const std::string uri = "tcp://127.0.0.1:" + std::to_string(port);

  nlohmann::json j = testing::ConfigJson({"p1", "p2"});
  j["workers"] = 1;
  j["broker"] = {{"uri", uri},
                 {"username", "aemc-server"},
                 {"password_file", dir.Write("server.pw", "srv-pw\n")},
                 {"reconnect_min_s", 1},
                 {"reconnect_max_s", 1}};
  const ServerConfig cfg = testing::Config(j);
  ServerOptions so;
  so.require_broker = true;
  Server server(cfg, PahoTransportFactory(MakeClientOptions(cfg)), so);
  ASSERT_TRUE(server.Start()) << broker.ReadLog();
  std::thread runner([&] { server.Run(); });

  const std::string p = "aemc/v1/plant/";
  // p2/cmd is not p1's own; the daemon's status every plant may read.
  User p1(uri, "p1", "p1-pw", {p + "p1/cmd", p + "p2/cmd", "aemc/v1/server/s1/status"});
  User p2(uri, "p2", "p2-pw", {p + "p2/cmd"});
  User op(uri, "aemc-operator", "op-pw", {});
  auto counter = [&](const char* plant, const char* name) {
    const auto c = nlohmann::json::parse(server.CountersJson(0));
    return c["plants"][plant].value(name, std::uint64_t{0});
  };

  // The server controls p1 (the subscriptions are in place once a probe is answered).
  std::uint64_t seq = 0;
  ASSERT_TRUE(WaitUntil(
      [&] {
        p1.t().Publish(p + "p1/meas", Meas(++seq), 0, false);
        return WaitUntil([&] { return p1.Count(p + "p1/cmd") > 0; }, milliseconds(200));
      },
      seconds(10)))
      << broker.ReadLog();

  // p1 impersonates p2 and sets its own target: the broker drops both (QoS 0: silently).
  p1.t().Publish(p + "p2/meas", Meas(1), 0, false);
  p1.t().Publish(p + "p1/target", R"({"v":1,"r":0.5})", 0, false);
  // Its next own measurement, published after those, is answered: they would have arrived.
  const std::size_t before = p1.Count(p + "p1/cmd");
  p1.t().Publish(p + "p1/meas", Meas(++seq), 0, false);
  ASSERT_TRUE(WaitUntil([&] { return p1.Count(p + "p1/cmd") > before; }));
  EXPECT_EQ(counter("p2", "received"), 0u);
  EXPECT_EQ(counter("p1", "targets_received"), 0u);

  // p2 is controlled; p1 does not get p2's commands.
  ASSERT_TRUE(WaitUntil([&] {
    p2.t().Publish(p + "p2/meas", Meas(counter("p2", "received") + 1), 0, false);
    return WaitUntil([&] { return p2.Count(p + "p2/cmd") > 0; }, milliseconds(200));
  }));
  std::this_thread::sleep_for(milliseconds(200));
  EXPECT_EQ(p1.Count(p + "p2/cmd"), 0u);

  EXPECT_TRUE(WaitUntil([&] { return p1.Count("aemc/v1/server/s1/status") > 0; }));

  // The operator's target reaches the daemon.
  op.t().Publish(p + "p1/target", R"({"v":1,"r":0.5})", 1, false);
  EXPECT_TRUE(WaitUntil([&] { return counter("p1", "targets_received") == 1; }));

  // The largest packet the daemon sends grows with its plants (docs/broker.md sizes
  // max_packet_size from this).
  std::printf("counters topic: %zu bytes for 2 plants\n", server.CountersJson(0).size());

  server.RequestStop();
  runner.join();
  server.Stop();
  EXPECT_EQ(server.counters().transport.subscribe_failures, 0u);
  EXPECT_EQ(server.counters().transport.publish_error, 0u);
}

}  // namespace
}  // namespace aemc::server
