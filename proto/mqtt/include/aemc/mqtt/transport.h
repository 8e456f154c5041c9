// The publish/subscribe transport aemc-server and aemc-plant talk through: an interface, so the
// logic behind it is tested with an in-process fake and integration-tested with Paho.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>

namespace aemc::mqtt {

/// One MQTT application message, inbound or outbound.
struct Message {
  std::string topic;
  std::string payload;
  int qos = 0;            ///< 0, 1 or 2
  bool retained = false;  ///< outbound: retain flag; inbound: delivered from the retained store
  /// MQTT 5 message expiry interval [s]; 0 = none. Inbound: what the broker left of it.
  std::uint32_t message_expiry_s = 0;
};

/// Outcome of Transport::Publish(). Only kOk hands the message over; nothing is buffered for
/// later (a stale command is worse than none).
enum class PublishResult : std::uint8_t {
  kOk,            ///< handed to the client library (QoS 0: sent at most once)
  kNotConnected,  ///< no connection at the moment; dropped
  kBackpressure,  ///< too many publishes still in flight (ours or the library's bound); dropped
  kError,         ///< refused by the client library (bad topic, QoS, too large); dropped
};

/// Stable snake_case name ("ok", "not_connected", "backpressure", "error").
const char* to_string(PublishResult r) noexcept;

/// Monotonic counts since construction (all threads).
struct TransportCounters {
  std::uint64_t published = 0;  ///< PublishResult::kOk
  std::uint64_t publish_not_connected = 0;
  std::uint64_t publish_backpressure = 0;
  std::uint64_t publish_error = 0;
  std::uint64_t delivery_failures = 0;  ///< handed over, then reported failed by the library
  std::uint64_t received = 0;           ///< messages passed to the message handler
  std::uint64_t connects = 0;           ///< successful connects, first one included
  std::uint64_t connection_losses = 0;
  std::uint64_t connect_failures = 0;    ///< failed connect attempts (first and reconnects)
  std::uint64_t subscribe_failures = 0;  ///< refused (re)subscriptions
  std::uint64_t nodelay_failures = 0;    ///< connects whose socket did not get TCP_NODELAY
};

/// A connection to one broker. Publish(), connected() and counters() are thread-safe; the
/// set-up calls (Set*Handler, Subscribe, SetOnlineMessage) are made before Start().
class Transport {
 public:
  /// Called on the transport's own thread for every message on a subscribed filter. It must
  /// return quickly and never block (copy or move the message into a queue and return).
  using MessageHandler = std::function<void(Message&& message)>;
  /// Called on the transport's own thread on every connect (true), connection loss (false)
  /// and failed connect attempt (false; the first of an outage at once, then only when the
  /// cause changes or every 10 s, with the number of attempts) with the cause in words; same
  /// rules as MessageHandler.
  using ConnectionHandler = std::function<void(bool connected, const std::string& cause)>;
  /// Called on the transport's own thread once the broker answered every subscription of a
  /// connection (SUBACK), granted or refused (subscribed() tells which); same rules as
  /// MessageHandler.
  using SubscribedHandler = std::function<void()>;

  virtual ~Transport() = default;

  virtual void SetMessageHandler(MessageHandler handler) = 0;
  virtual void SetConnectionHandler(ConnectionHandler handler) = 0;
  /// A transport that does not track SUBACKs never calls it (subscribed() is connected()).
  virtual void SetSubscribedHandler(SubscribedHandler handler) { (void)handler; }
  /// Remembers a subscription; it is made on every connect and reconnect (clean start: the
  /// broker keeps nothing between connections).
  virtual void Subscribe(const std::string& filter, int qos) = 0;
  /// Forgets a subscription made with Subscribe() (the same filter) and, if connected, sends
  /// the UNSUBSCRIBE; thread-safe, may be called while running. False if this transport cannot
  /// unsubscribe (the default): its messages keep arriving and the caller drops them.
  virtual bool Unsubscribe(const std::string& filter) {
    (void)filter;
    return false;
  }
  /// Status published (retained) on every connect and reconnect, once the broker answered
  /// every subscription of the connection (so a peer that sees it can be sure its messages
  /// reach us), the counterpart of the last will in the options: the broker forgets retained
  /// messages when it restarts without persistence, so the status is re-published every time.
  virtual void SetOnlineMessage(const Message& message) = 0;

  /// Starts connecting and returns at once; retries with backoff until connected or Stop(),
  /// and reconnects the same way after every loss.
  virtual void Start() = 0;
  /// Waits up to `timeout` for a connection; true if connected.
  virtual bool WaitConnected(std::chrono::milliseconds timeout) = 0;
  virtual bool connected() const = 0;
  /// Connected, and the broker granted every subscription of this connection. Thread-safe.
  virtual bool subscribed() const { return connected(); }

  /// Publishes without blocking.
  virtual PublishResult Publish(const Message& message) = 0;
  PublishResult Publish(std::string topic, std::string payload, int qos, bool retain,
                        std::uint32_t message_expiry_s = 0) {
    return Publish(Message{std::move(topic), std::move(payload), qos, retain, message_expiry_s});
  }

  /// Orderly shutdown: publishes `final_message` if connected (for a server, its retained
  /// "offline" status: a normal disconnect does not fire the will), waits up to `timeout` for
  /// it and for the publishes in flight, then disconnects. No handler is called afterwards.
  /// Idempotent.
  virtual void Stop(const std::optional<Message>& final_message,
                    std::chrono::milliseconds timeout) = 0;

  virtual TransportCounters counters() const = 0;
  /// Why the newest connection attempt failed, in words an operator can act on (the broker's
  /// reason code and its meaning, the TLS error); empty if none failed.
  virtual std::string last_connect_error() const { return {}; }
};

}  // namespace aemc::mqtt
