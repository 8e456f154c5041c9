// aemc-server against a real mosquitto (one per test, on a free loopback port): commands with
// their fields and MQTT 5 expiry, echoes, targets (retained, resumed by a restarted daemon),
// bad input counted, broker restarts, start before the broker, SIGTERM and exit codes.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/stat.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <memory>
#include <thread>
#include <vector>

#include "aemc/mqtt/paho_transport.h"
#include "aemc/proto/codec.h"
#include "aemc/server/server.h"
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

const char kMeas[] = "aemc/v1/plant/p1/meas";
const char kCmd[] = "aemc/v1/plant/p1/cmd";
const char kTarget[] = "aemc/v1/plant/p1/target";
const char kState[] = "aemc/v1/plant/p1/state";
const char kStatus[] = "aemc/v1/server/s1/status";
const char kCounters[] = "aemc/v1/server/s1/counters";

nlohmann::json DaemonJson(const MosquittoBroker& broker) {
  nlohmann::json j = testing::ConfigJson();
  j["broker"] = {
      {"uri", broker.uri()}, {"reconnect_min_s", 1}, {"reconnect_max_s", 1}, {"keepalive_s", 5}};
  j["plants"][0]["command"]["valid_us"] = 2500000;
  return j;
}

// The library in-process with the real Paho transport, one connection per worker.
class Daemon {
 public:
  explicit Daemon(const ServerConfig& c)
      : server_(std::make_unique<Server>(c, PahoTransportFactory(MakeClientOptions(c)))) {
    EXPECT_TRUE(server_->Start());
    runner_ = std::thread([this] { server_->Run(); });
  }
  ~Daemon() { Stop(); }
  void Stop() {
    if (!server_) return;
    server_->RequestStop();
    runner_.join();
    server_->Stop();
    server_.reset();
  }
  Server& server() { return *server_; }

 private:
  std::unique_ptr<Server> server_;
  std::thread runner_;
};

std::string Meas(std::uint64_t seq, std::int64_t t_us, double y = 0.0,
                 std::optional<proto::Applied> applied = std::nullopt) {
  proto::Meas m;
  m.seq = seq;
  m.t_us = t_us;
  m.y = {y};
  m.applied = applied;
  return proto::encode(m);
}

bool IsStatus(const ReceivedMessage& m, proto::Status::State s) {
  if (m.topic != kStatus) return false;
  auto st = proto::decode_status(m.payload);
  return st.ok() && st.value().state == s;
}

std::unique_ptr<TestMqttClient> Client(const MosquittoBroker& b, const std::string& id) {
  auto c = std::make_unique<TestMqttClient>(b.uri(), id);
  c->Connect();
  c->Subscribe("aemc/v1/#", 1);
  return c;
}

// Waits for the daemon's retained online status: its subscriptions are in place by then (the
// broker handles its SUBSCRIBE before the status it publishes next).
void WaitOnline(TestMqttClient& c, std::size_t from = 0) {
  ASSERT_TRUE(
      c.WaitFor([](const ReceivedMessage& m) { return IsStatus(m, proto::Status::State::kOnline); },
                seconds(10), from))
      << "the daemon did not come online";
}

std::optional<proto::Cmd> WaitCmd(TestMqttClient& c, std::size_t from,
                                  std::optional<std::uint64_t> in_reply_to = std::nullopt,
                                  milliseconds timeout = milliseconds(5000)) {
  auto m = c.WaitFor(
      [&](const ReceivedMessage& r) {
        if (r.topic != kCmd) return false;
        auto d = proto::decode_cmd(r.payload, proto::Limits{});
        return d.ok() && (!in_reply_to || d.value().in_reply_to == *in_reply_to);
      },
      timeout, from);
  if (!m) return std::nullopt;
  return proto::decode_cmd(m->payload, proto::Limits{}).value();
}

