// aemc-server (the executable) with --metrics against a real mosquitto: /readyz before the
// broker is up and after, /metrics scraped during a run and checked against the counters
// topic, bad --metrics values and a busy port refused, and systemd's notifications (READY=1
// only once subscribed, WATCHDOG=1 pings) on a unix datagram socket the test owns.
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cmath>
#include <string>
#include <thread>
#include <vector>

#include "aemc/proto/codec.h"
#include "aemc/test/mosquitto_broker.h"
#include "aemc/test/mqtt_client.h"
#include "aemc/test/subprocess.h"
#include "metrics_test_util.h"
#include "server_test_util.h"

namespace aemc::server {
namespace {

using aemc::test::MosquittoBroker;
using aemc::test::ReceivedMessage;
using aemc::test::Subprocess;
using aemc::test::TempDir;
using aemc::test::TestMqttClient;
using nlohmann::json;
using std::chrono::milliseconds;
using std::chrono::seconds;
using testing::Eventually;
using testing::MeasPayload;
using testing::Sample;

const char kMeas[] = "aemc/v1/plant/p1/meas";
const char kCmd[] = "aemc/v1/plant/p1/cmd";
const char kCounters[] = "aemc/v1/server/s1/counters";

json DaemonJson(const MosquittoBroker& broker) {
  json j = testing::ConfigJson();
  j["broker"] = {{"uri", broker.uri()}, {"reconnect_min_s", 0.1}, {"reconnect_max_s", 0.2}};
  j["counters_log_period_s"] = 0.2;
  j["plants"][0]["command"]["valid_us"] = 2500000;
  return j;
}

// The daemon starts before the broker: alive but not ready, then ready once the broker is up;
// a run's /metrics agrees with the counters topic it publishes.
TEST(ServerMetricsIntegration, ReadyAfterTheBrokerAndMetricsAgreeWithTheCountersTopic) {
  MosquittoBroker broker;  // port chosen, not started
  TempDir dir;
  const int port = aemc::test::FreeLoopbackPort();
  const std::string config = dir.Write("server.json", DaemonJson(broker).dump(2));
  Subprocess daemon(
      {AEMC_SERVER_EXE, "--config", config, "--metrics", "127.0.0.1:" + std::to_string(port)},
      dir.path() + "/server.log");
  testing::HttpResponse r;
  ASSERT_TRUE(
      Eventually([&] { return (r = testing::HttpGet(port, "/readyz")).status != 0; }, seconds(10)))
      << daemon.ReadLog();
  EXPECT_EQ(r.status, 503);
  EXPECT_NE(r.body.find("not connected to the broker " + broker.uri()), std::string::npos)
      << r.body;
  ASSERT_TRUE(
      Eventually([&] { return testing::HttpGet(port, "/livez").status == 200; }, seconds(5)))
      << testing::HttpGet(port, "/livez").body;
  EXPECT_EQ(Sample(testing::HttpGet(port, "/metrics").body, "aemc_broker_connected{worker=\"0\"}"),
            0.0);

  broker.Start();
  ASSERT_TRUE(
      Eventually([&] { return testing::HttpGet(port, "/readyz").status == 200; }, seconds(10)))
      << testing::HttpGet(port, "/readyz").body << daemon.ReadLog();
  // Ready means subscribed: a measurement sent right now is answered.
  TestMqttClient plant(broker.uri(), "it-metrics-plant");
  plant.Connect();
  plant.Subscribe("aemc/v1/#", 0);
  const int n = 30;
  for (int k = 1; k <= n; ++k) {
    plant.Publish(kMeas, MeasPayload(static_cast<std::uint64_t>(k), 1000000 + k * 20000));
  }
  plant.Publish(kMeas, "{not json");
  ASSERT_TRUE(Eventually(
      [&] {
        std::size_t cmds = 0;
        for (const auto& m : plant.Messages()) cmds += m.topic == kCmd ? 1 : 0;
        return cmds == static_cast<std::size_t>(n);
      },
      seconds(10)))
      << daemon.ReadLog();
  // Scraped during the run, after a counters message that saw every measurement: they agree
  // (nothing else arrives in between).
  const std::size_t mark = plant.Mark();
  std::optional<ReceivedMessage> topic = plant.WaitFor(
      [&](const ReceivedMessage& m) {
        if (m.topic != kCounters) return false;
        const json j = json::parse(m.payload);
        return j["plants"]["p1"]["received"] == n + 1;
      },
      seconds(5), mark);
  ASSERT_TRUE(topic.has_value()) << daemon.ReadLog();
  const std::string page = testing::HttpGet(port, "/metrics").body;
  const json c = json::parse(topic->payload);
  const json& p1 = c["plants"]["p1"];
  EXPECT_EQ(Sample(page, "aemc_measurements_received_total{plant=\"p1\"}"),
            p1["received"].get<double>());
  EXPECT_EQ(Sample(page, "aemc_measurements_total{plant=\"p1\",result=\"processed\"}"),
            p1["processed"].get<double>());
  EXPECT_EQ(p1["processed"], n);
  EXPECT_EQ(Sample(page, "aemc_measurements_total{plant=\"p1\",result=\"malformed_json\"}"),
            p1["rejected_malformed_json"].get<double>());
  EXPECT_EQ(p1["rejected_malformed_json"], 1);
  EXPECT_EQ(Sample(page, "aemc_commands_sent_total{plant=\"p1\"}"),
            p1["commands_sent"].get<double>());
  EXPECT_EQ(Sample(page, "aemc_publish_failures_total{plant=\"p1\"}"),
            p1["publish_failed"].get<double>());
  EXPECT_EQ(Sample(page, "aemc_unknown_plant_messages_total"),
            c["server"]["unknown_plant"].get<double>());
  EXPECT_EQ(Sample(page, "aemc_broker_connects_total"), c["server"]["connects"].get<double>());
  // One control step and one lead time per command sent.
  EXPECT_EQ(Sample(page, "aemc_control_step_seconds_count{plant=\"p1\"}"),
            p1["commands_sent"].get<double>());
  EXPECT_EQ(Sample(page, "aemc_command_lead_seconds_count{plant=\"p1\"}"),
            p1["commands_sent"].get<double>());
  EXPECT_EQ(Sample(page, "aemc_broker_connected{worker=\"0\"}"), 1.0);
  EXPECT_EQ(Sample(page, "aemc_broker_subscribed{worker=\"0\"}"), 1.0);
  EXPECT_EQ(Sample(page, "aemc_ready"), 1.0);

  // The broker goes away: not ready again, and it says why.
  broker.Stop();
  ASSERT_TRUE(
      Eventually([&] { return testing::HttpGet(port, "/readyz").status == 503; }, seconds(10)));
  EXPECT_EQ(testing::HttpGet(port, "/livez").status, 200);
  daemon.Signal(SIGTERM);
  EXPECT_EQ(daemon.Wait(seconds(10)).value_or(-1), 0) << daemon.ReadLog();
}

TEST(ServerMetricsIntegration, BadMetricsValuesAndABusyPortAreRefused) {
  TempDir dir;
  const std::string config = dir.Write("server.json", testing::ConfigJson().dump());
  auto run = [&](const std::vector<std::string>& args, const std::string& cfg) {
    std::vector<std::string> argv = {AEMC_SERVER_EXE, "--config", cfg};
    argv.insert(argv.end(), args.begin(), args.end());
    Subprocess p(argv, dir.path() + "/run.log");
    const auto rc = p.Wait(seconds(15));
    return std::make_pair(rc.value_or(-1), p.ReadLog());
  };
  for (const char* bad : {"9464", "localhost", "127.0.0.1:0", "127.0.0.1:99999", "host:80"}) {
    const auto r = run({"--metrics", bad}, config);
    EXPECT_EQ(r.first, 2) << bad << "\n" << r.second;
    EXPECT_NE(r.second.find(std::string("--metrics: must be HOST:PORT")), std::string::npos)
        << r.second;
    EXPECT_NE(r.second.find(std::string("(got \"") + bad + "\")"), std::string::npos) << r.second;
  }
  json j = testing::ConfigJson();
  j["metrics"] = {{"listen", "127.0.0.1:http"}};
  const auto rc = run({}, dir.Write("bad.json", j.dump()));
  EXPECT_EQ(rc.first, 3) << rc.second;
  EXPECT_NE(rc.second.find("metrics.listen: must be HOST:PORT"), std::string::npos) << rc.second;
  EXPECT_NE(rc.second.find("(got \"127.0.0.1:http\")"), std::string::npos) << rc.second;

  // Something holds the port: exit code 5 naming the field and the address.
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(fd, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)), 0);
  ASSERT_EQ(::listen(fd, 1), 0);
  socklen_t len = sizeof(a);
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  const std::string busy = "127.0.0.1:" + std::to_string(ntohs(a.sin_port));
  const auto r5 = run({"--metrics", busy}, config);
  ::close(fd);
  EXPECT_EQ(r5.first, 5) << r5.second;
  EXPECT_NE(r5.second.find("--metrics: cannot listen on " + busy), std::string::npos) << r5.second;
  j["metrics"] = {{"listen", busy}};
  const int fd2 = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_EQ(::bind(fd2, reinterpret_cast<sockaddr*>(&a), sizeof(a)), 0) << "port taken meanwhile";
  ASSERT_EQ(::listen(fd2, 1), 0);
  const auto r5b = run({}, dir.Write("busy.json", j.dump()));
  ::close(fd2);
  EXPECT_EQ(r5b.first, 5) << r5b.second;
  EXPECT_NE(r5b.second.find("metrics.listen: cannot listen on " + busy), std::string::npos)
      << r5b.second;
}

