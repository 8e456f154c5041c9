// The Paho transport against a real mosquitto: TCP_NODELAY on the broker connection's socket
// after the first connect and after a reconnect, with one and with several connections to the
// same broker in the process; subscriptions made and undone while running.
#include "aemc/mqtt/paho_transport.h"

#include <dirent.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <spdlog/sinks/ostream_sink.h>
#include <spdlog/spdlog.h>
#include <netinet/tcp.h>
#include <sys/socket.h>
#include <sys/stat.h>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <functional>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "aemc/test/mosquitto_broker.h"

namespace aemc::mqtt {
namespace {

using std::chrono::milliseconds;
using std::chrono::seconds;

// TCP_NODELAY of every socket of this process connected to 127.0.0.1:port, found independently
// of the transport (from the kernel's side: getpeername, getsockopt).
std::vector<int> NoDelayOfSocketsTo(int port) {
  std::vector<int> out;
  DIR* dir = ::opendir("/proc/self/fd");
  if (dir == nullptr) return out;
  while (const dirent* e = ::readdir(dir)) {
    if (e->d_name[0] < '0' || e->d_name[0] > '9') continue;
    const int fd = std::atoi(e->d_name);
    struct stat st {};
    if (::fstat(fd, &st) != 0 || !S_ISSOCK(st.st_mode)) continue;
    sockaddr_in peer{};
    socklen_t len = sizeof peer;
    if (::getpeername(fd, reinterpret_cast<sockaddr*>(&peer), &len) != 0) continue;
    if (peer.sin_family != AF_INET || ntohs(peer.sin_port) != port) continue;
    int on = -1;
    socklen_t olen = sizeof on;
    if (::getsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &on, &olen) != 0) continue;
    out.push_back(on != 0 ? 1 : 0);
  }
  ::closedir(dir);
  return out;
}

std::unique_ptr<Transport> Connected(const test::MosquittoBroker& b, const std::string& id,
                                     const std::function<void(ClientOptions&)>& tweak = {}) {
  ClientOptions o;
  o.uri = b.uri();
  o.client_id = id;
  o.reconnect_min_s = 1;
  o.reconnect_max_s = 1;
  if (tweak) tweak(o);
  auto t = MakePahoTransport(o);
  t->Start();
  EXPECT_TRUE(t->WaitConnected(seconds(10)));
  return t;
}

// Waits until `n` sockets to the broker exist and all have TCP_NODELAY (the connected callback
// sets it right after WaitConnected can return).
bool AllNoDelay(int port, std::size_t n) {
  for (int k = 0; k < 200; ++k) {
    const auto s = NoDelayOfSocketsTo(port);
    bool all = s.size() == n;
    for (int v : s) all = all && v == 1;
    if (all) return true;
    std::this_thread::sleep_for(milliseconds(10));
  }
  return false;
}

TEST(PahoTransport, SetsTcpNoDelayOnConnectAndReconnect) {
  test::MosquittoBroker broker;
  broker.Start();
  auto t = Connected(broker, "nodelay-1");
  EXPECT_TRUE(AllNoDelay(broker.port(), 1)) << "TCP_NODELAY not set after the first connect";
  broker.Kill();
  std::this_thread::sleep_for(milliseconds(300));
  broker.Start();
  for (int k = 0; k < 120 && t->counters().connects < 2; ++k) {
    std::this_thread::sleep_for(milliseconds(100));
  }
  ASSERT_GE(t->counters().connects, 2u) << "no reconnect";
  EXPECT_TRUE(AllNoDelay(broker.port(), 1)) << "TCP_NODELAY not set after the reconnect";
  EXPECT_EQ(t->counters().nodelay_failures, 0u);
  t->Stop(std::nullopt, seconds(2));
}

// The broker killed and back 1.5 s later: the transport retries on its own sub-second backoff
// (Paho's automatic reconnect counts whole seconds and doubles: its retries at 1 s and 3 s
// after the loss would reconnect 1.5 s after the broker's return), and reports the outage to
// the connection handler once, not once per attempt.
TEST(PahoTransport, ReconnectsWithinItsLongestBackoffOfTheBrokersReturn) {
  test::MosquittoBroker broker;
  broker.Start();
  ClientOptions o;
  o.uri = broker.uri();
  o.client_id = "reconnect-fast";
  o.reconnect_min_s = 0.05;
  o.reconnect_max_s = 0.2;
  auto t = MakePahoTransport(o);
  std::atomic<int> downs{0};
  t->SetConnectionHandler([&](bool up, const std::string&) {
    if (!up) ++downs;
  });
  t->Start();
  ASSERT_TRUE(t->WaitConnected(seconds(10)));
  broker.Kill();
  std::this_thread::sleep_for(milliseconds(1500));
  EXPECT_FALSE(t->connected());
  broker.Start();
  const auto back = std::chrono::steady_clock::now();
  while (t->counters().connects < 2 && std::chrono::steady_clock::now() - back < seconds(10)) {
    std::this_thread::sleep_for(milliseconds(5));
  }
  const double after_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - back).count();
  ASSERT_GE(t->counters().connects, 2u) << "no reconnect";
  // 0.2 s of backoff plus the connect itself; 1 s leaves room for a loaded machine and is
  // still below what whole-second retries give (1.5 s).
  EXPECT_LT(after_s, 1.0);
  // 1.5 s of outage at <= 0.2 s per attempt: several failed attempts, reported once (plus the
  // loss itself).
  EXPECT_GE(t->counters().connect_failures, 4u);
  EXPECT_LE(downs.load(), 2);
  t->Stop(std::nullopt, seconds(2));
}