TEST(ServerIntegration, MeasurementInCommandOutWithExpiryThenEchoLearned) {
  MosquittoBroker broker;
  broker.Start();
  auto client = Client(broker, "it-plant");
  Daemon d(testing::Config(DaemonJson(broker)));
  WaitOnline(*client);

  std::size_t mark = client->Mark();
  client->Publish(kMeas, Meas(1, 1000000));
  const auto first =
      client->WaitFor([](const ReceivedMessage& m) { return m.topic == kCmd; }, seconds(5), mark);
  ASSERT_TRUE(first.has_value());
  EXPECT_EQ(first->qos, 0);
  EXPECT_FALSE(first->retained);
  ASSERT_TRUE(first->message_expiry_s.has_value()) << "no MQTT 5 message expiry property";
  // ceil(2.5 s) = 3 s when published; the broker passes on what is left of it.
  EXPECT_GE(*first->message_expiry_s, 2u);
  EXPECT_LE(*first->message_expiry_s, 3u);
  auto c1 = proto::decode_cmd(first->payload, proto::Limits{});
  ASSERT_TRUE(c1.ok()) << first->payload;
  // Seqs start at the daemon's wall clock in us since the epoch (after 2020-01-01 here).
  EXPECT_GT(c1.value().seq, 1577836800000000u);
  EXPECT_EQ(c1.value().in_reply_to, 1u);
  EXPECT_EQ(c1.value().apply_at_us, 0);
  EXPECT_EQ(c1.value().valid_us, 2500000);
  EXPECT_EQ(c1.value().u.size(), 1u);

  // The plant applies each command on arrival, 100 ms after the stamp it answered, and echoes
  // it in the next sample (140 ms apart). The delay is learned from trim + 1 = 9 such exact
  // echoes (window 64: docs/config-server.md); with exactly 9 in, the offset is the largest of
  // them, and the next command carries send + offset + margin, exactly.
  std::vector<proto::Cmd> cmds{c1.value()};
  std::int64_t offset = INT64_MIN;
  for (std::uint64_t k = 1; k <= 9; ++k) {
    const std::int64_t stamp = 1000000 + static_cast<std::int64_t>(k - 1) * 140000;
    const std::int64_t applied = stamp + 100000;
    const proto::Cmd& c = cmds.back();
    offset = std::max(offset, applied - c.t_us);
    mark = client->Mark();
    client->Publish(kMeas, Meas(k + 1, stamp + 140000, 0.0, proto::Applied{c.seq, applied}));
    const auto next = WaitCmd(*client, mark, k + 1);
    ASSERT_TRUE(next.has_value()) << k;
    EXPECT_EQ(next->seq, c.seq + 1);
    EXPECT_EQ(next->apply_at_us == 0, k < 9) << k;
    cmds.push_back(*next);
  }
  EXPECT_EQ(cmds.back().apply_at_us - cmds.back().t_us, offset + 20000);
}

