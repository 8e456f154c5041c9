// An in-process broker for the server's unit tests: the Server's factory makes one
// FakeTransport per worker on it; the test injects messages as the broker would (to every
// connection with a matching subscription, on the injecting thread, as that connection's
// delivery thread) and reads what all connections published, in order.
#pragma once

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "aemc/mqtt/transport.h"
#include "aemc/server/server.h"

namespace aemc::server::testing {

/// MQTT filter matching with '+' (one level) and '#' (the rest).
inline bool TopicMatches(std::string_view filter, std::string_view topic) {
  while (true) {
    const std::size_t f = filter.find('/');
    const std::size_t t = topic.find('/');
    const std::string_view fl = filter.substr(0, f);
    const std::string_view tl = topic.substr(0, t);
    if (fl == "#") return true;
    if (fl != "+" && fl != tl) return false;
    if (f == std::string_view::npos || t == std::string_view::npos) {
      return f == std::string_view::npos && t == std::string_view::npos;
    }
    filter.remove_prefix(f + 1);
    topic.remove_prefix(t + 1);
  }
}

class FakeBroker;

class FakeTransport final : public mqtt::Transport {
 public:
  explicit FakeTransport(FakeBroker& broker) : broker_(broker) {}
  void SetMessageHandler(MessageHandler h) override { on_message_ = std::move(h); }
  void SetConnectionHandler(ConnectionHandler h) override { on_connection_ = std::move(h); }
  void SetSubscribedHandler(SubscribedHandler h) override { on_subscribed_ = std::move(h); }
  void Subscribe(const std::string& filter, int qos) override;
  bool Unsubscribe(const std::string& filter) override;
  void SetOnlineMessage(const mqtt::Message& m) override;
  void Start() override;
  bool WaitConnected(std::chrono::milliseconds) override { return connected(); }
  bool connected() const override;
  bool subscribed() const override;
  mqtt::PublishResult Publish(const mqtt::Message& m) override;
  void Stop(const std::optional<mqtt::Message>& final_message, std::chrono::milliseconds) override;
  mqtt::TransportCounters counters() const override { return {}; }

  // ---- test side ----
  /// What the broker would do on (re)connect: the connection handler, then (unless the
  /// broker holds SUBACKs back) the online status and the subscribed handler.
  void SetConnected(bool on);
  /// The SUBACKs held back by FakeBroker::set_hold_subacks() arrive.
  void AnswerSubscriptions();
  /// Delivers a message as the transport's thread would, if a subscription matches.
  void Deliver(const std::string& topic, const std::string& payload, bool retained);
  std::vector<std::pair<std::string, int>> Subscriptions() const;
  bool stopped() const;

 private:
  FakeBroker& broker_;
  MessageHandler on_message_;
  ConnectionHandler on_connection_;
  SubscribedHandler on_subscribed_;
  bool subscribed_ = false;
  std::vector<std::pair<std::string, int>> subscriptions_;  // under broker_.mu_
  std::optional<mqtt::Message> online_;
  bool connected_ = false;
  bool stopped_ = false;
};

class FakeBroker {
 public:
  /// The Server's factory: one FakeTransport per worker, kept here.
  TransportFactory Factory() {
    return [this](std::size_t) {
      auto t = std::make_unique<FakeTransport>(*this);
      std::lock_guard<std::mutex> lock(mu_);
      connections_.push_back(t.get());
      return std::unique_ptr<mqtt::Transport>(std::move(t));
    };
  }

  void set_connect_on_start(bool on) { connect_on_start_ = on; }
  /// Connections come up without their SUBACKs until AnswerSubscriptions().
  void set_hold_subacks(bool on) { hold_subacks_ = on; }
  void set_refuse(bool on) {
    std::lock_guard<std::mutex> lock(mu_);
    refuse_ = on;
  }
  /// Every connection goes up or down.
  void SetConnected(bool on) {
    for (FakeTransport* c : Connections()) c->SetConnected(on);
  }
  /// To every connection with a matching subscription, on this thread.
  void Inject(const std::string& topic, const std::string& payload, bool retained = false) {
    for (FakeTransport* c : Connections()) c->Deliver(topic, payload, retained);
  }
  std::vector<mqtt::Message> Published() const {
    std::lock_guard<std::mutex> lock(mu_);
    return published_;
  }
  FakeTransport& connection(std::size_t k) { return *Connections().at(k); }
  std::size_t size() const {
    std::lock_guard<std::mutex> lock(mu_);
    return connections_.size();
  }
  /// True when every connection was stopped.
  bool stopped() {
    bool all = true;
    for (FakeTransport* c : Connections()) all = all && c->stopped();
    return all;
  }
  /// Waits until `pred(published)` holds or the timeout passes.
  bool WaitUntil(const std::function<bool(const std::vector<mqtt::Message>&)>& pred,
                 std::chrono::milliseconds timeout) {
    std::unique_lock<std::mutex> lock(mu_);
    return cv_.wait_for(lock, timeout, [&] { return pred(published_); });
  }

