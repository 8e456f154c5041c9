// An in-process Transport for the aemc-plant unit tests: the test injects messages as the
// broker would and reads what was published, with the steady-clock time of each Publish().
#pragma once

#include <chrono>
#include <condition_variable>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "aemc/mqtt/transport.h"

namespace aemc::plant_app::testing {

struct Published {
  mqtt::Message message;
  std::chrono::steady_clock::time_point at;
};

class FakeTransport final : public mqtt::Transport {
 public:
  void SetMessageHandler(MessageHandler h) override { on_message_ = std::move(h); }
  void SetConnectionHandler(ConnectionHandler h) override { on_connection_ = std::move(h); }
  void Subscribe(const std::string& filter, int qos) override {
    std::lock_guard<std::mutex> lock(mu_);
    subscriptions_.emplace_back(filter, qos);
  }
  void SetOnlineMessage(const mqtt::Message& m) override {
    std::lock_guard<std::mutex> lock(mu_);
    online_ = m;
  }
  void Start() override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      started_ = true;
      connected_ = connect_on_start_;
      if (connected_ && online_) published_.push_back({*online_, std::chrono::steady_clock::now()});
    }
    if (connect_on_start_ && on_connection_) on_connection_(true, "fake connect");
  }
  bool WaitConnected(std::chrono::milliseconds) override { return connected(); }
  bool connected() const override {
    std::lock_guard<std::mutex> lock(mu_);
    return connected_;
  }
  mqtt::PublishResult Publish(const mqtt::Message& m) override {
    std::function<void(std::size_t)> hook;
    std::size_t n = 0;
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (!connected_) return mqtt::PublishResult::kNotConnected;
      published_.push_back({m, std::chrono::steady_clock::now()});
      n = published_.size();
      hook = publish_hook_;
    }
    cv_.notify_all();
    if (hook) hook(n);  // outside the lock: it may sleep
    return mqtt::PublishResult::kOk;
  }
  void Stop(const std::optional<mqtt::Message>& final_message, std::chrono::milliseconds) override {
    std::lock_guard<std::mutex> lock(mu_);
    if (stopped_) return;
    stopped_ = true;
    final_ = final_message;
    if (final_message && connected_) {
      published_.push_back({*final_message, std::chrono::steady_clock::now()});
    }
    connected_ = false;
  }
  mqtt::TransportCounters counters() const override { return {}; }

  // ---- test side ----
  void set_connect_on_start(bool on) { connect_on_start_ = on; }
  /// The connection comes up or goes down, as the transport's thread would report it.
  void SetConnected(bool up) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      connected_ = up;
    }
    if (on_connection_) on_connection_(up, up ? "fake connect" : "fake loss");
  }
  /// Called after each publish with the number of messages published so far.
  void set_publish_hook(std::function<void(std::size_t)> hook) {
    std::lock_guard<std::mutex> lock(mu_);
    publish_hook_ = std::move(hook);
  }
  /// Delivers a message as the transport's thread would.
  void Inject(const std::string& topic, const std::string& payload, bool retained = false) {
    on_message_(mqtt::Message{topic, payload, 0, retained, 0});
  }
  std::vector<Published> Messages() const {
    std::lock_guard<std::mutex> lock(mu_);
    return published_;
  }
  std::vector<Published> On(const std::string& topic) const {
    std::vector<Published> out;
    for (auto& p : Messages()) {
      if (p.message.topic == topic) out.push_back(p);
    }
    return out;
  }
  std::vector<std::pair<std::string, int>> Subscriptions() const {
    std::lock_guard<std::mutex> lock(mu_);
    return subscriptions_;
  }
  std::optional<mqtt::Message> online() const {
    std::lock_guard<std::mutex> lock(mu_);
    return online_;
  }
  std::optional<mqtt::Message> final_message() const {
    std::lock_guard<std::mutex> lock(mu_);
    return final_;
  }
  bool stopped() const {
    std::lock_guard<std::mutex> lock(mu_);
    return stopped_;
  }
  /// Waits until `pred(published)` holds or the timeout passes.
  bool WaitUntil(const std::function<bool(const std::vector<Published>&)>& pred,
                 std::chrono::milliseconds timeout) {
    std::unique_lock<std::mutex> lock(mu_);
    return cv_.wait_for(lock, timeout, [&] { return pred(published_); });
  }

 private:
  MessageHandler on_message_;
  ConnectionHandler on_connection_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::vector<std::pair<std::string, int>> subscriptions_;
  std::optional<mqtt::Message> online_;
  std::optional<mqtt::Message> final_;
  std::vector<Published> published_;
  std::function<void(std::size_t)> publish_hook_;
  bool connect_on_start_ = true;
  bool connected_ = false;
  bool stopped_ = false;
  bool started_ = false;
};

}  // namespace aemc::plant_app::testing