// Two workers, two connections (client ids <id>-w0 and <id>-w1, so the broker keeps both): each
// plant is answered once, by its own worker, and an undeclared one is counted by worker 0.
TEST(ServerIntegration, OneConnectionPerWorker) {
  MosquittoBroker broker;
  broker.Start();
  auto client = Client(broker, "it-plant");
  nlohmann::json j = DaemonJson(broker);
  j["plants"].push_back(j["plants"][0]);
  j["plants"][1]["id"] = "p2";
  j["counters_log_period_s"] = 0.2;
  j["watch_undeclared_plants"] = true;  // the ghost below is delivered and counted
  Daemon d(testing::Config(j));
  WaitOnline(*client);
  ASSERT_EQ(d.server().workers(), 2u);
  // The online status comes with worker 0's connection; worker 1 may subscribe a moment later,
  // and a measurement before that is not delivered to it. Probe each plant until answered.
  const auto prime = [&](const std::string& meas, const std::string& cmd) {
    for (std::uint64_t seq = 1; seq <= 50; ++seq) {
      const std::size_t at = client->Mark();
      client->Publish(meas, Meas(seq, 1000000 + static_cast<std::int64_t>(seq) * 40000));
      if (client->WaitFor([&](const ReceivedMessage& m) { return m.topic == cmd; },
                          milliseconds(100), at)) {
        return seq + 1;
      }
    }
    return std::uint64_t{0};
  };
  const std::uint64_t s1 = prime(kMeas, kCmd);
  const std::uint64_t s2 = prime("aemc/v1/plant/p2/meas", "aemc/v1/plant/p2/cmd");
  ASSERT_GT(s1, 0u);
  ASSERT_GT(s2, 0u);
  std::this_thread::sleep_for(milliseconds(200));  // replies to earlier probes are in
  std::size_t mark = client->Mark();
  const auto stamp = [](std::uint64_t seq) {
    return 1000000 + static_cast<std::int64_t>(seq) * 40000;
  };
  client->Publish(kMeas, Meas(s1, stamp(s1)));
  client->Publish("aemc/v1/plant/p2/meas", Meas(s2, stamp(s2)));
  client->Publish("aemc/v1/plant/ghost/meas", Meas(1, 1000000));
  ASSERT_TRUE(WaitCmd(*client, mark, s1));
  ASSERT_TRUE(
      client->WaitFor([](const ReceivedMessage& m) { return m.topic == "aemc/v1/plant/p2/cmd"; },
                      seconds(5), mark));
  auto unknown = [](const ReceivedMessage& m) {
    if (m.topic != kCounters) return false;
    const auto c = nlohmann::json::parse(m.payload, nullptr, false);
    return !c.is_discarded() && c["server"]["unknown_plant"] == 1;
  };
  EXPECT_TRUE(client->WaitFor(unknown, seconds(5), mark)) << "unknown_plant never counted";
  std::this_thread::sleep_for(milliseconds(200));
  int p1 = 0, p2 = 0;  // replies to the measured pair: one each
  const auto all = client->Messages();
  for (std::size_t i = mark; i < all.size(); ++i) {
    p1 += all[i].topic == kCmd;
    p2 += all[i].topic == "aemc/v1/plant/p2/cmd";
  }
  EXPECT_EQ(p1, 1);
  EXPECT_EQ(p2, 1);
  const ServerCounters c = d.server().counters();
  EXPECT_EQ(c.transport.connects, 2u);  // no client id clash: nobody was kicked out
  EXPECT_EQ(c.transport.connection_losses, 0u);
  EXPECT_EQ(c.transport.nodelay_failures, 0u);
}

TEST(ServerIntegration, TargetChangesTheCommandAndARestartedDaemonResumesIt) {
  MosquittoBroker broker;
  broker.Start();
  auto client = Client(broker, "it-plant");
  const ServerConfig cfg = testing::Config(DaemonJson(broker));
  std::uint64_t last_seq = 0;
  {
    Daemon d(cfg);
    WaitOnline(*client);
    std::size_t mark = client->Mark();
    client->Publish(kMeas, Meas(1, 1000000));
    auto c = WaitCmd(*client, mark, 1);
    ASSERT_TRUE(c.has_value());
    EXPECT_NEAR(c->u[0], 0.0, 1e-9);
    proto::Target t;
    t.r = 1.0;
    client->Publish(kTarget, proto::encode(t), 1, true);
    // The target reaches the same worker before the next measurement (same connection order).
    mark = client->Mark();
    client->Publish(kMeas, Meas(2, 1040000));
    c = WaitCmd(*client, mark, 2);
    ASSERT_TRUE(c.has_value());
    EXPECT_GT(c->u[0], 1.0);
    last_seq = c->seq;
  }
  // A new daemon gets the retained target on subscription and uses it from its first command.
  const std::size_t before = client->Mark();
  Daemon d2(cfg);
  WaitOnline(*client, before);
  const std::size_t mark = client->Mark();
  client->Publish(kMeas, Meas(1, 5000000));
  const auto c = WaitCmd(*client, mark, 1);
  ASSERT_TRUE(c.has_value());
  EXPECT_GT(c->u[0], 1.0);
  // Numbered above the previous daemon, so a plant's command buffer takes it at once.
  EXPECT_GT(c->seq, last_seq);
}

