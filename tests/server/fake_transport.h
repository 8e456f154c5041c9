// An in-process Transport for the server's unit tests: the test injects messages as the
// broker would and reads what was published.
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

namespace aemc::server::testing {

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
    started_ = true;
    if (connect_on_start_) SetConnected(true);
  }
  bool WaitConnected(std::chrono::milliseconds) override { return connected(); }
  bool connected() const override {
    std::lock_guard<std::mutex> lock(mu_);
    return connected_;
  }
  mqtt::PublishResult Publish(const mqtt::Message& m) override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (!connected_) return mqtt::PublishResult::kNotConnected;
      if (refuse_) return mqtt::PublishResult::kBackpressure;
      published_.push_back(m);
    }
    cv_.notify_all();
    return mqtt::PublishResult::kOk;
  }
  void Stop(const std::optional<mqtt::Message>& final_message, std::chrono::milliseconds) override {
    std::lock_guard<std::mutex> lock(mu_);
    if (stopped_) return;
    stopped_ = true;
    if (final_message && connected_) published_.push_back(*final_message);
    connected_ = false;
  }
  mqtt::TransportCounters counters() const override { return {}; }

  // ---- test side ----
  void set_connect_on_start(bool on) { connect_on_start_ = on; }
  void set_refuse(bool on) {
    std::lock_guard<std::mutex> lock(mu_);
    refuse_ = on;
  }
  /// What the broker would do on (re)connect: the online status, then the handler.
  void SetConnected(bool on) {
    std::optional<mqtt::Message> online;
    {
      std::lock_guard<std::mutex> lock(mu_);
      connected_ = on;
      if (on && online_) published_.push_back(*online_);
    }
    if (on_connection_) on_connection_(on, on ? "fake connect" : "fake loss");
  }
  /// Delivers a message as the transport's thread would.
  void Inject(const std::string& topic, const std::string& payload, bool retained = false) {
    on_message_(mqtt::Message{topic, payload, 0, retained, 0});
  }
  std::vector<mqtt::Message> Published() const {
    std::lock_guard<std::mutex> lock(mu_);
    return published_;
  }
  std::vector<std::pair<std::string, int>> Subscriptions() const {
    std::lock_guard<std::mutex> lock(mu_);
    return subscriptions_;
  }
  bool stopped() const {
    std::lock_guard<std::mutex> lock(mu_);
    return stopped_;
  }
  /// Waits until `pred(published)` holds or the timeout passes.
  bool WaitUntil(const std::function<bool(const std::vector<mqtt::Message>&)>& pred,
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
  std::vector<mqtt::Message> published_;
  bool connect_on_start_ = true;
  bool connected_ = false;
  bool refuse_ = false;
  bool stopped_ = false;
  bool started_ = false;
};

}  // namespace aemc::server::testing
