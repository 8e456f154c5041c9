// TestMqttClient over mqtt::async_client; received messages are kept in arrival order.
#include "aemc/test/mqtt_client.h"

#include <mqtt/async_client.h>

#include <condition_variable>
#include <mutex>
#include <stdexcept>

namespace aemc::test {

struct TestMqttClient::Impl {
  Impl(const std::string& uri, const std::string& id)
      : client(uri, id, ::mqtt::create_options(MQTTVERSION_5)) {}
  ::mqtt::async_client client;
  mutable std::mutex mu;
  std::condition_variable cv;
  std::vector<ReceivedMessage> messages;
};

TestMqttClient::TestMqttClient(const std::string& uri, const std::string& client_id)
    : impl_(std::make_unique<Impl>(uri, client_id)) {
  Impl* impl = impl_.get();
  impl_->client.set_message_callback([impl](::mqtt::const_message_ptr m) {
    ReceivedMessage r;
    r.topic = m->get_topic();
    r.payload = m->get_payload_str();
    r.qos = m->get_qos();
    r.retained = m->is_retained();
    const auto& props = m->get_properties();
    if (props.contains(::mqtt::property::MESSAGE_EXPIRY_INTERVAL)) {
      r.message_expiry_s = static_cast<std::uint32_t>(
          ::mqtt::get<std::int32_t>(props, ::mqtt::property::MESSAGE_EXPIRY_INTERVAL));
    }
    r.at = std::chrono::steady_clock::now();
    {
      std::lock_guard<std::mutex> lock(impl->mu);
      impl->messages.push_back(std::move(r));
    }
    impl->cv.notify_all();
  });
}

TestMqttClient::~TestMqttClient() {
  try {
    Disconnect();
  } catch (...) {
  }
}

void TestMqttClient::Connect(std::chrono::milliseconds timeout) {
  auto opts = ::mqtt::connect_options_builder()
                  .mqtt_version(MQTTVERSION_5)
                  .clean_start(true)
                  .connect_timeout(std::chrono::seconds(5))
                  .finalize();
  try {
    if (!impl_->client.connect(opts)->wait_for(timeout)) {
      throw std::runtime_error("TestMqttClient: connect timed out");
    }
  } catch (const ::mqtt::exception& e) {
    throw std::runtime_error(std::string("TestMqttClient: connect failed: ") + e.what());
  }
}

void TestMqttClient::Subscribe(const std::string& filter, int qos) {
  try {
    if (!impl_->client.subscribe(filter, qos)->wait_for(std::chrono::seconds(5))) {
      throw std::runtime_error("TestMqttClient: subscribe timed out");
    }
  } catch (const ::mqtt::exception& e) {
    throw std::runtime_error(std::string("TestMqttClient: subscribe failed: ") + e.what());
  }
}

void TestMqttClient::Publish(const std::string& topic, const std::string& payload, int qos,
                             bool retain) {
  try {
    if (!impl_->client.publish(topic, payload.data(), payload.size(), qos, retain)
             ->wait_for(std::chrono::seconds(5))) {
      throw std::runtime_error("TestMqttClient: publish timed out");
    }
  } catch (const ::mqtt::exception& e) {
    throw std::runtime_error(std::string("TestMqttClient: publish failed: ") + e.what());
  }
}

void TestMqttClient::Disconnect() {
  if (impl_->client.is_connected()) impl_->client.disconnect()->wait_for(std::chrono::seconds(2));
}

std::size_t TestMqttClient::Mark() const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  return impl_->messages.size();
}

std::optional<ReceivedMessage> TestMqttClient::WaitFor(
    const std::function<bool(const ReceivedMessage&)>& pred, std::chrono::milliseconds timeout,
    std::size_t from) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  std::unique_lock<std::mutex> lock(impl_->mu);
  std::size_t i = from;
  for (;;) {
    for (; i < impl_->messages.size(); ++i) {
      if (pred(impl_->messages[i])) return impl_->messages[i];
    }
    if (impl_->cv.wait_until(lock, deadline) == std::cv_status::timeout) {
      for (; i < impl_->messages.size(); ++i) {
        if (pred(impl_->messages[i])) return impl_->messages[i];
      }
      return std::nullopt;
    }
  }
}

std::optional<ReceivedMessage> TestMqttClient::WaitForTopic(const std::string& topic,
                                                            std::chrono::milliseconds timeout,
                                                            std::size_t from) {
  return WaitFor([&](const ReceivedMessage& m) { return m.topic == topic; }, timeout, from);
}

std::vector<ReceivedMessage> TestMqttClient::Messages() const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  return impl_->messages;
}

}  // namespace aemc::test