TEST(ServerIntegration, BadInputIsRejectedCountedAndTheNextGoodOneServed) {
  MosquittoBroker broker;
  broker.Start();
  auto client = Client(broker, "it-plant");
  nlohmann::json j = DaemonJson(broker);
  j["state_rate_hz"] = 20;
  j["counters_log_period_s"] = 0.2;
  j["watch_undeclared_plants"] = true;  // the ghost below is delivered and counted
  Daemon d(testing::Config(j));
  WaitOnline(*client);
  std::size_t mark = client->Mark();
  client->Publish(kMeas, Meas(1, 1000000));
  const auto c1 = WaitCmd(*client, mark, 1);
  ASSERT_TRUE(c1.has_value());
  const std::string good2 = Meas(2, 1040000);
  const std::vector<std::pair<std::string, std::string>> bad = {
      {"rejected_malformed_json", "{\"v\":1,\"seq\":2"},
      {"rejected_wrong_version", "{\"v\":2,\"seq\":2,\"t_us\":1040000,\"y\":[0.0]}"},
      {"rejected_missing_field", "{\"v\":1,\"seq\":2,\"t_us\":1040000}"},
      {"rejected_non_finite", "{\"v\":1,\"seq\":2,\"t_us\":1040000,\"y\":[1e999]}"},
      {"rejected_wrong_size", "{\"v\":1,\"seq\":2,\"t_us\":1040000,\"y\":[0.0,1.0]}"},
      {"rejected_stamp_backwards", "{\"v\":1,\"seq\":2,\"t_us\":999999,\"y\":[0.0]}"},
      {"duplicates", Meas(1, 1000000)},
      {"rejected_too_large", good2 + std::string(1100, ' ')},
  };
  for (const auto& b : bad) client->Publish(kMeas, b.second);
  client->Publish(kMeas, "{\"v\":1,\"seq\":2,\"t_us\":1040000,\"y\":[NaN]}");
  client->Publish("aemc/v1/plant/ghost/meas", good2);
  mark = client->Mark();
  client->Publish(kMeas, good2);
  // The good one is answered as if nothing had happened in between: the next command, for seq 2.
  const auto c2 = WaitCmd(*client, mark, 2);
  ASSERT_TRUE(c2.has_value());
  EXPECT_EQ(c2->seq, c1->seq + 1);

  auto counted = [&](const ReceivedMessage& m) {
    if (m.topic != kState) return false;
    auto st = proto::decode_state(m.payload, proto::Limits{});
    if (!st.ok()) return false;
    const auto& c = st.value().counters;
    for (const auto& b : bad) {
      // The NaN literal is malformed JSON too.
      if (c.at(b.first) != (b.first == "rejected_malformed_json" ? 2u : 1u)) return false;
    }
    return c.at("processed") == 2 && c.at("received") == 11 && c.at("commands_sent") == 2;
  };
  EXPECT_TRUE(client->WaitFor(counted, seconds(5), mark)) << "state counters never matched";
  auto unknown = [](const ReceivedMessage& m) {
    if (m.topic != kCounters) return false;
    const auto c = nlohmann::json::parse(m.payload, nullptr, false);
    return !c.is_discarded() && c["server"]["unknown_plant"] == 1;
  };
  EXPECT_TRUE(client->WaitFor(unknown, seconds(5), mark)) << "unknown_plant never counted";
}

