// Metrics and health of the Server over the in-process fake broker: the lock-free histogram,
// readiness only once every worker's subscriptions are granted (and the online status and READY=1
// only then), liveness and its bound, the watchdog pings, and the /metrics page against the
// counters topic's payload.
#include "aemc/server/metrics.h"

#include <gtest/gtest.h>
#include <stdlib.h>

#include <atomic>
#include <cmath>
#include <mutex>
#include <regex>
#include <thread>

#include "aemc/proto/codec.h"
#include "aemc/server/health_http.h"
#include "aemc/server/server.h"
#include "aemc/test/subprocess.h"
#include "fake_transport.h"
#include "metrics_test_util.h"
#include "server_test_util.h"

namespace aemc::server {
namespace {

using nlohmann::json;
using std::chrono::milliseconds;
using std::chrono::seconds;
using testing::Config;
using testing::ConfigJson;
using testing::Eventually;
using testing::FakeBroker;
using testing::MeasPayload;
using testing::Sample;

TEST(MetricsHistogram, CountsCumulativeBucketsAndTheSum) {
  const double bounds[] = {0.01, 0.02, 0.05};
  AtomicHistogram h(bounds, 3);
  // Prometheus buckets are upper-inclusive (le): 0.01 falls in the first one.
  for (double v : {0.005, 0.01, 0.015, 0.04, 0.04, 1.0}) h.Observe(v);
  h.Observe(std::nan(""));  // ignored
  const AtomicHistogram::Snapshot s = h.Read();
  EXPECT_EQ(s.cumulative[0], 2u);  // 0.005, 0.01
  EXPECT_EQ(s.cumulative[1], 3u);  // + 0.015
  EXPECT_EQ(s.cumulative[2], 5u);  // + 0.04 twice
  EXPECT_EQ(s.cumulative[3], 6u);  // + 1.0 (+Inf)
  EXPECT_EQ(s.count, 6u);
  EXPECT_NEAR(s.sum, 0.005 + 0.01 + 0.015 + 0.04 + 0.04 + 1.0, 1e-9);
}

std::size_t OnlineStatuses(const std::vector<mqtt::Message>& pub) {
  std::size_t n = 0;
  for (const auto& m : pub) {
    if (m.topic != "aemc/v1/server/s1/status") continue;
    auto st = proto::decode_status(m.payload);
    if (st.ok() && st.value().state == proto::Status::State::kOnline) ++n;
  }
  return n;
}

// What the notify hook received, for READY=1 and WATCHDOG=1.
struct Notifications {
  std::mutex mu;
  std::vector<std::string> states;
  std::function<void(const std::string&)> Hook() {
    return [this](const std::string& s) {
      std::lock_guard<std::mutex> lock(mu);
      states.push_back(s);
    };
  }
  std::size_t Count(const std::string& prefix) {
    std::lock_guard<std::mutex> lock(mu);
    std::size_t n = 0;
    for (const auto& s : states) n += s.rfind(prefix, 0) == 0 ? 1 : 0;
    return n;
  }
};

// The known issue: "online" before every worker had its subscriptions. Two workers; worker 0's
// SUBACKs arrive, worker 1's are held back: not ready, no online status, no READY=1.
TEST(ServerHealth, ReadyOnlyOnceEveryWorkerIsSubscribed) {
  FakeBroker t;
  t.set_hold_subacks(true);
  Notifications n;
  ServerOptions o;
  o.notify = n.Hook();
  Server s(Config(ConfigJson({"a", "b"})), t.Factory(), o);
  EXPECT_FALSE(s.Ready().ok);
  EXPECT_EQ(s.Ready().reason, "not started");
  ASSERT_TRUE(s.Start());
  std::thread run([&] { s.Run(); });
  ASSERT_EQ(t.size(), 2u);
  Server::Health h = s.Ready();
  EXPECT_FALSE(h.ok);
  EXPECT_NE(h.reason.find("worker 0: connected, its subscriptions"), std::string::npos) << h.reason;
  t.connection(0).AnswerSubscriptions();
  h = s.Ready();
  EXPECT_FALSE(h.ok);
  EXPECT_NE(h.reason.find("worker 1: connected, its subscriptions"), std::string::npos) << h.reason;
  std::this_thread::sleep_for(milliseconds(100));
  EXPECT_EQ(OnlineStatuses(t.Published()), 0u);
  EXPECT_EQ(n.Count("READY=1"), 0u);

  t.connection(1).AnswerSubscriptions();
  EXPECT_TRUE(s.Ready().ok) << s.Ready().reason;
  EXPECT_EQ(OnlineStatuses(t.Published()), 1u);
  EXPECT_TRUE(Eventually([&] { return n.Count("READY=1") == 1; }, seconds(5)));

  // A connection loss: not ready; back with its SUBACKs: online again, READY=1 only once.
  t.connection(1).SetConnected(false);
  h = s.Ready();
  EXPECT_FALSE(h.ok);
  EXPECT_NE(h.reason.find("worker 1: not connected to the broker"), std::string::npos) << h.reason;
  t.connection(1).SetConnected(true);
  EXPECT_FALSE(s.Ready().ok);
  t.connection(1).AnswerSubscriptions();
  EXPECT_TRUE(s.Ready().ok);
  EXPECT_EQ(OnlineStatuses(t.Published()), 2u);
  std::this_thread::sleep_for(milliseconds(50));
  EXPECT_EQ(n.Count("READY=1"), 1u);
  s.RequestStop();
  run.join();
  s.Stop();
  EXPECT_FALSE(s.Ready().ok);
  EXPECT_EQ(n.Count("STOPPING=1"), 1u);
}

TEST(ServerHealth, LiveWhileTheTimersAndTheMainLoopTurn) {
  FakeBroker t;
  ServerOptions o;
  o.notify = [](const std::string&) {};
  Server s(Config(ConfigJson({"a", "b"})), t.Factory(), o);  // live_bound 5 s
  EXPECT_EQ(s.Live(SteadyNowUs()).reason, "not started");
  ASSERT_TRUE(s.Start());
  // The timers turn at Start(); the main loop only once Run() runs.
  Server::Health h;
  ASSERT_TRUE(Eventually(
      [&] {
        h = s.Live(SteadyNowUs());
        return h.reason.find("main loop is not running") != std::string::npos;
      },
      seconds(5)))
      << h.reason;
  std::thread run([&] { s.Run(); });
  ASSERT_TRUE(Eventually([&] { return s.Live(SteadyNowUs()).ok; }, seconds(5)))
      << s.Live(SteadyNowUs()).reason;
  // Seen from 10 s later the heartbeats (at least one a second) are older than the bound.
  h = s.Live(SteadyNowUs() + 10 * 1000000);
  EXPECT_FALSE(h.ok);
  EXPECT_NE(h.reason.find("worker 0: its timer has not turned"), std::string::npos) << h.reason;
  EXPECT_NE(h.reason.find("bound 5000 ms"), std::string::npos) << h.reason;
  // Still alive after 1.5 s of nothing to do: the turns do not depend on traffic.
  std::this_thread::sleep_for(milliseconds(1500));
  EXPECT_TRUE(s.Live(SteadyNowUs()).ok) << s.Live(SteadyNowUs()).reason;
  s.RequestStop();
  run.join();
  s.Stop();
  EXPECT_EQ(s.Live(SteadyNowUs()).reason, "stopped");
}

TEST(ServerHealth, WatchdogPingsFromTheMainLoopWhenSystemdAsksForThem) {
  ::setenv("WATCHDOG_USEC", "100000", 1);  // 0.1 s: a ping every 50 ms
  ::unsetenv("WATCHDOG_PID");
  FakeBroker t;
  Notifications n;
  ServerOptions o;
  o.notify = n.Hook();
  Server s(Config(), t.Factory(), o);
  ASSERT_TRUE(s.Start());
  std::thread run([&] { s.Run(); });
  const bool pinged = Eventually([&] { return n.Count("WATCHDOG=1") >= 5; }, seconds(5));
  s.RequestStop();
  run.join();
  ::unsetenv("WATCHDOG_USEC");
  EXPECT_TRUE(pinged) << n.Count("WATCHDOG=1") << " pings";
  EXPECT_EQ(n.Count("READY=1"), 1u);
}

// Each ch<i>_<counter> of a plant's counters-topic object `pc` against its series on the page:
// received and late_replayed as aemc_channel_measurements_{received,late_replayed}_total,
// processed and rejected_<reason> as aemc_channel_measurements_total{result=...}, all labelled
// plant and channel. Returns how many ch* counters there were.
std::size_t ExpectChannelCountersOnThePage(const std::string& page, const json& pc,
                                           const std::string& plant) {
  const std::regex name("ch([0-9]+)_(.+)");
  std::size_t count = 0;
  for (const auto& kv : pc.items()) {
    std::smatch m;
    const std::string key = kv.key();
    if (!std::regex_match(key, m, name)) continue;
    ++count;
    const std::string labels = "{plant=\"" + plant + "\",channel=\"" + m[1].str() + "\"";
    const std::string counter = m[2].str();
    std::string sample;
    if (counter == "received" || counter == "late_replayed") {
      sample = "aemc_channel_measurements_" + counter + "_total" + labels + "}";
    } else if (counter == "processed") {
      sample = "aemc_channel_measurements_total" + labels + ",result=\"processed\"}";
    } else if (counter.rfind("rejected_", 0) == 0) {
      sample =
          "aemc_channel_measurements_total" + labels + ",result=\"" + counter.substr(9) + "\"}";
    } else {
      ADD_FAILURE() << "a channel counter of no known form: " << key;
      continue;
    }
    EXPECT_EQ(Sample(page, sample), kv.value().get<double>()) << key << " as " << sample;
  }
  return count;
}

TEST(ServerMetrics, PageAgreesWithTheCountersTopic) {
  FakeBroker t;
  ServerOptions o;
  o.notify = [](const std::string&) {};
  Server s(Config(), t.Factory(), o);
  ASSERT_TRUE(s.Start());
  // 20 samples 20 ms apart, 2 malformed and 1 repeated seq.
  const int n = 20;
  for (int k = 1; k <= n; ++k) {
    t.Inject("aemc/v1/plant/p1/meas",
             MeasPayload(static_cast<std::uint64_t>(k), 1000000 + k * 20000));
  }
  t.Inject("aemc/v1/plant/p1/meas", "{not json");
  t.Inject("aemc/v1/plant/p1/meas", "[]");
  t.Inject("aemc/v1/plant/p1/meas", MeasPayload(3, 1000000 + 3 * 20000));
  t.Inject("aemc/v1/plant/nobody/meas", MeasPayload(1, 0));  // not subscribed: not delivered

  const std::string page = RenderMetrics(s, SteadyNowUs());
  const json counters = json::parse(s.CountersJson(0));
  const json& p1 = counters["plants"]["p1"];
  EXPECT_EQ(p1["processed"], n);
  EXPECT_EQ(Sample(page, "aemc_measurements_total{plant=\"p1\",result=\"processed\"}"),
            p1["processed"].get<double>());
  EXPECT_EQ(Sample(page, "aemc_measurements_received_total{plant=\"p1\"}"),
            p1["received"].get<double>());
  EXPECT_EQ(Sample(page, "aemc_measurements_total{plant=\"p1\",result=\"malformed_json\"}"),
            p1["rejected_malformed_json"].get<double>());
  EXPECT_EQ(Sample(page, "aemc_measurements_total{plant=\"p1\",result=\"not_object\"}"),
            p1["rejected_not_object"].get<double>());
  EXPECT_EQ(Sample(page, "aemc_measurements_total{plant=\"p1\",result=\"duplicate_seq\"}"),
            p1["duplicates"].get<double>());
  EXPECT_EQ(p1["duplicates"], 1);
  EXPECT_EQ(Sample(page, "aemc_commands_sent_total{plant=\"p1\"}"),
            p1["commands_sent"].get<double>());
  EXPECT_EQ(p1["commands_sent"], n);
  EXPECT_EQ(Sample(page, "aemc_publish_failures_total{plant=\"p1\"}"), 0.0);
  // Every plant counter of the counters topic is on the page, each exactly once: the sum of
  // aemc_ series labelled plant="p1" that are counters equals the sum of the topic's counters,
  // the per-sensor-channel ones (ch<i>_*) included.
  double topic_sum = 0;
  for (const auto& kv : p1.items()) topic_sum += kv.value().get<double>();
  double page_sum = 0;
  const std::regex series("\\n(aemc_[a-z_]+_total)\\{plant=\"p1\"[^}]*\\} ([0-9.e+]+)");
  for (std::sregex_iterator it(page.begin(), page.end(), series), end; it != end; ++it) {
    page_sum += std::stod((*it)[2]);
  }
  EXPECT_EQ(page_sum, topic_sum);
  // One channel: its 18 counters, each on the page as the topic has it. The 20 samples and the
  // repeated seq reached channel 0 (the two malformed payloads never reach a channel).
  EXPECT_EQ(ExpectChannelCountersOnThePage(page, p1, "p1"), 18u);
  EXPECT_EQ(Sample(page, "aemc_channel_measurements_received_total{plant=\"p1\",channel=\"0\"}"),
            n + 1);
  EXPECT_EQ(Sample(page,
                   "aemc_channel_measurements_total{plant=\"p1\",channel=\"0\",result="
                   "\"processed\"}"),
            n);
  EXPECT_NE(page.find("# TYPE aemc_channel_measurements_total counter"), std::string::npos);
  // The histograms: one control step per command; T_i for every sample after the first, all
  // 20 ms (the stamps' spacing) so in the (0.01, 0.02] bucket and below.
  EXPECT_EQ(Sample(page, "aemc_control_step_seconds_count{plant=\"p1\"}"), n);
  EXPECT_EQ(Sample(page, "aemc_command_lead_seconds_count{plant=\"p1\"}"), n);
  EXPECT_EQ(Sample(page, "aemc_sample_interval_seconds_count{plant=\"p1\"}"), n - 1);
  EXPECT_EQ(Sample(page, "aemc_sample_interval_seconds_bucket{plant=\"p1\",le=\"0.01\"}"), 0.0);
  EXPECT_EQ(Sample(page, "aemc_sample_interval_seconds_bucket{plant=\"p1\",le=\"0.02\"}"), n - 1);
  EXPECT_NEAR(Sample(page, "aemc_sample_interval_seconds_sum{plant=\"p1\"}"), (n - 1) * 0.02, 1e-6);
  // All injected back to back: each arrived at least as fresh as the freshest so far, give or
  // take the microseconds between injections; none 5 s late.
  EXPECT_EQ(Sample(page, "aemc_measurement_age_seconds_bucket{plant=\"p1\",le=\"5\"}"), n);
  // No echoes: no delay learned; and since commands went out but the newest sample names none
  // in force (protocol v1: no `applied` = the plant is on its safe command), safe_command.
  EXPECT_TRUE(std::isnan(Sample(page, "aemc_loop_delay_seconds{plant=\"p1\"}")));
  EXPECT_EQ(Sample(page, "aemc_plant_fallback_state{plant=\"p1\",state=\"safe_command\"}"), 1.0);
  EXPECT_EQ(Sample(page, "aemc_plant_fallback_state{plant=\"p1\",state=\"scheduled\"}"), 0.0);
  EXPECT_EQ(Sample(page, "aemc_plant_fallback_state{plant=\"p1\",state=\"on_arrival\"}"), 0.0);
  EXPECT_FALSE(std::isnan(Sample(page, "aemc_estimate_reference_error{plant=\"p1\"}")));
  EXPECT_EQ(Sample(page, "aemc_broker_connected{worker=\"0\"}"), 1.0);
  EXPECT_EQ(Sample(page, "aemc_ready"), 1.0);
  EXPECT_NE(page.find("# TYPE aemc_control_step_seconds histogram"), std::string::npos);
  EXPECT_NE(page.find("# TYPE aemc_measurements_total counter"), std::string::npos);
  EXPECT_NE(page.find("aemc_build_info{version=\""), std::string::npos);
  // Seen 10 s later (beyond command.valid_us): silent.
  const std::string later = RenderMetrics(s, SteadyNowUs() + 10 * 1000000);
  EXPECT_EQ(Sample(later, "aemc_plant_fallback_state{plant=\"p1\",state=\"silent\"}"), 1.0);
  s.Stop();
}

// Two sensors (position ch 0, velocity ch 1; the injections of session_test's
// CountsPerSensorChannelInTheState): each channel's counts are on the page under its own
// channel label, as the counters topic has them; an undeclared ch is the plant's alone.
TEST(ServerMetrics, ChannelCountersAreLabelledByChannel) {
  json j = ConfigJson();
  j["plants"][0]["sensors"] = {{{"c", {1.0, 0.0, 0.0}}, {"rate_hz", 5.0}, {"noise", 0.5}},
                               {{"c", {0.0, 1.0, 0.0}}, {"rate_hz", 50.0}, {"noise", 0.05}}};
  FakeBroker t;
  ServerOptions o;
  o.notify = [](const std::string&) {};
  Server s(Config(j), t.Factory(), o);
  ASSERT_TRUE(s.Start());
  const auto meas = [](std::uint64_t seq, std::uint32_t ch, std::int64_t t_us) {
    proto::Meas m;
    m.seq = seq;
    m.ch = ch;
    m.t_us = t_us;
    m.y = {0.1};
    return proto::encode(m);
  };
  t.Inject("aemc/v1/plant/p1/meas", meas(1, 0, 1000000));
  t.Inject("aemc/v1/plant/p1/meas", meas(2, 1, 1020000));
  proto::Meas ticks;
  ticks.seq = 3;
  ticks.ch = 1;
  ticks.ticks = 77;
  ticks.y = {0.1};
  t.Inject("aemc/v1/plant/p1/meas", proto::encode(ticks));  // stamp-mode channel: timing_mode
  t.Inject("aemc/v1/plant/p1/meas", meas(4, 5, 1060000));   // no channel 5
  const std::string page = RenderMetrics(s, SteadyNowUs());
  const json p1 = json::parse(s.CountersJson(0))["plants"]["p1"];
  EXPECT_EQ(ExpectChannelCountersOnThePage(page, p1, "p1"), 2u * 18u);
  const auto received = [&](const std::string& ch) {
    return Sample(page,
                  "aemc_channel_measurements_received_total{plant=\"p1\",channel=\"" + ch + "\"}");
  };
  const auto result = [&](const std::string& ch, const std::string& r) {
    return Sample(page, "aemc_channel_measurements_total{plant=\"p1\",channel=\"" + ch +
                            "\",result=\"" + r + "\"}");
  };
  EXPECT_EQ(received("0"), 1.0);
  EXPECT_EQ(received("1"), 2.0);
  EXPECT_EQ(result("0", "processed"), 1.0);
  EXPECT_EQ(result("1", "processed"), 1.0);
  EXPECT_EQ(result("0", "timing_mode"), 0.0);
  EXPECT_EQ(result("1", "timing_mode"), 1.0);
  EXPECT_EQ(Sample(page, "aemc_measurements_total{plant=\"p1\",result=\"unknown_channel\"}"), 1.0);
  EXPECT_TRUE(std::isnan(received("5")));
  EXPECT_EQ(page.find("channel=\"2\""), std::string::npos);
  s.Stop();
}

// Periodic execution: commands come from the timer, each one's control step measured from the
// tick's start.
TEST(ServerMetrics, PeriodicCommandsHaveTheirControlStepsToo) {
  json j = ConfigJson();
  j["plants"][0]["execution"] = {{"mode", "periodic"}, {"period_s", 0.02}};
  FakeBroker t;
  ServerOptions o;
  o.notify = [](const std::string&) {};
  Server s(Config(j), t.Factory(), o);
  ASSERT_TRUE(s.Start());
  for (int k = 1; k <= 5; ++k) {
    t.Inject("aemc/v1/plant/p1/meas",
             MeasPayload(static_cast<std::uint64_t>(k), 1000000 + k * 20000));
  }
  std::string page;
  ASSERT_TRUE(Eventually(
      [&] {
        page = RenderMetrics(s, SteadyNowUs());
        const double sent = Sample(page, "aemc_commands_sent_total{plant=\"p1\"}");
        return sent >= 3 && Sample(page, "aemc_control_step_seconds_count{plant=\"p1\"}") == sent;
      },
      seconds(10)))
      << page;
  s.Stop();
}

TEST(ServerMetrics, HttpServesThePathsAndRefusesABusyPort) {
  FakeBroker t;
  t.set_hold_subacks(true);
  ServerOptions o;
  o.notify = [](const std::string&) {};
  Server s(Config(), t.Factory(), o);
  MetricsConfig mc;
  const int port = aemc::test::FreeLoopbackPort();
  mc.listen = "127.0.0.1:" + std::to_string(port);
  ASSERT_TRUE(ParseListenAddress(mc.listen, &mc.address));
  HealthHttpServer http(mc, s);
  auto ready = testing::HttpGet(port, "/readyz");
  EXPECT_EQ(ready.status, 503) << ready.error;
  EXPECT_EQ(ready.body, "not ok: not started\n");
  ASSERT_TRUE(s.Start());
  ready = testing::HttpGet(port, "/readyz");
  EXPECT_EQ(ready.status, 503);
  EXPECT_NE(ready.body.find("subscriptions"), std::string::npos) << ready.body;
  t.connection(0).AnswerSubscriptions();
  ready = testing::HttpGet(port, "/readyz");
  EXPECT_EQ(ready.status, 200);
  EXPECT_EQ(ready.body.rfind("ok: connected and subscribed", 0), 0u) << ready.body;
  const auto live = testing::HttpGet(port, "/livez");
  EXPECT_EQ(live.status, 503);  // Run() is not running
  EXPECT_NE(live.body.find("main loop is not running"), std::string::npos) << live.body;
  const auto metrics = testing::HttpGet(port, "/metrics");
  EXPECT_EQ(metrics.status, 200);
  EXPECT_NE(metrics.body.find("\naemc_ready 1"), std::string::npos) << metrics.body;
  EXPECT_EQ(testing::HttpGet(port, "/metricsx").status, 404);
  EXPECT_EQ(testing::HttpGet(port, "/").status, 404);

  mc.field = "--metrics";
  try {
    HealthHttpServer second(mc, s);
    ADD_FAILURE() << "a second server listened on the same port";
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_EQ(what.rfind("--metrics: cannot listen on " + mc.listen + ": ", 0), 0u) << what;
  }
  s.Stop();
}

// Cluster mode with no etcd to be had: the daemon subscribes to no plant, publishes no command,
// says so on /metrics, in the counters topic (the same counts) and on /readyz (not ready), and
// keeps trying.
TEST(ServerMetrics, ClusterModeWithoutEtcdServesNothingAndSaysSo) {
  FakeBroker t;
  ServerOptions o;
  o.notify = [](const std::string&) {};
  json j = ConfigJson({"a", "b"});
  // Port 1 on loopback: nothing listens there, every etcd call fails at once.
  j["cluster"] = {{"etcd_endpoints", {"http://127.0.0.1:1"}},
                  {"shards", 4},
                  {"request_timeout_ms", 100},
                  {"poll_interval_ms", 20}};
  Server s(Config(j), t.Factory(), o);
  ASSERT_TRUE(s.Start());
  ASSERT_TRUE(
      Eventually([&] { return s.counters().cluster.lease_grant_failures >= 3; }, seconds(10)));
  t.Inject("aemc/v1/plant/a/meas", MeasPayload(1, 1000000));
  t.Inject("aemc/v1/plant/b/meas", MeasPayload(1, 1000000));
  for (const mqtt::Message& m : t.Published()) {
    EXPECT_EQ(m.topic.find("/cmd"), std::string::npos) << m.topic;
  }
  const json c = json::parse(s.CountersJson(0))["cluster"];
  EXPECT_EQ(c["instance_id"], "s1");  // server_id
  EXPECT_EQ(c["lease_grants"], 0);
  EXPECT_GE(c["lease_grant_failures"].get<int>(), 3);
  EXPECT_EQ(c["may_publish"], false);
  EXPECT_EQ(c["owned_shards"], 0);
  EXPECT_EQ(c["owned_plants"], 0);
  EXPECT_EQ(c["acquired"], 0);
  EXPECT_EQ(c["commands_withheld"], 0);  // nothing delivered, so nothing to withhold
  const std::string page = RenderMetrics(s, SteadyNowUs());
  EXPECT_EQ(Sample(page, "aemc_cluster_may_publish"), 0.0);
  EXPECT_EQ(Sample(page, "aemc_cluster_owned_shards"), 0.0);
  EXPECT_EQ(Sample(page, "aemc_cluster_owned_plants"), 0.0);
  EXPECT_EQ(Sample(page, "aemc_cluster_shards_acquired_total"), 0.0);
  EXPECT_GE(Sample(page, "aemc_cluster_lease_grant_failures_total"), 3.0);
  EXPECT_EQ(Sample(page, "aemc_measurements_received_total{plant=\"a\"}"), 0.0);
  // The broker side is ready (the online status goes out), /readyz is not: no lease, and it
  // says the cluster state.
  EXPECT_TRUE(s.Connected().ok);
  EXPECT_NE(s.Connected().reason.find("cluster instance s1 serving 0 of 2 plant(s)"),
            std::string::npos)
      << s.Connected().reason;
  const Server::Health ready = s.Ready();
  EXPECT_FALSE(ready.ok);
  EXPECT_NE(ready.reason.find("cluster instance s1: no valid lease (none granted yet), commands "
                              "withheld; 0 of 4 shard(s) held; etcd unreachable or failing: "),
            std::string::npos)
      << ready.reason;
  s.Stop();
}

// Without a cluster section the page has no aemc_cluster_ series.
TEST(ServerMetrics, NoClusterSeriesWithoutTheSection) {
  FakeBroker t;
  ServerOptions o;
  o.notify = [](const std::string&) {};
  Server s(Config(), t.Factory(), o);
  EXPECT_EQ(RenderMetrics(s, SteadyNowUs()).find("aemc_cluster_"), std::string::npos);
  EXPECT_FALSE(json::parse(s.CountersJson(0)).contains("cluster"));
}

}  // namespace
}  // namespace aemc::server