 private:
  friend class FakeTransport;
  std::vector<FakeTransport*> Connections() const {
    std::lock_guard<std::mutex> lock(mu_);
    return connections_;
  }

  mutable std::mutex mu_;  // everything below and the connections' state
  std::condition_variable cv_;
  std::vector<FakeTransport*> connections_;
  std::vector<mqtt::Message> published_;
  bool connect_on_start_ = true;
  bool hold_subacks_ = false;
  bool refuse_ = false;
};

inline void FakeTransport::Subscribe(const std::string& filter, int qos) {
  std::lock_guard<std::mutex> lock(broker_.mu_);
  subscriptions_.emplace_back(filter, qos);
}
inline bool FakeTransport::Unsubscribe(const std::string& filter) {
  std::lock_guard<std::mutex> lock(broker_.mu_);
  subscriptions_.erase(std::remove_if(subscriptions_.begin(), subscriptions_.end(),
                                      [&](const auto& s) { return s.first == filter; }),
                       subscriptions_.end());
  return true;
}
inline void FakeTransport::SetOnlineMessage(const mqtt::Message& m) {
  std::lock_guard<std::mutex> lock(broker_.mu_);
  online_ = m;
}
inline void FakeTransport::Start() {
  if (broker_.connect_on_start_) SetConnected(true);
}
inline bool FakeTransport::connected() const {
  std::lock_guard<std::mutex> lock(broker_.mu_);
  return connected_;
}
inline bool FakeTransport::subscribed() const {
  std::lock_guard<std::mutex> lock(broker_.mu_);
  return connected_ && subscribed_;
}
inline mqtt::PublishResult FakeTransport::Publish(const mqtt::Message& m) {
  {
    std::lock_guard<std::mutex> lock(broker_.mu_);
    if (!connected_) return mqtt::PublishResult::kNotConnected;
    if (broker_.refuse_) return mqtt::PublishResult::kBackpressure;
    broker_.published_.push_back(m);
  }
  broker_.cv_.notify_all();
  return mqtt::PublishResult::kOk;
}
inline void FakeTransport::Stop(const std::optional<mqtt::Message>& final_message,
                                std::chrono::milliseconds) {
  std::lock_guard<std::mutex> lock(broker_.mu_);
  if (stopped_) return;
  stopped_ = true;
  if (final_message && connected_) broker_.published_.push_back(*final_message);
  connected_ = false;
}
inline void FakeTransport::SetConnected(bool on) {
  {
    std::lock_guard<std::mutex> lock(broker_.mu_);
    if (stopped_) return;
    connected_ = on;
    subscribed_ = false;
  }
  if (on_connection_) on_connection_(on, on ? "fake connect" : "fake loss");
  if (on && !broker_.hold_subacks_) AnswerSubscriptions();
}
inline void FakeTransport::AnswerSubscriptions() {
  {
    std::lock_guard<std::mutex> lock(broker_.mu_);
    if (stopped_ || !connected_) return;
    subscribed_ = true;
    if (online_) broker_.published_.push_back(*online_);
  }
  broker_.cv_.notify_all();
  if (on_subscribed_) on_subscribed_();
}
inline void FakeTransport::Deliver(const std::string& topic, const std::string& payload,
                                   bool retained) {
  bool match = false;
  {
    std::lock_guard<std::mutex> lock(broker_.mu_);
    for (const auto& s : subscriptions_) match = match || TopicMatches(s.first, topic);
  }
  if (match && on_message_) on_message_(mqtt::Message{topic, payload, 0, retained, 0});
}
inline std::vector<std::pair<std::string, int>> FakeTransport::Subscriptions() const {
  std::lock_guard<std::mutex> lock(broker_.mu_);
  return subscriptions_;
}
inline bool FakeTransport::stopped() const {
  std::lock_guard<std::mutex> lock(broker_.mu_);
  return stopped_;
}

}  // namespace aemc::server::testing