// Publishes a measurement every 100 ms until a command answers; returns how long that took.
std::optional<milliseconds> TimeToCommand(const MosquittoBroker& broker, std::uint64_t* seq,
                                          milliseconds timeout) {
  const auto start = std::chrono::steady_clock::now();
  TestMqttClient c(broker.uri(), "it-plant-" + std::to_string(*seq));
  c.Connect();
  c.Subscribe(kCmd, 0);
  while (std::chrono::steady_clock::now() - start < timeout) {
    ++*seq;
    const std::size_t mark = c.Mark();
    c.Publish(kMeas, Meas(*seq, 1000000 + static_cast<std::int64_t>(*seq) * 40000));
    if (WaitCmd(c, mark, *seq, milliseconds(100))) {
      return std::chrono::duration_cast<milliseconds>(std::chrono::steady_clock::now() - start);
    }
  }
  return std::nullopt;
}

TEST(ServerIntegration, BrokerKilledOrStoppedAndRestartedTheDaemonResumes) {
  MosquittoBroker broker;
  broker.Start();
  Daemon d(testing::Config(DaemonJson(broker)));
  std::uint64_t seq = 0;
  ASSERT_TRUE(TimeToCommand(broker, &seq, seconds(10)));
  for (const bool crash : {true, false}) {
    SCOPED_TRACE(crash ? "SIGKILL" : "SIGTERM");
    if (crash) {
      broker.Kill();
    } else {
      broker.Stop();
    }
    std::this_thread::sleep_for(milliseconds(300));
    broker.Start();
    const auto restarted = std::chrono::steady_clock::now();
    // A fresh broker knows nothing: the daemon must reconnect, re-subscribe and resume.
    ASSERT_TRUE(TimeToCommand(broker, &seq, seconds(12))) << "no command after the restart";
    const auto took =
        std::chrono::duration_cast<milliseconds>(std::chrono::steady_clock::now() - restarted);
    std::printf("%s: served again %lld ms after the broker restart\n",
                crash ? "SIGKILL" : "SIGTERM", static_cast<long long>(took.count()));
    // Paho's 1 s reconnect interval plus Paho C 1.3.12's slow connect (its 1 s socket poll,
    // eclipse-paho/paho.mqtt.c#1430): typically 2 to 5 s.
    EXPECT_LT(took.count(), 8000);
    // And its online status is retained again on the new broker.
    TestMqttClient watcher(broker.uri(), "it-watcher");
    watcher.Connect();
    watcher.Subscribe(kStatus, 1);
    const auto st = watcher.WaitForTopic(kStatus, seconds(2));
    ASSERT_TRUE(st.has_value());
    EXPECT_TRUE(st->retained);
    EXPECT_TRUE(IsStatus(*st, proto::Status::State::kOnline));
  }
  EXPECT_GE(d.server().counters().transport.connects, 3u);
}

TEST(ServerIntegration, DaemonStartedBeforeTheBrokerConnectsWhenItAppears) {
  MosquittoBroker broker;  // port chosen, not started
  Daemon d(testing::Config(DaemonJson(broker)));
  std::this_thread::sleep_for(milliseconds(1200));
  broker.Start();
  std::uint64_t seq = 0;
  const auto took = TimeToCommand(broker, &seq, seconds(12));
  ASSERT_TRUE(took.has_value());
  EXPECT_LT(took->count(), 8000);
  EXPECT_GE(d.server().counters().transport.connect_failures, 1u);
}

