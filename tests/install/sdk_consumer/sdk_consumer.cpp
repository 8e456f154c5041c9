// Consumer of the installed plant SDK: a PlantClient over a loopback transport of the user's
// own (one command in, the actuators written, one measurement out with its echo), a bad config
// field refused by name, and a PlantClient on the SDK's Paho transport made (not started: no
// broker here), so the Paho libraries are linked from the installed package's dependencies.
#include <cstdio>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "aemc/mqtt/transport.h"
#include "aemc/plant_sdk/plant_client.h"

namespace {

int failures = 0;
void Check(bool ok, const char* what) {
  if (!ok) {
    std::printf("FAIL: %s\n", what);
    ++failures;
  }
}

// Always connected; keeps what is published; Deliver() plays a message from the broker.
class Loopback final : public aemc::mqtt::Transport {
 public:
  void SetMessageHandler(MessageHandler h) override { on_message_ = std::move(h); }
  void SetConnectionHandler(ConnectionHandler h) override { on_connection_ = std::move(h); }
  void Subscribe(const std::string& filter, int) override { subscribed_.push_back(filter); }
  void SetOnlineMessage(const aemc::mqtt::Message& m) override { published_.push_back(m); }
  void Start() override {
    if (on_connection_) on_connection_(true, "loopback");
  }
  bool WaitConnected(std::chrono::milliseconds) override { return true; }
  bool connected() const override { return true; }
  using Transport::Publish;
  aemc::mqtt::PublishResult Publish(const aemc::mqtt::Message& m) override {
    published_.push_back(m);
    return aemc::mqtt::PublishResult::kOk;
  }
  void Stop(const std::optional<aemc::mqtt::Message>& m, std::chrono::milliseconds) override {
    if (m) published_.push_back(*m);
  }
  aemc::mqtt::TransportCounters counters() const override { return {}; }
  void Deliver(const std::string& topic, const std::string& payload) {
    on_message_(aemc::mqtt::Message{topic, payload, 0, false, 0});
  }
  std::vector<std::string> subscribed_;
  std::vector<aemc::mqtt::Message> published_;

 private:
  MessageHandler on_message_;
  ConnectionHandler on_connection_;
};

}  // namespace

int main() {
  const aemc::plant_sdk::PlantClientConfig config = aemc::plant_sdk::ParsePlantClientConfig(
      {{"plant_id", "lab1"}, {"broker", {{"uri", "tcp://127.0.0.1:1883"}}}});
  try {
    aemc::plant_sdk::ParsePlantClientConfig({{"ny", 9}});
    Check(false, "ny 9 accepted");
  } catch (const std::invalid_argument& e) {
    Check(std::string(e.what()).find("ny") != std::string::npos, "the error names ny");
  }

  Loopback link;
  std::vector<std::vector<double>> writes;
  aemc::plant_sdk::PlantClient plant(
      config, [&](const std::vector<double>& u) { writes.push_back(u); }, &link);
  plant.Start();
  Check(writes.size() == 1 && writes[0] == std::vector<double>{0.0}, "safe command written");
  Check(link.subscribed_ == std::vector<std::string>{"aemc/v1/plant/lab1/cmd"}, "subscribed");
  // apply_at_us 0: at once; valid for 100 s, longer than this program runs.
  link.Deliver("aemc/v1/plant/lab1/cmd",
               R"({"v":1,"seq":7,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.5],)"
               R"("valid_us":100000000})");
  plant.Poll();
  Check(writes.size() == 2 && writes[1] == std::vector<double>{1.5}, "command written");
  const auto m = plant.Publish(aemc::plant_sdk::Reading{{0.25}, std::nullopt});
  Check(m.has_value() && m->seq == 1 && m->has_applied, "measurement with its echo");
  const aemc::mqtt::Message& last = link.published_.back();
  Check(last.topic == "aemc/v1/plant/lab1/meas", "published on the meas topic");
  Check(last.payload.find("\"seq\":7") != std::string::npos, "the echo names seq 7");
  const aemc::plant_sdk::ClientCounters c = plant.counters();
  Check(c.commands.received == 1 && c.buffer.accepted == 1 && c.published == 1, "counters");
  plant.Stop();

  // The SDK's own transport (Paho MQTT C++), made and destroyed without a broker.
  aemc::plant_sdk::PlantClient paho(config, nullptr);
  Check(paho.counters().samples == 0, "Paho PlantClient made");

  std::printf("sdk_consumer: %s (SDK %s)\n", failures == 0 ? "ok" : "FAILED",
              aemc::plant_sdk::Version());
  return failures == 0 ? 0 : 1;
}
