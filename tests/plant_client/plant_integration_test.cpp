// The real aemc-plant binary against a real mosquitto (one per test, on a free loopback port),
// driven by a scripted command publisher over aemc::mqtt (Paho): commands applied at their
// apply time (seen through the echo), stale ones rejected, fallback after validity, bad
// commands ignored with a reason while measurements keep flowing, SIGTERM and the last will,
// a broker restart, exit codes.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/stat.h>

#include <condition_variable>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>

#include "aemc/mqtt/paho_transport.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/controller_config.h"
#include "aemc/test/mosquitto_broker.h"
#include "aemc/test/mqtt_client.h"
#include "aemc/test/subprocess.h"
#include "cmd_payload.h"

namespace aemc::plant_app {
namespace {

using aemc::test::MosquittoBroker;
using aemc::test::Subprocess;
using aemc::test::TempDir;
using nlohmann::json;
using std::chrono::milliseconds;
using std::chrono::seconds;
using Clock = std::chrono::steady_clock;

const char kMeas[] = "aemc/v1/plant/cil1/meas";
const char kCmd[] = "aemc/v1/plant/cil1/cmd";
const char kStatus[] = "aemc/v1/plant/cil1/status";

// config/plant-cil.json on the test's broker, with short delays so a test stays short.
json PlantJson(const MosquittoBroker& broker) {
  json j = proto::ReadJsonFile(std::string(AEMC_SOURCE_DIR) + "/config/plant-cil.json");
  j["broker"]["uri"] = broker.uri();
  j["broker"]["reconnect_min_s"] = 1;
  j["broker"]["reconnect_max_s"] = 1;
  j["broker"]["keepalive_s"] = 5;
  j["uplink"]["delay_s"] = 0.05;
  j["downlink"]["delay_s"] = 0.05;
  j["duration_s"] = 0;  // until SIGTERM
  j["logging"]["counters_period_s"] = 0;
  return j;
}

// The scripted other side (the server's role): an aemc::mqtt client that records everything.
class Script {
 public:
  explicit Script(const MosquittoBroker& broker, const std::string& id = "it-script") {
    mqtt::ClientOptions o;
    o.uri = broker.uri();
    o.client_id = id;
    o.reconnect_min_s = 1;
    o.reconnect_max_s = 1;
    transport_ = mqtt::MakePahoTransport(o);
    transport_->SetMessageHandler([this](mqtt::Message&& m) {
      {
        std::lock_guard<std::mutex> lock(mu_);
        messages_.push_back(std::move(m));
      }
      cv_.notify_all();
    });
    transport_->Subscribe(kMeas, 0);
    transport_->Subscribe(kStatus, 1);
    transport_->Start();
    EXPECT_TRUE(transport_->WaitConnected(milliseconds(5000)));
  }
  ~Script() { transport_->Stop(std::nullopt, milliseconds(1000)); }

  void Publish(const std::string& topic, const std::string& payload) {
    EXPECT_EQ(transport_->Publish(topic, payload, 0, false), mqtt::PublishResult::kOk);
  }
  std::size_t Mark() {
    std::lock_guard<std::mutex> lock(mu_);
    return messages_.size();
  }
  std::optional<mqtt::Message> WaitFor(const std::function<bool(const mqtt::Message&)>& pred,
                                       milliseconds timeout, std::size_t from = 0) {
    std::unique_lock<std::mutex> lock(mu_);
    std::optional<mqtt::Message> found;
    cv_.wait_for(lock, timeout, [&] {
      for (std::size_t i = from; i < messages_.size(); ++i) {
        if (pred(messages_[i])) {
          found = messages_[i];
          return true;
        }
      }
      return false;
    });
    return found;
  }
  std::vector<proto::Meas> Measurements() {
    std::lock_guard<std::mutex> lock(mu_);
    std::vector<proto::Meas> out;
    for (const auto& m : messages_) {
      if (m.topic != kMeas) continue;
      auto d = proto::decode_meas(m.payload, proto::Limits{});
      EXPECT_TRUE(d.ok()) << m.payload;
      if (d.ok()) out.push_back(d.value());
    }
    return out;
  }