TEST(ServerIntegration, BinaryServesSigtermLeavesOfflineAndAKillTheWill) {
  MosquittoBroker broker;
  broker.Start();
  aemc::test::TempDir dir;
  const std::string config = dir.Write("server.json", DaemonJson(broker).dump(2));
  auto client = Client(broker, "it-plant");
  aemc::test::Subprocess daemon({AEMC_SERVER_EXE, "--config", config, "--log-level", "debug"},
                                dir.path() + "/server.log");
  WaitOnline(*client);
  const std::size_t mark = client->Mark();
  client->Publish(kMeas, Meas(1, 1000000));
  ASSERT_TRUE(WaitCmd(*client, mark, 1)) << daemon.ReadLog();
  daemon.Signal(SIGTERM);
  const auto rc = daemon.Wait(seconds(10));
  ASSERT_TRUE(rc.has_value()) << "no exit after SIGTERM\n" << daemon.ReadLog();
  EXPECT_EQ(*rc, 0) << daemon.ReadLog();
  EXPECT_NE(daemon.ReadLog().find("SIGTERM"), std::string::npos);
  TestMqttClient late(broker.uri(), "it-late");
  late.Connect();
  late.Subscribe(kStatus, 1);
  const auto st = late.WaitForTopic(kStatus, seconds(3));
  ASSERT_TRUE(st.has_value()) << "no retained server status";
  EXPECT_TRUE(st->retained);
  EXPECT_TRUE(IsStatus(*st, proto::Status::State::kOffline)) << st->payload;

  // Killed without a chance to say goodbye: the broker publishes the last will, the same
  // retained offline status.
  const std::size_t mark2 = client->Mark();
  aemc::test::Subprocess killed({AEMC_SERVER_EXE, "--config", config}, dir.path() + "/k.log");
  WaitOnline(*client, mark2);
  const std::size_t mark3 = client->Mark();
  killed.Kill();
  ASSERT_TRUE(client->WaitFor(
      [](const ReceivedMessage& m) { return IsStatus(m, proto::Status::State::kOffline); },
      seconds(5), mark3))
      << "no last will";
  TestMqttClient later(broker.uri(), "it-later");
  later.Connect();
  later.Subscribe(kStatus, 1);
  const auto will = later.WaitForTopic(kStatus, seconds(3));
  ASSERT_TRUE(will.has_value());
  EXPECT_TRUE(will->retained);
  EXPECT_TRUE(IsStatus(*will, proto::Status::State::kOffline)) << will->payload;
}

// The transport on its own: publishes beyond max_inflight are refused, not queued; a
// subscription made while connected takes effect at once; Stop() sends the final message.
TEST(ServerIntegration, PahoTransportBoundsInFlightPublishes) {
  MosquittoBroker broker;
  broker.Start();
  mqtt::ClientOptions o;
  o.uri = broker.uri();
  o.client_id = "it-transport";
  o.max_inflight = 2;
  auto t = mqtt::MakePahoTransport(o);
  std::atomic<int> got{0};
  t->SetMessageHandler([&](mqtt::Message&& m) {
    if (m.topic == "x/echo") ++got;
  });
  t->Start();
  ASSERT_TRUE(t->WaitConnected(seconds(10)));
  t->Subscribe("x/echo", 1);
  int ok = 0, refused = 0;
  for (int k = 0; k < 2000; ++k) {
    const mqtt::PublishResult r = t->Publish("x/load", std::string(256, 'x'), 1, false);
    ok += r == mqtt::PublishResult::kOk;
    refused += r == mqtt::PublishResult::kBackpressure;
  }
  EXPECT_GE(ok, 2);
  EXPECT_GT(refused, 0);
  EXPECT_EQ(t->counters().publish_backpressure, static_cast<std::uint64_t>(refused));
  // In-flight publishes complete and free their slots.
  bool freed = false;
  for (int k = 0; k < 200 && !freed; ++k) {
    std::this_thread::sleep_for(milliseconds(10));
    freed = t->Publish("x/echo", "1", 1, false) == mqtt::PublishResult::kOk;
  }
  EXPECT_TRUE(freed);
  for (int k = 0; k < 200 && got == 0; ++k) std::this_thread::sleep_for(milliseconds(10));
  EXPECT_GE(got.load(), 1);  // the subscription made after connecting works
  TestMqttClient watcher(broker.uri(), "it-watch");
  watcher.Connect();
  watcher.Subscribe("x/bye", 1);
  t->Stop(mqtt::Message{"x/bye", "done", 1, true, 0}, seconds(3));
  EXPECT_FALSE(t->connected());
  EXPECT_EQ(t->Publish("x/echo", "late", 0, false), mqtt::PublishResult::kNotConnected);
  const auto bye = watcher.WaitForTopic("x/bye", seconds(3));
  ASSERT_TRUE(bye.has_value());
  EXPECT_EQ(bye->payload, "done");
}