// A unix datagram socket standing in for systemd's notification socket.
class NotifySocket {
 public:
  explicit NotifySocket(const std::string& path) : path_(path) {
    fd_ = ::socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    path.copy(a.sun_path, sizeof(a.sun_path) - 1);
    ok_ = fd_ >= 0 && ::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof(a)) == 0;
    timeval tv{0, 20000};
    if (ok_) ::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
  }
  ~NotifySocket() {
    if (fd_ >= 0) ::close(fd_);
    ::unlink(path_.c_str());
  }
  bool ok() const { return ok_; }
  /// Datagrams until `enough(all so far)` holds or `timeout` passed.
  template <typename Pred>
  std::vector<std::string> Until(Pred enough, milliseconds timeout) {
    std::vector<std::string> out;
    const auto end = std::chrono::steady_clock::now() + timeout;
    while (!enough(out) && std::chrono::steady_clock::now() < end) {
      for (auto& s : Drain(milliseconds(20))) out.push_back(std::move(s));
    }
    return out;
  }
  /// Every datagram that arrived within `for_how_long`.
  std::vector<std::string> Drain(milliseconds for_how_long) {
    std::vector<std::string> out;
    const auto end = std::chrono::steady_clock::now() + for_how_long;
    char buf[1024];
    while (std::chrono::steady_clock::now() < end) {
      const ssize_t n = ::recv(fd_, buf, sizeof(buf), 0);
      if (n > 0) out.emplace_back(buf, static_cast<std::size_t>(n));
    }
    return out;
  }

 private:
  std::string path_;
  int fd_ = -1;
  bool ok_ = false;
};