 private:
  std::unique_ptr<mqtt::Transport> transport_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::vector<mqtt::Message> messages_;
};

bool IsStatus(const mqtt::Message& m, proto::Status::State s) {
  if (m.topic != kStatus) return false;
  auto st = proto::decode_status(m.payload);
  return st.ok() && st.value().state == s;
}

std::optional<proto::Meas> AsMeas(const mqtt::Message& m) {
  if (m.topic != kMeas) return std::nullopt;
  auto d = proto::decode_meas(m.payload, proto::Limits{});
  if (!d.ok()) return std::nullopt;
  return d.value();
}

using testing::Cmd;

class Plant {
 public:
  Plant(const TempDir& dir, const json& config, std::vector<std::string> extra = {})
      : summary_(dir.path() + "/summary.json"), trace_(dir.path() + "/trace.csv") {
    const std::string file = dir.Write("plant.json", config.dump(2));
    std::vector<std::string> argv = {AEMC_PLANT_EXE, "--config",    file,   "--summary-json",
                                     summary_,       "--trace-csv", trace_, "--no-status"};
    argv.insert(argv.end(), extra.begin(), extra.end());
    process_ = Subprocess(argv, dir.path() + "/plant.log");
  }
  Subprocess& process() { return process_; }
  json Summary() const { return proto::ReadJsonFile(summary_); }
  const std::string& trace() const { return trace_; }