void RunTool(const std::vector<std::string>& argv, const std::string& log) {
  aemc::test::Subprocess p(argv, log);
  const auto rc = p.Wait(seconds(30));
  ASSERT_TRUE(rc.has_value() && *rc == 0) << argv[0] << " failed:\n" << p.ReadLog();
}

// TLS with a test CA and user/password authentication on the broker: the daemon's options
// connect; a wrong password or an unverifiable certificate does not.
TEST(ServerIntegration, TlsAndCredentials) {
  aemc::test::TempDir dir;
  const std::string d = dir.path();
  const std::string ec = "ec_paramgen_curve:prime256v1";
  const std::string ext = dir.Write("san.ext", "subjectAltName=IP:127.0.0.1\n");
  RunTool({"/usr/bin/openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", ec, "-nodes", "-keyout",
           d + "/ca.key", "-out", d + "/ca.crt", "-days", "2", "-subj", "/CN=aemc-test-ca"},
          d + "/ssl1.log");
  RunTool({"/usr/bin/openssl", "req", "-newkey", "ec", "-pkeyopt", ec, "-nodes", "-keyout",
           d + "/server.key", "-out", d + "/server.csr", "-subj", "/CN=127.0.0.1"},
          d + "/ssl2.log");
  RunTool(
      {"/usr/bin/openssl", "x509", "-req", "-in", d + "/server.csr", "-CA", d + "/ca.crt", "-CAkey",
       d + "/ca.key", "-CAcreateserial", "-out", d + "/server.crt", "-days", "2", "-extfile", ext},
      d + "/ssl3.log");
  dir.Write("passwd", "");
  RunTool({"/usr/bin/mosquitto_passwd", "-b", d + "/passwd", "aemc", "s3cret"}, d + "/pw.log");
  // mosquitto drops root privileges before reading some of these.
  for (const char* f : {"", "/ca.crt", "/server.crt", "/server.key", "/passwd"}) {
    ::chmod((d + f).c_str(), f[0] == '\0' ? 0755 : 0644);
  }
  aemc::test::MosquittoOptions mo;
  mo.allow_anonymous = false;
  mo.extra_config = "cafile " + d + "/ca.crt\ncertfile " + d + "/server.crt\nkeyfile " + d +
                    "/server.key\npassword_file " + d + "/passwd\n";
  MosquittoBroker broker(mo);
  broker.Start();
  nlohmann::json j = DaemonJson(broker);
  j["broker"]["uri"] = "ssl://127.0.0.1:" + std::to_string(broker.port());
  j["broker"]["username"] = "aemc";
  j["broker"]["password_file"] = dir.Write("good.pw", "s3cret\n");
  j["broker"]["tls"] = {{"ca_file", d + "/ca.crt"}};
  std::string error;  // the transport's account of the last failed attempt
  auto connects = [&](const nlohmann::json& cfg, milliseconds wait) {
    auto t = mqtt::MakePahoTransport(MakeClientOptions(testing::Config(cfg)));
    t->Start();
    const bool ok = t->WaitConnected(wait);
    error = t->last_connect_error();
    std::printf("%s: %s\n", ok ? "connected" : "refused", error.c_str());
    return ok;
  };
  EXPECT_TRUE(connects(j, seconds(10))) << broker.ReadLog();
  EXPECT_EQ(error, "");
  // Issue 11 item 5: the operator is told the broker refused the credentials, with the
  // reason code and its meaning (mosquitto 2.0 answers 135, Not authorized), and which fields.
  nlohmann::json wrong = j;
  wrong["broker"]["password_file"] = dir.Write("bad.pw", "guess\n");
  EXPECT_FALSE(connects(wrong, seconds(3)));
  EXPECT_NE(error.find("the broker refused the connection: reason code 135 (Not authorized)"),
            std::string::npos) << error;
  EXPECT_NE(error.find("broker.password_file"), std::string::npos) << error;
  nlohmann::json untrusted = j;
  untrusted["broker"]["tls"] = nlohmann::json::object();  // system CAs: the test CA is unknown
  EXPECT_FALSE(connects(untrusted, seconds(3)));
  // The cause named (OpenSSL's words, found by the transport's own handshake).
  // (mosquitto sends the test CA along: OpenSSL says "self-signed certificate in certificate
  // chain"; without it, "unable to get local issuer certificate".)
  EXPECT_NE(error.find("TLS certificate verify failed: "), std::string::npos) << error;
  EXPECT_NE(error.find("(check broker.tls.ca_file: none given, the system trust store was used)"),
            std::string::npos)
      << error;
  // The certificate names 127.0.0.1 only: "localhost" does not match it.
  nlohmann::json wrong_host = j;
  wrong_host["broker"]["uri"] = "ssl://localhost:" + std::to_string(broker.port());
  EXPECT_FALSE(connects(wrong_host, seconds(3)));
  EXPECT_NE(error.find("TLS certificate verify failed: hostname mismatch (the broker certificate "
                       "does not name \"localhost\""),
            std::string::npos)
      << error;
  untrusted["broker"]["tls"] = {{"verify", false}};  // unless verification is off
  EXPECT_TRUE(connects(untrusted, seconds(10))) << broker.ReadLog();
}

