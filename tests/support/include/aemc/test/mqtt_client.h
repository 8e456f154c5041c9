// A plain Paho MQTT 5 client for integration tests: the other side of the daemon (plant,
// operator, observer), independent of aemc::mqtt so it tests that too.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace aemc::test {

struct ReceivedMessage {
  std::string topic;
  std::string payload;
  int qos = 0;
  bool retained = false;
  std::optional<std::uint32_t> message_expiry_s;  ///< MQTT 5 property, as delivered
  std::chrono::steady_clock::time_point at;
};

class TestMqttClient {
 public:
  TestMqttClient(const std::string& uri, const std::string& client_id);
  ~TestMqttClient();
  TestMqttClient(const TestMqttClient&) = delete;
  TestMqttClient& operator=(const TestMqttClient&) = delete;

  /// Connects (MQTT 5, clean start). @throws std::runtime_error on failure or timeout.
  void Connect(std::chrono::milliseconds timeout = std::chrono::milliseconds(5000));
  /// Subscribes and waits for the SUBACK. @throws std::runtime_error.
  void Subscribe(const std::string& filter, int qos = 1);
  /// Publishes and waits for completion. @throws std::runtime_error.
  void Publish(const std::string& topic, const std::string& payload, int qos = 0,
               bool retain = false);
  void Disconnect();

  /// Number of messages received so far (a mark for WaitFor's `from`).
  std::size_t Mark() const;
  /// The first message with index >= from that satisfies `pred`, waiting up to `timeout`.
  std::optional<ReceivedMessage> WaitFor(const std::function<bool(const ReceivedMessage&)>& pred,
                                         std::chrono::milliseconds timeout, std::size_t from = 0);
  /// Same, for any message on `topic`.
  std::optional<ReceivedMessage> WaitForTopic(const std::string& topic,
                                              std::chrono::milliseconds timeout,
                                              std::size_t from = 0);
  std::vector<ReceivedMessage> Messages() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace aemc::test