TEST(PahoTransport, SetsTcpNoDelayWithSeveralConnectionsToTheSameBroker) {
  test::MosquittoBroker broker;
  broker.Start();
  std::vector<std::unique_ptr<Transport>> ts;
  for (int k = 0; k < 3; ++k) ts.push_back(Connected(broker, "nodelay-w" + std::to_string(k)));
  EXPECT_TRUE(AllNoDelay(broker.port(), 3));
  // One goes away and comes back: its new socket gets it too, the others keep theirs.
  ts[1]->Stop(std::nullopt, seconds(2));
  ts[1] = Connected(broker, "nodelay-w1");
  EXPECT_TRUE(AllNoDelay(broker.port(), 3));
  for (auto& t : ts) EXPECT_EQ(t->counters().nodelay_failures, 0u);
}

// Paho's default bound of 100 queued publishes refused bursts while connected (N=300 plants
// answered at once); the transport sizes it above max_inflight, so only its own bound refuses.
TEST(PahoTransport, ABurstWhileConnectedIsNotRefused) {
  test::MosquittoBroker broker;
  broker.Start();
  auto t = Connected(broker, "burst");
  int ok = 0;
  for (int k = 0; k < 1000; ++k) {
    ok += t->Publish("x/burst", std::string(200, 'x'), 0, false) == PublishResult::kOk;
  }
  EXPECT_EQ(ok, 1000);
  const TransportCounters c = t->counters();
  EXPECT_EQ(c.publish_backpressure, 0u);
  EXPECT_EQ(c.publish_error, 0u);
  t->Stop(std::nullopt, seconds(3));
}

// The default logger writes to a string for the test's lifetime.
class CapturedLog {
 public:
  CapturedLog() : previous_(spdlog::default_logger()) {
    auto sink = std::make_shared<spdlog::sinks::ostream_sink_mt>(out_);
    spdlog::set_default_logger(std::make_shared<spdlog::logger>("captured", sink));
  }
  ~CapturedLog() { spdlog::set_default_logger(previous_); }
  std::string text() {
    spdlog::default_logger()->flush();
    return out_.str();
  }
  static std::size_t Count(const std::string& text, const std::string& what) {
    std::size_t n = 0;
    for (auto p = text.find(what); p != std::string::npos; p = text.find(what, p + 1)) ++n;
    return n;
  }

 private:
  std::ostringstream out_;
  std::shared_ptr<spdlog::logger> previous_;
};

// Issue 11 item 3: a publish Paho refuses while connected is counted under its reason and
// logged with Paho's code and meaning, at most once a second with the number left out. Made
// on purpose: a topic that is not UTF-8 (Paho C: MQTTASYNC_BAD_UTF8_STRING, -5).
TEST(PahoTransport, ARefusalWhileConnectedIsCountedAndLoggedWithPahosCodeRateLimited) {
  test::MosquittoBroker broker;
  broker.Start();
  auto t = Connected(broker, "refusal");
  CapturedLog log;
  const std::string bad_topic = "x/\xff\xfe";
  const auto start = std::chrono::steady_clock::now();
  for (int k = 0; k < 5; ++k) {
    EXPECT_EQ(t->Publish(bad_topic, "1", 0, false), PublishResult::kError);
  }
  const bool within_a_second = std::chrono::steady_clock::now() - start < milliseconds(900);
  EXPECT_EQ(t->Publish("x/fine", "1", 0, false), PublishResult::kOk);  // still connected
  std::string text = log.text();
  // One line for the five (unless the machine stalled them over a second apart).
  if (within_a_second) {
    EXPECT_EQ(CapturedLog::Count(text, "refusal: publish refused by Paho on x/"), 1u) << text;
  }
  EXPECT_NE(text.find("(code -5: Invalid UTF8 string)"), std::string::npos) << text;
  std::this_thread::sleep_for(milliseconds(1100));
  EXPECT_EQ(t->Publish(bad_topic, "1", 0, false), PublishResult::kError);
  text = log.text();
  if (within_a_second) {
    EXPECT_EQ(CapturedLog::Count(text, "publish refused by Paho"), 2u) << text;
    EXPECT_NE(text.find("; 4 more like it in the last second"), std::string::npos) << text;
  }
  const TransportCounters c = t->counters();
  EXPECT_EQ(c.publish_error, 6u);
  EXPECT_EQ(c.publish_backpressure, 0u);
  EXPECT_EQ(c.publish_not_connected, 0u);
  EXPECT_EQ(c.published, 1u);
  t->Stop(std::nullopt, seconds(3));
}