TEST(ServerIntegration, ExitCodes) {
  aemc::test::TempDir dir;
  auto run = [&](const std::vector<std::string>& args) {
    std::vector<std::string> argv = {AEMC_SERVER_EXE};
    argv.insert(argv.end(), args.begin(), args.end());
    aemc::test::Subprocess p(argv, dir.path() + "/run.log");
    const auto rc = p.Wait(seconds(15));
    return std::make_pair(rc.value_or(-1), p.ReadLog());
  };
  EXPECT_EQ(run({"--version"}).first, 0);
  EXPECT_NE(run({"--version"}).second.find("aemc-server"), std::string::npos);
  EXPECT_EQ(run({"--help"}).first, 0);
  EXPECT_EQ(run({}).first, 2);  // --config is required
  EXPECT_EQ(run({"--config", "x.json", "--frobnicate"}).first, 2);
  EXPECT_EQ(run({"--config", AEMC_SOURCE_DIR "/config/server.json", "--broker", "nonsense"}).first,
            2);
  EXPECT_EQ(run({"--config", dir.path() + "/missing.json"}).first, 3);
  nlohmann::json bad = testing::ConfigJson();
  bad["plants"][0]["timing"]["mode"] = "tick";
  const auto r3 = run({"--config", dir.Write("bad.json", bad.dump())});
  EXPECT_EQ(r3.first, 3);
  EXPECT_NE(r3.second.find("plants[0].timing.mode"), std::string::npos) << r3.second;
  // Nothing listens on this port: with --require-broker the daemon gives up (code 4).
  nlohmann::json lonely = testing::ConfigJson();
  lonely["broker"] = {{"uri", "tcp://127.0.0.1:" + std::to_string(aemc::test::FreeLoopbackPort())}};
  const auto r4 = run({"--config", dir.Write("lonely.json", lonely.dump()), "--require-broker"});
  EXPECT_EQ(r4.first, 4) << r4.second;
}

}  // namespace
}  // namespace aemc::server