std::size_t CountPrefix(const std::vector<std::string>& v, const std::string& prefix) {
  std::size_t n = 0;
  for (const auto& s : v) n += s.rfind(prefix, 0) == 0 ? 1 : 0;
  return n;
}

TEST(ServerMetricsIntegration, SystemdReadyOnlyOnceSubscribedAndWatchdogPings) {
  MosquittoBroker broker;  // not started yet
  TempDir dir;
  NotifySocket sock(dir.path() + "/notify");
  ASSERT_TRUE(sock.ok());
  const std::string config = dir.Write("server.json", DaemonJson(broker).dump(2));
  ::setenv("NOTIFY_SOCKET", (dir.path() + "/notify").c_str(), 1);
  ::setenv("WATCHDOG_USEC", "400000", 1);  // a ping every 0.2 s
  Subprocess daemon({AEMC_SERVER_EXE, "--config", config}, dir.path() + "/server.log");
  ::unsetenv("NOTIFY_SOCKET");
  ::unsetenv("WATCHDOG_USEC");

  // No broker: pings (the daemon is alive) but no READY=1.
  const auto three_pings = [](const std::vector<std::string>& v) {
    return CountPrefix(v, "WATCHDOG=1") >= 3;
  };
  std::vector<std::string> before = sock.Until(three_pings, seconds(10));
  EXPECT_EQ(CountPrefix(before, "READY=1"), 0u) << daemon.ReadLog();
  EXPECT_GE(CountPrefix(before, "WATCHDOG=1"), 3u) << daemon.ReadLog();

  TestMqttClient plant(broker.uri(), "it-notify-plant");
  broker.Start();
  plant.Connect();
  plant.Subscribe("aemc/v1/#", 0);
  std::vector<std::string> after;
  ASSERT_TRUE(Eventually(
      [&] {
        for (auto& s : sock.Drain(milliseconds(50))) after.push_back(s);
        return CountPrefix(after, "READY=1") > 0;
      },
      seconds(10)))
      << daemon.ReadLog();
  // READY=1 came after the SUBACKs: a measurement published now is answered.
  const std::size_t mark = plant.Mark();
  plant.Publish(kMeas, MeasPayload(1, 1000000));
  EXPECT_TRUE(
      plant.WaitFor([](const ReceivedMessage& m) { return m.topic == kCmd; }, seconds(5), mark))
      << daemon.ReadLog();
  // And the pings go on.
  const std::vector<std::string> later = sock.Until(three_pings, seconds(10));
  EXPECT_GE(CountPrefix(later, "WATCHDOG=1"), 3u);
  EXPECT_EQ(CountPrefix(later, "READY=1"), 0u);  // once
  daemon.Signal(SIGTERM);
  EXPECT_EQ(daemon.Wait(seconds(10)).value_or(-1), 0) << daemon.ReadLog();
  EXPECT_EQ(CountPrefix(sock.Drain(milliseconds(100)), "STOPPING=1"), 1u);
}

}  // namespace
}  // namespace aemc::server