// Our own bound (max_inflight) refuses as backpressure, logged with what it means, rate-limited.
TEST(PahoTransport, BackpressureIsCountedAndLoggedRateLimited) {
  test::MosquittoBroker broker;
  broker.Start();
  auto t = Connected(broker, "tiny", [](ClientOptions& o) { o.max_inflight = 1; });
  CapturedLog log;
  int refused = 0;
  for (int k = 0; k < 500; ++k) {
    refused += t->Publish("x/qos1", std::string(1000, 'x'), 1, false) ==
               PublishResult::kBackpressure;
  }
  ASSERT_GT(refused, 0);
  EXPECT_EQ(t->counters().publish_backpressure, static_cast<std::uint64_t>(refused));
  EXPECT_EQ(t->counters().publish_error, 0u);
  const std::string text = log.text();
  // At most one line a second, the first at once.
  const std::size_t lines = CapturedLog::Count(text, "tiny: publish refused on x/qos1 (code 1: "
                                                     "max_inflight publishes not yet completed)");
  EXPECT_GE(lines, 1u) << text;
  EXPECT_LT(lines, static_cast<std::size_t>(refused)) << text;
  t->Stop(std::nullopt, seconds(3));
}

TEST(PahoTransport, NoDelayCanBeTurnedOff) {
  test::MosquittoBroker broker;
  broker.Start();
  ClientOptions o;
  o.uri = broker.uri();
  o.client_id = "nodelay-off";
  o.tcp_nodelay = false;
  auto t = MakePahoTransport(o);
  t->Start();
  ASSERT_TRUE(t->WaitConnected(seconds(10)));
  std::this_thread::sleep_for(milliseconds(100));
  EXPECT_EQ(NoDelayOfSocketsTo(broker.port()), std::vector<int>{0});
}

// Subscribe() and Unsubscribe() while connected (a cluster instance follows its shards so):
// messages on the filter arrive after the SUBACK, none after Unsubscribe() returns and the
// broker handled it, and the filter is not made again on a reconnect.
TEST(PahoTransport, SubscribesAndUnsubscribesWhileRunning) {
  test::MosquittoBroker broker;
  broker.Start();
  std::atomic<int> got{0};
  ClientOptions o;
  o.uri = broker.uri();
  o.client_id = "unsub-sub";
  auto sub = MakePahoTransport(o);
  sub->SetMessageHandler([&](Message&& m) {
    if (m.topic == "t/x") ++got;
  });
  sub->Start();
  ASSERT_TRUE(sub->WaitConnected(seconds(10)));
  auto pub = Connected(broker, "unsub-pub");
  const auto publish_until = [&](const std::function<bool()>& done) {
    for (int k = 0; k < 100 && !done(); ++k) {
      pub->Publish("t/x", "1", 1, false);
      std::this_thread::sleep_for(milliseconds(50));
    }
  };
  sub->Subscribe("t/x", 1);
  publish_until([&] { return got.load() > 0; });
  ASSERT_GT(got.load(), 0) << "nothing received after a subscription made while running";
  EXPECT_TRUE(sub->Unsubscribe("t/x"));
  EXPECT_TRUE(sub->Unsubscribe("t/never"));  // not subscribed: nothing to do
  // QoS 1 publishes from one client are handled in order: once one sent after the UNSUBSCRIBE
  // was acknowledged, none of the later ones is delivered. The UNSUBSCRIBE is asynchronous, so
  // allow the broker a moment first.
  std::this_thread::sleep_for(milliseconds(300));
  const int before = got.load();
  for (int k = 0; k < 10; ++k) pub->Publish("t/x", "2", 1, false);
  std::this_thread::sleep_for(milliseconds(500));
  EXPECT_EQ(got.load(), before) << "messages delivered after Unsubscribe()";
  // A reconnect does not make it again.
  broker.Kill();
  broker.Start();
  for (int k = 0; k < 100 && (sub->counters().connects < 2 || pub->counters().connects < 2); ++k) {
    std::this_thread::sleep_for(milliseconds(100));
  }
  ASSERT_GE(sub->counters().connects, 2u);
  std::this_thread::sleep_for(milliseconds(300));
  for (int k = 0; k < 10; ++k) pub->Publish("t/x", "3", 1, false);
  std::this_thread::sleep_for(milliseconds(500));
  EXPECT_EQ(got.load(), before) << "the filter was made again on the reconnect";
  sub->Stop(std::nullopt, seconds(1));
  pub->Stop(std::nullopt, seconds(1));
}

}  // namespace
}  // namespace aemc::mqtt