 private:
  std::string summary_, trace_;
  Subprocess process_;
};

std::size_t CountLines(const std::string& file) {
  std::ifstream in(file);
  std::size_t n = 0;
  std::string line;
  while (std::getline(in, line)) ++n;
  return n;
}

TEST(PlantAppIntegration, CommandsAtApplyTimeStaleRejectedFallbackBadIgnoredSigtermOffline) {
  MosquittoBroker broker;
  broker.Start();
  Script script(broker);
  TempDir dir;
  Plant plant(dir, PlantJson(broker));
  ASSERT_TRUE(script.WaitFor(
      [](const mqtt::Message& m) { return IsStatus(m, proto::Status::State::kOnline); },
      seconds(10)))
      << plant.process().ReadLog();
  const auto first =
      script.WaitFor([](const mqtt::Message& m) { return AsMeas(m).has_value(); }, seconds(5));
  ASSERT_TRUE(first.has_value()) << plant.process().ReadLog();
  const std::int64_t t1 = *AsMeas(*first)->t_us;

  // Apply 600 ms of plant time after that sample (it is ~50 ms old on arrival), valid 500 ms.
  const std::int64_t apply = t1 + 600000, valid = 500000;
  script.Publish(kCmd, Cmd(1, apply, 2.0, valid));
  script.Publish(kCmd, "garbage");
  script.Publish(
      kCmd,
      R"({"v":1,"seq":2,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[NaN],"valid_us":1000})");
  script.Publish(
      kCmd,
      R"({"v":1,"seq":2,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.0,2.0],"valid_us":1000})");
  script.Publish("aemc/v1/plant/other/cmd", Cmd(3, 0, 5.0, 1000000));  // not for this plant

  const auto echoed = script.WaitFor(
      [](const mqtt::Message& m) {
        auto x = AsMeas(m);
        return x && x->applied && x->applied->seq == 1;
      },
      seconds(5));
  ASSERT_TRUE(echoed.has_value()) << plant.process().ReadLog();
  const proto::Meas e = *AsMeas(*echoed);
  EXPECT_EQ(e.applied->t_us, apply) << "applied exactly at apply_at_us";
  EXPECT_GE(*e.t_us, apply);
  EXPECT_LT(*e.t_us, apply + 40000) << "the first sample after apply_at carries the echo";

  script.Publish(kCmd, Cmd(1, apply, 9.0, valid));  // same seq again: stale
  const auto after = script.WaitFor(
      [&](const mqtt::Message& m) {
        auto x = AsMeas(m);
        return x && *x->t_us >= apply + valid + 80000;
      },
      seconds(5));
  ASSERT_TRUE(after.has_value());

  plant.process().Signal(SIGTERM);
  const auto code = plant.process().Wait(milliseconds(5000));
  ASSERT_TRUE(code.has_value()) << "no exit after SIGTERM";
  EXPECT_EQ(*code, 0) << plant.process().ReadLog();
  ASSERT_TRUE(script.WaitFor(
      [](const mqtt::Message& m) { return IsStatus(m, proto::Status::State::kOffline); },
      seconds(5)));

  // What the server side saw: every sample in order, no echo before apply_at, the echo
  // {1, apply} exactly in [apply, apply + valid), none after (fallback).
  const auto meas = script.Measurements();
  ASSERT_GT(meas.size(), 30u);
  for (std::size_t i = 1; i < meas.size(); ++i) {
    EXPECT_EQ(meas[i].seq, meas[i - 1].seq + 1) << "measurements kept flowing, in order";
    EXPECT_EQ(*meas[i].t_us - *meas[i - 1].t_us, 40000);
  }
  int during = 0;
  for (const proto::Meas& m : meas) {
    const bool in_force = *m.t_us >= apply && *m.t_us < apply + valid;
    EXPECT_EQ(m.applied.has_value(), in_force) << "t_us " << *m.t_us;
    if (m.applied) {
      EXPECT_EQ(m.applied->seq, 1u);
      EXPECT_EQ(m.applied->t_us, apply);
      ++during;
    }
  }
  EXPECT_GE(during, 12);  // 500 ms / 40 ms

  // A fresh client gets the retained offline status.
  aemc::test::TestMqttClient late(broker.uri(), "it-late");
  late.Connect();
  late.Subscribe(kStatus, 1);
  const auto retained = late.WaitForTopic(kStatus, milliseconds(3000));
  ASSERT_TRUE(retained.has_value());
  EXPECT_TRUE(retained->retained);
  EXPECT_EQ(proto::decode_status(retained->payload).value().state, proto::Status::State::kOffline);

  const json s = plant.Summary();
  EXPECT_EQ(s["stopped_by"], "stop");
  EXPECT_EQ(s["commands"]["received"], 5) << "the other plant's command never arrived";
  EXPECT_EQ(s["commands"]["rejected"]["malformed_json"], 2);
  EXPECT_EQ(s["commands"]["rejected"]["wrong_size"], 1);
  EXPECT_EQ(s["commands"]["rejected_total"], 3);
  EXPECT_EQ(s["commands"]["accepted"], 1);
  EXPECT_EQ(s["commands"]["stale"], 1);
  EXPECT_EQ(s["commands"]["took_effect"], 1);
  EXPECT_EQ(s["fallback"]["count"], 1);
  EXPECT_EQ(s["applied_after_validity"], 0);
  EXPECT_EQ(s["uplink"]["dropped_total"], 0);
  // The trace accounts for every sample and every publish attempt.
  const std::uint64_t samples = s["samples"];
  EXPECT_EQ(CountLines(plant.trace()), samples + 1);
  EXPECT_EQ(CountLines(plant.trace() + ".uplink.csv"), samples + 1);
  EXPECT_EQ(
      CountLines(plant.trace() + ".publish.csv"),
      s["published"].get<std::uint64_t>() + s["uplink"]["pending_at_end"].get<std::uint64_t>() + 1);
  EXPECT_GE(s["published"].get<std::uint64_t>(), meas.size());
}

TEST(PlantAppIntegration, LastWillLeavesOfflineRetainedWhenThePlantDies) {
  MosquittoBroker broker;
  broker.Start();
  Script script(broker);
  TempDir dir;
  Plant plant(dir, PlantJson(broker));
  ASSERT_TRUE(script.WaitFor(
      [](const mqtt::Message& m) { return IsStatus(m, proto::Status::State::kOnline); },
      seconds(10)))
      << plant.process().ReadLog();
  const std::size_t mark = script.Mark();
  plant.process().Kill();  // SIGKILL: no orderly offline, the broker fires the will
  ASSERT_TRUE(script.WaitFor(
      [](const mqtt::Message& m) { return IsStatus(m, proto::Status::State::kOffline); },
      seconds(8), mark))
      << "no last will";
  aemc::test::TestMqttClient late(broker.uri(), "it-late");
  late.Connect();
  late.Subscribe(kStatus, 1);
  const auto retained = late.WaitForTopic(kStatus, milliseconds(3000));
  ASSERT_TRUE(retained.has_value());
  EXPECT_TRUE(retained->retained);
  EXPECT_EQ(proto::decode_status(retained->payload).value().state, proto::Status::State::kOffline);
}

TEST(PlantAppIntegration, BrokerGoneFallbackThenReconnectAndOnlineAgain) {
  MosquittoBroker broker;
  broker.Start();
  TempDir dir;
  Plant plant(dir, PlantJson(broker));
  {
    Script script(broker);
    ASSERT_TRUE(script.WaitFor(
        [](const mqtt::Message& m) { return IsStatus(m, proto::Status::State::kOnline); },
        seconds(10)))
        << plant.process().ReadLog();
    ASSERT_TRUE(
        script.WaitFor([](const mqtt::Message& m) { return AsMeas(m).has_value(); }, seconds(5)));
    script.Publish(kCmd, Cmd(1, 0, 1.5, 1200000));  // on arrival, valid 1.2 s
    ASSERT_TRUE(script.WaitFor(
        [](const mqtt::Message& m) {
          auto x = AsMeas(m);
          return x && x->applied && x->applied->seq == 1;
        },
        seconds(5)));
  }
  broker.Stop();  // the server's commands cannot come any more
  std::this_thread::sleep_for(milliseconds(1500));
  broker.Start();
  {
    Script script(broker, "it-script-2");
    const auto online = script.WaitFor(
        [](const mqtt::Message& m) { return IsStatus(m, proto::Status::State::kOnline); },
        seconds(10));
    ASSERT_TRUE(online.has_value()) << "the plant did not come back online\n"
                                    << plant.process().ReadLog();
    // The measurements of the outage were kept and come first, in seq order, some still
    // echoing seq 1 (in force for 1.2 s: it ends within the 1.5 s outage, and outlasts a broker
    // that takes a few hundred ms to stop on a loaded machine); then the safe command: no echo.
    const auto m = script.WaitFor(
        [](const mqtt::Message& x) {
          auto y = AsMeas(x);
          return y && !y->applied.has_value();
        },
        seconds(5));
    ASSERT_TRUE(m.has_value()) << "no measurement on the safe command after the reconnect";
    const std::vector<proto::Meas> after = script.Measurements();
    ASSERT_GE(after.size(), 2u);
    for (std::size_t i = 1; i < after.size(); ++i) {
      EXPECT_EQ(after[i].seq, after[i - 1].seq + 1) << "a gap or a reordering at " << i;
    }
    EXPECT_TRUE(after.front().applied.has_value() && after.front().applied->seq == 1)
        << "the first kept measurement was taken while seq 1 was in force";
  }
  plant.process().Signal(SIGTERM);
  const auto code = plant.process().Wait(milliseconds(5000));
  ASSERT_TRUE(code.has_value());
  EXPECT_EQ(*code, 0);
  const json s = plant.Summary();
  EXPECT_EQ(s["commands"]["accepted"], 1);
  EXPECT_EQ(s["fallback"]["count"], 1);
  EXPECT_GT(s["fallback"]["total_s"].get<double>(), 0.5);
  EXPECT_TRUE(s["fallback"]["at_end"].get<bool>());
  EXPECT_GE(s["transport"]["connects"].get<int>(), 2);
  EXPECT_GE(s["transport"]["connection_losses"].get<int>(), 1);
  // 1.5 s of outage at 25 Hz, kept (up to 256) and all sent after the reconnect.
  EXPECT_GE(s["uplink"]["offline_buffered"].get<int>(), 30);
  EXPECT_EQ(s["uplink"]["offline_sent"], s["uplink"]["offline_buffered"]);
  EXPECT_EQ(s["uplink"]["dropped_total"], 0);
  EXPECT_EQ(s["applied_after_validity"], 0);
  const std::string log = plant.process().ReadLog();
  EXPECT_NE(log.find("fallback: command seq 1 ran out of validity"), std::string::npos) << log;
}

// Issue 11 item 5: a broker that refuses the plant's credentials. The plant must say so (the
// reason code and its meaning, the fields to check) and, never having connected, exit 4
// instead of 0 at the end of its run.
TEST(PlantAppIntegration, RefusedCredentialsAreNamedAndExitFour) {
  TempDir dir;
  dir.Write("passwd", "");
  ASSERT_EQ(std::system(("/usr/bin/mosquitto_passwd -b " + dir.path() + "/passwd aemc s3cret")
                            .c_str()),
            0);
  // mosquitto drops root privileges before it reads the password file.
  ::chmod(dir.path().c_str(), 0755);
  ::chmod((dir.path() + "/passwd").c_str(), 0644);
  aemc::test::MosquittoOptions mo;
  mo.allow_anonymous = false;
  mo.extra_config = "password_file " + dir.path() + "/passwd\n";
  MosquittoBroker broker(mo);
  broker.Start();
  json j = PlantJson(broker);
  j["broker"]["username"] = "aemc";
  j["broker"]["password_file"] = dir.Write("bad.pw", "guess\n");
  j["broker"]["connect_wait_s"] = 0.5;
  j["duration_s"] = 1.5;
  Subprocess plant({AEMC_PLANT_EXE, "--config", dir.Write("plant.json", j.dump())},
                   dir.path() + "/plant.log");
  const auto code = plant.Wait(milliseconds(15000));
  ASSERT_TRUE(code.has_value());
  EXPECT_EQ(*code, 4) << plant.ReadLog();
  const std::string log = plant.ReadLog();
  EXPECT_NE(log.find("never connected to the broker: the broker refused the connection: reason "
                     "code 135 (Not authorized)"),
            std::string::npos)
      << log;
  EXPECT_NE(log.find("broker.password_file"), std::string::npos) << log;
}

TEST(PlantAppIntegration, BadConfigurationAndBadCommandLineExitCodes) {
  TempDir dir;
  json j = proto::ReadJsonFile(std::string(AEMC_SOURCE_DIR) + "/config/plant-cil.json");
  j["uplink"]["loss"] = {{"kind", "bernoulli"}, {"p", 2.0}};
  const std::string file = dir.Write("bad.json", j.dump());
  Subprocess bad({AEMC_PLANT_EXE, "--config", file}, dir.path() + "/bad.log");
  const auto code = bad.Wait(milliseconds(5000));
  ASSERT_TRUE(code.has_value());
  EXPECT_EQ(*code, 3);
  EXPECT_NE(bad.ReadLog().find("uplink.loss.p"), std::string::npos) << bad.ReadLog();

  Subprocess usage({AEMC_PLANT_EXE, "--config", file, "--no-such-flag"}, dir.path() + "/usage.log");
  const auto code2 = usage.Wait(milliseconds(5000));
  ASSERT_TRUE(code2.has_value());
  EXPECT_EQ(*code2, 2);
}

}  // namespace
}  // namespace aemc::plant_app
