// Paho MQTT C++ implementation of Transport. Paho callbacks only copy, count and hand over;
// subscribe and publish calls made from them are Paho's non-blocking async requests.
#include "aemc/mqtt/paho_transport.h"

#include <MQTTAsync.h>
#include <mqtt/async_client.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <mutex>
#include <random>
#include <shared_mutex>
#include <stdexcept>
#include <thread>
#include <utility>
#include <vector>

#include "broker_socket.h"
#include "tls_probe.h"

namespace aemc::mqtt {

const char* to_string(PublishResult r) noexcept {
  switch (r) {
    case PublishResult::kOk:
      return "ok";
    case PublishResult::kNotConnected:
      return "not_connected";
    case PublishResult::kBackpressure:
      return "backpressure";
    case PublishResult::kError:
      return "error";
  }
  return "unknown";
}

namespace {

std::string Scheme(const std::string& uri) {
  const auto p = uri.find("://");
  return p == std::string::npos ? std::string() : uri.substr(0, p);
}

}  // namespace

bool IsValidBrokerUri(const std::string& uri) {
  static const char* const kSchemes[] = {"tcp", "mqtt", "ssl", "mqtts", "ws", "wss"};
  const std::string s = Scheme(uri);
  const bool known =
      std::any_of(std::begin(kSchemes), std::end(kSchemes), [&](const char* k) { return s == k; });
  if (!known) return false;
  const std::string rest = uri.substr(s.size() + 3);
  if (rest.empty() || rest.front() == ':' || rest.front() == '/') return false;
  return std::none_of(rest.begin(), rest.end(),
                      [](char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; });
}

bool IsTlsUri(const std::string& uri) {
  const std::string s = Scheme(uri);
  return s == "ssl" || s == "mqtts" || s == "wss";
}

void ClientOptions::Validate() const {
  auto fail = [](const std::string& s) { throw std::invalid_argument(s); };
  if (!IsValidBrokerUri(uri)) {
    fail(
        "uri: must be tcp://, mqtt://, ssl://, mqtts://, ws:// or wss:// followed by a host "
        "(got \"" +
        uri + "\")");
  }
  if (client_id.empty() || client_id.size() > 256) {
    fail("client_id: must be 1 to 256 characters (got \"" + client_id + "\")");
  }
  if (!password.empty() && username.empty()) fail("password: given without a username");
  if (IsTlsUri(uri) && !tls) fail("tls: required for the TLS uri \"" + uri + "\"");
  if (!IsTlsUri(uri) && tls) fail("tls: given for the non-TLS uri \"" + uri + "\"");
  if (tls && !tls->key_file.empty() && tls->cert_file.empty()) {
    fail("tls.key_file: given without tls.cert_file");
  }
  if (keepalive_s < 1 || keepalive_s > 65535) {
    fail("keepalive_s: allowed 1..65535 (got " + std::to_string(keepalive_s) + ")");
  }
  if (connect_timeout_s < 1 || connect_timeout_s > 3600) {
    fail("connect_timeout_s: allowed 1..3600 (got " + std::to_string(connect_timeout_s) + ")");
  }
  if (!(reconnect_min_s >= kMinReconnectS && reconnect_min_s <= 3600)) {
    fail(
        fmt::format("reconnect_min_s: allowed {}..3600 (got {})", kMinReconnectS, reconnect_min_s));
  }
  if (!(reconnect_max_s >= reconnect_min_s && reconnect_max_s <= 3600)) {
    fail(fmt::format("reconnect_max_s: allowed reconnect_min_s ({})..3600 (got {})",
                     reconnect_min_s, reconnect_max_s));
  }
  if (will && (will->topic.empty() || will->qos < 0 || will->qos > 2)) {
    fail("will: needs a topic and a QoS of 0..2");
  }
  if (max_inflight < 1 || max_inflight > 65535) {
    fail("max_inflight: allowed 1..65535 (got " + std::to_string(max_inflight) + ")");
  }
}

namespace {

::mqtt::message_ptr ToPaho(const Message& m) {
  auto msg = ::mqtt::make_message(m.topic, m.payload, m.qos, m.retained);
  if (m.message_expiry_s > 0) {
    ::mqtt::properties props;
    // Paho stores four-byte integer properties through int32_t; the wire value is unsigned.
    props.add(::mqtt::property(::mqtt::property::MESSAGE_EXPIRY_INTERVAL,
                               static_cast<std::int32_t>(m.message_expiry_s)));
    msg->set_properties(std::move(props));
  }
  return msg;
}

// Paho's bound on publishes queued in the client (sent or not: MQTTAsync_send counts its
// command queue whether connected or not) must stay above ours, or it refuses publishes while
// connected with MQTTASYNC_MAX_BUFFERED_MESSAGES. The margin is for the status messages that
// do not take a slot (online status, final message).
constexpr std::size_t kPahoBufferMargin = 64;

::mqtt::create_options CreateOptions(const ClientOptions& o) {
  ::mqtt::create_options c(MQTTVERSION_5);
  c.set_max_buffered_messages(static_cast<int>(o.max_inflight + kPahoBufferMargin));
  // A stale command is worse than none: nothing is queued while disconnected.
  c.set_send_while_disconnected(false);
  return c;
}

// Refused publishes and failed deliveries, logged at most once per second per reason with a
// count of the ones in between. Off the hot path: only failures take its lock.
class RefusalLog {
 public:
  explicit RefusalLog(std::string client_id) : client_id_(std::move(client_id)) {}

  /// `code`: Paho's return code (< 0), or one of ours (kOwn*).
  void Report(int code, const char* what, const std::string& topic) {
    const auto now = std::chrono::steady_clock::now();
    std::lock_guard<std::mutex> lock(mu_);
    Slot* slot = nullptr;
    for (Slot& s : slots_) {
      if (s.code == code) slot = &s;
    }
    if (slot == nullptr) {
      slots_.push_back(Slot{code, now, 0});
      slot = &slots_.back();
    }
    if (now < slot->next) {
      ++slot->suppressed;
      return;
    }
    spdlog::warn("{}: {} on {} (code {}: {}){}", client_id_, what, topic, code, Meaning(code),
                 slot->suppressed > 0
                     ? fmt::format("; {} more like it in the last second", slot->suppressed)
                     : std::string());
    slot->suppressed = 0;
    slot->next = now + std::chrono::seconds(1);
  }

  static constexpr int kOwnBackpressure = 1;

 private:
  struct Slot {
    int code;
    std::chrono::steady_clock::time_point next;
    std::uint64_t suppressed;
  };
  static const char* Meaning(int code) {
    if (code == kOwnBackpressure) return "max_inflight publishes not yet completed";
    const char* s = MQTTAsync_strerror(code);
    return s != nullptr ? s : "unknown";
  }

  const std::string client_id_;
  std::mutex mu_;
  std::vector<Slot> slots_;
};

// In-flight publishes are counted per connection generation in one atomic word
// (generation << 32 | count): a connect starts a new generation at zero, so completions that
// the library never reports for a dead connection cannot leak slots.
constexpr std::uint64_t kCountMask = 0xffffffffULL;

// What an operator needs from a failed connect: who refused and why, with the config fields to
// look at. MQTT 5 refusals (CONNACK reason >= 0x80) arrive as the token's return code or its
// reason code depending on the path. Paho reports a TLS failure only as "TCP/TLS connect
// failure": a handshake of our own (ProbeTls) finds OpenSSL's reason, and the hint names the
// config field it points at.
std::string DescribeConnectFailure(const ::mqtt::exception& e, const ClientOptions& o) {
  int reason = 0;
  for (const int c : {e.get_return_code(), e.get_reason_code()}) {
    if (c >= 0x80 && c <= 0xFF) reason = c;
  }
  std::string s;
  if (reason != 0) {
    const char* text = ::MQTTReasonCode_toString(static_cast<MQTTReasonCodes>(reason));
    s = "the broker refused the connection: reason code " + std::to_string(reason) + " (" +
        (text != nullptr ? text : "unknown") + ")";
    switch (reason) {
      case 0x86:  // bad user name or password
      case 0x87:  // not authorized
      case 0x8C:  // bad authentication method
        s += o.username.empty() ? ": it requires credentials and none were given (broker.username, "
                                  "broker.password_file)"
                                : ": it does not accept the credentials of user \"" + o.username +
                                      "\" (check broker.username and broker.password_file)";
        break;
      case 0x85:
        s += ": client id \"" + o.client_id + "\" not accepted";
        break;
      case 0x8A:
        s += ": this client is banned by the broker";
        break;
      default:
        break;
    }
    return s;
  }
  s = e.what();
  if (!o.tls) return s;
  detail::TlsProbeOptions p;
  std::string why;
  detail::BrokerEndpoint endpoint;
  if (detail::ParseBrokerEndpoint(o.uri, &endpoint)) {
    p.host = endpoint.host;
    p.port = endpoint.port;
    p.ca_file = o.tls->ca_file;
    p.verify = o.tls->verify;
    why = detail::ProbeTls(p);
  }
  if (why.find("mismatch") != std::string::npos) {
    return s + ": TLS " + why + " (the broker certificate does not name \"" + p.host +
           "\": check broker.uri's host against it)";
  }
  if (why.find("certificate verify failed") != std::string::npos) {
    return s + ": TLS " + why + " (check broker.tls.ca_file" +
           (o.tls->ca_file.empty() ? std::string(": none given, the system trust store was used")
                                   : ": \"" + o.tls->ca_file + "\"") +
           ")";
  }
  if (!why.empty()) return s + ": TLS connection: " + why;
  return s +
         " (TLS connection: check broker.uri's host against the broker certificate, and "
         "broker.tls.ca_file)";
}

class PahoTransport final : public Transport {
 public:
  explicit PahoTransport(const ClientOptions& options)
      : options_((options.Validate(), options)),
        publish_listener_(this),
        subscribe_listener_(this),
        client_(MakeClient()),
        refusals_(options_.client_id) {
    const bool endpoint = detail::ParseBrokerEndpoint(options_.uri, &endpoint_);
    nodelay_ = options_.tcp_nodelay && endpoint;
    probe_ = endpoint && endpoint_.has_address;
    BuildConnectOptions();
  }

  ~PahoTransport() override {
    Stop(std::nullopt, std::chrono::milliseconds(1000));
    detail::ReleaseConnection(this);
  }

  void SetMessageHandler(MessageHandler handler) override { on_message_ = std::move(handler); }
  void SetConnectionHandler(ConnectionHandler handler) override {
    on_connection_ = std::move(handler);
  }
  void SetSubscribedHandler(SubscribedHandler handler) override {
    on_subscribed_ = std::move(handler);
  }

  void Subscribe(const std::string& filter, int qos) override {
    bool now = false;
    std::uint64_t gen = 0;
    {
      std::lock_guard<std::mutex> lock(mu_);
      subscriptions_.emplace_back(filter, qos);
      now = connected_.load();
      if (now) {
        ++sub_pending_;
        subscribed_ = false;
        gen = sub_gen_;
      }
    }
    if (now) SubscribeOne(filter, qos, gen);
  }

  bool Unsubscribe(const std::string& filter) override {
    bool now = false;
    {
      std::lock_guard<std::mutex> lock(mu_);
      const auto it = std::find_if(subscriptions_.begin(), subscriptions_.end(),
                                   [&](const auto& s) { return s.first == filter; });
      if (it == subscriptions_.end()) return true;
      subscriptions_.erase(it);
      now = connected_.load();
    }
    if (!now) return true;  // the next connect does not make it
    try {
      std::shared_lock<std::shared_mutex> lock(client_mu_);
      if (client_) client_->unsubscribe(filter);
    } catch (const ::mqtt::exception& e) {
      // The broker may keep delivering until the next reconnect; the caller drops those.
      spdlog::warn("{}: unsubscribe from {} failed: {}", options_.client_id, filter, e.what());
    }
    return true;
  }

  void SetOnlineMessage(const Message& message) override {
    std::lock_guard<std::mutex> lock(mu_);
    online_ = message;
  }

  void Start() override {
    std::lock_guard<std::mutex> lock(mu_);
    if (started_ || stopping_) return;
    started_ = true;
    need_connect_ = true;
    reconnect_at_ = std::chrono::steady_clock::now();
    connector_ = std::thread([this] { ConnectLoop(); });
  }

  bool WaitConnected(std::chrono::milliseconds timeout) override {
    std::unique_lock<std::mutex> lock(mu_);
    return cv_.wait_for(lock, timeout, [this] { return connected_.load() || stopping_.load(); }) &&
           connected_.load();
  }

  bool connected() const override { return connected_.load(); }
  bool subscribed() const override { return connected_.load() && subscribed_.load(); }

  PublishResult Publish(const Message& message) override {
    if (stopping_.load() || !connected_.load()) {
      ++c_not_connected_;
      return PublishResult::kNotConnected;
    }
    std::uint32_t gen = 0;
    if (!AcquireSlot(&gen)) {
      ++c_backpressure_;
      refusals_.Report(RefusalLog::kOwnBackpressure, "publish refused", message.topic);
      return PublishResult::kBackpressure;
    }
    try {
      std::shared_lock<std::shared_mutex> lock(client_mu_);
      if (!client_) throw ::mqtt::exception(MQTTASYNC_DISCONNECTED);  // being renewed
      client_->publish(ToPaho(message), reinterpret_cast<void*>(static_cast<std::uintptr_t>(gen)),
                       publish_listener_);
    } catch (const ::mqtt::exception& e) {
      ReleaseSlot(gen);
      const int rc = e.get_return_code();
      if (rc == MQTTASYNC_DISCONNECTED) {
        // The connection went down under us: the loss is logged once, not each publish.
        ++c_not_connected_;
        return PublishResult::kNotConnected;
      }
      refusals_.Report(rc, "publish refused by Paho", message.topic);
      if (rc == MQTTASYNC_MAX_BUFFERED_MESSAGES || rc == MQTTASYNC_MAX_MESSAGES_INFLIGHT) {
        ++c_backpressure_;
        return PublishResult::kBackpressure;
      }
      ++c_error_;
      return PublishResult::kError;
    }
    ++c_published_;
    return PublishResult::kOk;
  }

  void Stop(const std::optional<Message>& final_message,
            std::chrono::milliseconds timeout) override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (stopping_.exchange(true)) return;
    }
    cv_.notify_all();
    if (connector_.joinable()) connector_.join();
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    auto left = [&] {
      return std::max(std::chrono::milliseconds(1),
                      std::chrono::duration_cast<std::chrono::milliseconds>(
                          deadline - std::chrono::steady_clock::now()));
    };
    try {
      if (connected_.load() && final_message) {
        client_->publish(ToPaho(*final_message))->wait_for(left());
      }
      while ((inflight_.load() & kCountMask) != 0 && std::chrono::steady_clock::now() < deadline) {
        std::this_thread::sleep_for(std::chrono::milliseconds(2));
      }
      if (client_->is_connected()) client_->disconnect()->wait_for(left());
    } catch (const ::mqtt::exception&) {
      // Shutting down anyway: the broker fires the will if the disconnect did not get through.
    }
    connected_ = false;
    detail::ReleaseConnection(this);
    try {
      client_->disable_callbacks();
    } catch (const ::mqtt::exception&) {
    }
  }

  std::string last_connect_error() const override {
    std::lock_guard<std::mutex> lock(error_mu_);
    return last_error_;
  }

  TransportCounters counters() const override {
    TransportCounters c;
    c.published = c_published_.load();
    c.publish_not_connected = c_not_connected_.load();
    c.publish_backpressure = c_backpressure_.load();
    c.publish_error = c_error_.load();
    c.delivery_failures = c_delivery_failures_.load();
    c.received = c_received_.load();
    c.connects = c_connects_.load();
    c.connection_losses = c_losses_.load();
    c.connect_failures = c_connect_failures_.load();
    c.subscribe_failures = c_subscribe_failures_.load();
    c.nodelay_failures = c_nodelay_failures_.load();
    return c;
  }

 private:
  class PublishListener final : public ::mqtt::iaction_listener {
   public:
    explicit PublishListener(PahoTransport* t) : t_(t) {}
    void on_success(const ::mqtt::token& tok) override { t_->ReleaseSlot(Gen(tok)); }
    void on_failure(const ::mqtt::token& tok) override {
      ++t_->c_delivery_failures_;
      t_->ReleaseSlot(Gen(tok));
      t_->refusals_.Report(tok.get_return_code(), "delivery failed", "a publish");
    }

   private:
    static std::uint32_t Gen(const ::mqtt::token& tok) {
      return static_cast<std::uint32_t>(reinterpret_cast<std::uintptr_t>(tok.get_user_context()));
    }
    PahoTransport* t_;
  };

  class SubscribeListener final : public ::mqtt::iaction_listener {
   public:
    explicit SubscribeListener(PahoTransport* t) : t_(t) {}
    void on_success(const ::mqtt::token& tok) override {
      // MQTT 5 reports a refused subscription as a SUBACK reason code >= 0x80.
      bool refused = false;
      try {
        const ::mqtt::subscribe_response rsp = tok.get_subscribe_response();
        for (auto rc : rsp.get_reason_codes()) {
          if (static_cast<int>(rc) >= 0x80) {
            ++t_->c_subscribe_failures_;
            refused = true;
          }
        }
      } catch (const std::exception&) {
        // No SUBACK details: nothing to check.
      }
      t_->SubscriptionAnswered(Gen(tok), refused);
    }
    void on_failure(const ::mqtt::token& tok) override {
      ++t_->c_subscribe_failures_;
      t_->SubscriptionAnswered(Gen(tok), true);
    }

   private:
    static std::uint64_t Gen(const ::mqtt::token& tok) {
      return static_cast<std::uint64_t>(reinterpret_cast<std::uintptr_t>(tok.get_user_context()));
    }
    PahoTransport* t_;
  };

  void BuildConnectOptions() {
    auto b = ::mqtt::connect_options_builder()
                 .mqtt_version(MQTTVERSION_5)
                 .clean_start(true)
                 .keep_alive_interval(std::chrono::seconds(options_.keepalive_s))
                 .connect_timeout(std::chrono::seconds(options_.connect_timeout_s))
                 .automatic_reconnect(false);  // ConnectLoop() reconnects
    if (!options_.username.empty()) {
      b.user_name(options_.username);
      if (!options_.password.empty()) b.password(options_.password);
    }
    if (options_.will) {
      const Message& w = *options_.will;
      b.will(::mqtt::will_options(w.topic, w.payload, w.qos, w.retained));
    }
    if (options_.tls) {
      ::mqtt::ssl_options ssl;
      // No ssl.set_error_handler(): Paho C++ 1.2.0 hands Paho C a pointer to the ssl_options
      // inside the by-value connect() argument as the callback's context, which is gone when
      // the handshake fails (AddressSanitizer: stack-use-after-scope). Without OpenSSL's text
      // the failure names both possible causes.
      if (!options_.tls->ca_file.empty()) ssl.set_trust_store(options_.tls->ca_file);
      if (!options_.tls->cert_file.empty()) ssl.set_key_store(options_.tls->cert_file);
      if (!options_.tls->key_file.empty()) ssl.set_private_key(options_.tls->key_file);
      ssl.set_enable_server_cert_auth(options_.tls->verify);
      ssl.set_verify(options_.tls->verify);
      b.ssl(std::move(ssl));
    }
    connect_options_ = b.finalize();
  }

  std::unique_ptr<::mqtt::async_client> MakeClient() {
    auto c = std::make_unique<::mqtt::async_client>(options_.uri, options_.client_id,
                                                    CreateOptions(options_));
    c->set_connected_handler([this](const std::string& cause) {
      const InCallback scope(this);
      OnConnected(cause);
    });
    c->set_connection_lost_handler([this](const std::string& cause) {
      const InCallback scope(this);
      OnLost(cause);
    });
    c->set_disconnected_handler([this](const ::mqtt::properties&, ::mqtt::ReasonCode rc) {
      const InCallback scope(this);
      OnLost("disconnected by the broker, reason code " + std::to_string(static_cast<int>(rc)));
    });
    c->set_message_callback([this](::mqtt::const_message_ptr m) {
      const InCallback scope(this);
      OnMessage(m);
    });
    return c;
  }

  // Our handlers running on Paho's threads (RenewClient() destroys a client only when none is).
  struct InCallback {
    explicit InCallback(PahoTransport* t) : t_(t) { t_->callbacks_.fetch_add(1); }
    ~InCallback() { t_->callbacks_.fetch_sub(1); }
    InCallback(const InCallback&) = delete;
    InCallback& operator=(const InCallback&) = delete;
    PahoTransport* t_;
  };

  // A fresh Paho client for the next attempt. Paho C (1.3.11) reads every socket on one
  // process-wide receive thread that polls with a 1 s timeout once it has seen any socket event,
  // and a socket opened during a poll is only looked at in the next one: a reconnect waited up
  // to 1 s for its CONNACK after the broker was back (eclipse-paho/paho.mqtt.c #1458). Destroying
  // the last client stops those threads, and the next connect starts them with a 10 ms first
  // poll. The old client goes outside the lock: its threads may be in a callback of ours.
  void RenewClient() {
    std::unique_ptr<::mqtt::async_client> old;
    {
      std::unique_lock<std::shared_mutex> lock(client_mu_);
      try {
        client_->disable_callbacks();
      } catch (const ::mqtt::exception&) {
      }
      old = std::move(client_);
    }
    // Not while a callback of the old client runs (Paho C calls them without its lock, and the
    // C++ wrapper touches the client after our handler returns): ours are counted, and the
    // caller waited reconnect_min_s since the loss or the failed attempt for the rest.
    for (int i = 0; i < 1000 && callbacks_.load() > 0; ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
    old.reset();  // first: a new client created before would keep Paho's threads running
    auto fresh = MakeClient();
    std::unique_lock<std::shared_mutex> lock(client_mu_);
    client_ = std::move(fresh);
    client_used_ = false;
  }

  // Every connect, the first and each after a loss: Paho's automatic reconnect counts whole
  // seconds and doubles to its maximum, which left a control loop seconds without commands
  // after the broker was back. An attempt is made at once at Start(), reconnect_min_s after a
  // loss, and after a failed attempt a backoff later that doubles from reconnect_min_s to
  // reconnect_max_s (jittered down by up to a fifth); a connection resets the backoff. The
  // first failure of an outage is reported at once, later ones when the cause changes or
  // every 10 s (Failed()).
  void ConnectLoop() {
    std::minstd_rand jitter(static_cast<unsigned>(std::hash<std::string>{}(options_.client_id)));
    double backoff_s = options_.reconnect_min_s;
    std::string reported;
    auto next_report = std::chrono::steady_clock::time_point::min();
    std::uint64_t failures = 0;
    for (;;) {
      {
        std::unique_lock<std::mutex> lock(mu_);
        cv_.wait(lock, [this] { return stopping_.load() || need_connect_; });
        if (stopping_.load()) return;
      }
      {
        std::unique_lock<std::mutex> lock(mu_);
        cv_.wait_until(lock, reconnect_at_, [this] { return stopping_.load(); });
        if (stopping_.load()) return;
      }
      // At least reconnect_min_s after the loss or the failed attempt, so that Paho's callbacks
      // for them are over; with the probe (broker down: no Paho attempt) only once an outage.
      if (client_used_) RenewClient();
      std::uint64_t epoch = 0;
      {
        std::lock_guard<std::mutex> lock(mu_);
        epoch = loss_epoch_;
      }
      bool ok = false;
      std::string probe_error;
      if (probe_ && !detail::ProbeBroker(endpoint_, std::chrono::milliseconds(250), &probe_error)) {
        // Down: no Paho attempt (it would make a socket event on its threads, see RenewClient).
        Failed("broker " + options_.uri + " not reachable: " + probe_error, &failures, &reported,
               &next_report);
      } else {
        ok = AttemptConnect(&failures, &reported, &next_report);
        if (stopping_.load()) return;
      }
      std::lock_guard<std::mutex> lock(mu_);
      if (ok) {
        // Unless the new connection is already gone again (its OnLost follows its OnConnected
        // on Paho's thread, and moved the epoch on).
        if (loss_epoch_ == epoch) need_connect_ = false;
        backoff_s = options_.reconnect_min_s;
        reported.clear();
        failures = 0;
        continue;
      }
      const double wait_s =
          backoff_s * (1.0 - 0.2 * std::uniform_real_distribution<double>(0.0, 1.0)(jitter));
      reconnect_at_ = std::chrono::steady_clock::now() + Duration(wait_s);
      backoff_s = std::min(2 * backoff_s, options_.reconnect_max_s);
    }
  }

  // One Paho connect on the current client; true when connected (OnConnected() has then
  // subscribed and published the status). Returns early (false) on Stop().
  bool AttemptConnect(std::uint64_t* failures, std::string* reported,
                      std::chrono::steady_clock::time_point* next_report) {
    try {
      client_used_ = true;
      ::mqtt::token_ptr tok;
      {
        std::shared_lock<std::shared_mutex> lock(client_mu_);
        tok = client_->connect(connect_options_);
      }
      // Bounded by the connect timeout; polled so Stop() does not wait for it.
      while (!tok->wait_for(std::chrono::milliseconds(50))) {
        if (stopping_.load()) return false;
      }
      return true;
    } catch (const ::mqtt::exception& e) {
      // DescribeConnectFailure may probe the broker: not under error_mu_.
      Failed(DescribeConnectFailure(e, options_), failures, reported, next_report);
      return false;
    }
  }

  // A failed attempt: counted, kept for last_connect_error(), and told to the connection
  // handler (the first of an outage, then only when the cause changes or every 10 s).
  void Failed(const std::string& why, std::uint64_t* failures, std::string* reported,
              std::chrono::steady_clock::time_point* next_report) {
    ++c_connect_failures_;
    ++*failures;
    {
      std::lock_guard<std::mutex> lock(error_mu_);
      last_error_ = why;
    }
    const auto now = std::chrono::steady_clock::now();
    if (!on_connection_ || stopping_.load() || (why == *reported && now < *next_report)) return;
    on_connection_(false,
                   *failures > 1 ? why + fmt::format(" ({} attempts so far)", *failures) : why);
    *reported = why;
    *next_report = now + std::chrono::seconds(10);
  }

  static std::chrono::steady_clock::duration Duration(double s) {
    return std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(s));
  }

  // Paho's thread (OnLost): the connector thread connects again reconnect_min_s later.
  void ScheduleReconnect() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (stopping_.load()) return;
      reconnect_at_ = std::chrono::steady_clock::now() + Duration(options_.reconnect_min_s);
      need_connect_ = true;
      ++loss_epoch_;
    }
    cv_.notify_all();
  }

  // `gen`: the connection the subscription belongs to (sub_gen_ when it was counted).
  void SubscribeOne(const std::string& filter, int qos, std::uint64_t gen) {
    bool failed = false;
    try {
      std::shared_lock<std::shared_mutex> lock(client_mu_);
      // None while it is renewed: not connected then, and OnConnected() subscribes.
      if (client_) {
        client_->subscribe(filter, qos, reinterpret_cast<void*>(static_cast<std::uintptr_t>(gen)),
                           subscribe_listener_);
      }
    } catch (const ::mqtt::exception&) {
      ++c_subscribe_failures_;
      failed = true;
    }
    if (failed) SubscriptionAnswered(gen, true);
  }

  // A SUBACK (or a failed SUBSCRIBE) of connection `gen`. When it was the last one of that
  // connection: subscribed() turns true unless one was refused, the online status goes out and
  // the subscribed handler runs. Answers for an older connection are ignored.
  void SubscriptionAnswered(std::uint64_t gen, bool refused) {
    std::optional<Message> online;
    bool any_refused = false;
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (gen != sub_gen_ || sub_pending_ == 0 || stopping_.load()) return;
      if (refused) sub_refused_ = true;
      if (--sub_pending_ > 0) return;
      any_refused = sub_refused_;
      subscribed_ = !any_refused && connected_.load();
      online = online_;
    }
    if (any_refused) {
      spdlog::warn("{}: the broker refused a subscription (see its log and ACL)",
                   options_.client_id);
    }
    if (online) Publish(*online);
    if (on_subscribed_) on_subscribed_();
  }

  void OnConnected(const std::string& cause) {
    if (stopping_.load()) return;
    // A new connection: whatever was in flight on the old one is gone.
    const std::uint64_t gen = (inflight_.load() >> 32) + 1;
    inflight_.store((gen & kCountMask) << 32);
    std::vector<std::pair<std::string, int>> subs;
    std::uint64_t sub_gen = 0;
    {
      std::lock_guard<std::mutex> lock(mu_);
      connected_ = true;
      subs = subscriptions_;
      // The SUBACKs of this connection are counted afresh; the last one publishes the status.
      sub_gen = ++sub_gen_;
      sub_pending_ = subs.size() + 1;  // + 1: this call's own, answered below
      sub_refused_ = false;
      subscribed_ = false;
    }
    ++c_connects_;
    if (nodelay_ && detail::SetNoDelayOnNewConnection(this, endpoint_) == 0) {
      ++c_nodelay_failures_;
      spdlog::warn("{}: could not set TCP_NODELAY on the connection to {}", options_.client_id,
                   options_.uri);
    }
    for (const auto& s : subs) SubscribeOne(s.first, s.second, sub_gen);
    cv_.notify_all();
    if (on_connection_) on_connection_(true, cause);
    // This call's own count, answered last: a connection with no subscription is subscribed
    // at once, and the subscribed handler never runs before the connection handler.
    SubscriptionAnswered(sub_gen, false);
  }

  void OnLost(const std::string& cause) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (!connected_.exchange(false)) return;  // connection-lost and disconnected both fire
      subscribed_ = false;
      ++sub_gen_;  // late SUBACKs of the lost connection are ignored
      sub_pending_ = 0;
    }
    detail::ReleaseConnection(this);
    ++c_losses_;
    ScheduleReconnect();
    if (on_connection_ && !stopping_.load()) on_connection_(false, cause);
  }

  void OnMessage(const ::mqtt::const_message_ptr& m) {
    if (!m || stopping_.load()) return;
    Message out;
    out.topic = m->get_topic();
    out.payload = m->get_payload_str();
    out.qos = m->get_qos();
    out.retained = m->is_retained();
    const auto& props = m->get_properties();
    if (props.contains(::mqtt::property::MESSAGE_EXPIRY_INTERVAL)) {
      out.message_expiry_s = static_cast<std::uint32_t>(
          ::mqtt::get<std::int32_t>(props, ::mqtt::property::MESSAGE_EXPIRY_INTERVAL));
    }
    ++c_received_;
    if (on_message_) on_message_(std::move(out));
  }

  bool AcquireSlot(std::uint32_t* gen) {
    std::uint64_t v = inflight_.load();
    do {
      if ((v & kCountMask) >= options_.max_inflight) return false;
    } while (!inflight_.compare_exchange_weak(v, v + 1));
    *gen = static_cast<std::uint32_t>(v >> 32);
    return true;
  }

  void ReleaseSlot(std::uint32_t gen) {
    std::uint64_t v = inflight_.load();
    do {
      if (static_cast<std::uint32_t>(v >> 32) != gen || (v & kCountMask) == 0) return;
    } while (!inflight_.compare_exchange_weak(v, v - 1));
  }

  const ClientOptions options_;
  mutable std::mutex error_mu_;  // last_error_
  std::string last_error_;
  // The listeners outlive the client: pending tokens refer to them.
  PublishListener publish_listener_;
  SubscribeListener subscribe_listener_;
  // Replaced (by the connector thread only) before a connect attempt that follows a loss or a
  // failed attempt, see ConnectLoop(); every other use holds client_mu_ shared.
  mutable std::shared_mutex client_mu_;
  std::unique_ptr<::mqtt::async_client> client_;
  bool client_used_ = false;       // connector thread: client_ has made a connect attempt
  std::atomic<int> callbacks_{0};  // InCallback scopes open
  bool probe_ = false;             // the broker's address is numeric: ConnectLoop() probes its port
  RefusalLog refusals_;
  bool nodelay_ = false;
  detail::BrokerEndpoint endpoint_;
  ::mqtt::connect_options connect_options_;
  MessageHandler on_message_;
  ConnectionHandler on_connection_;
  SubscribedHandler on_subscribed_;

  std::mutex mu_;  // subscriptions_, online_, started_ and the condition below
  std::condition_variable cv_;
  std::vector<std::pair<std::string, int>> subscriptions_;
  std::optional<Message> online_;
  // SUBACKs: the connection they are counted for, how many are outstanding, whether one was
  // refused.
  std::uint64_t sub_gen_ = 0;
  std::size_t sub_pending_ = 0;
  bool sub_refused_ = false;
  std::atomic<bool> subscribed_{false};
  bool started_ = false;
  bool need_connect_ = false;                           // the connector thread has to (re)connect
  std::uint64_t loss_epoch_ = 0;                        // connection losses seen
  std::chrono::steady_clock::time_point reconnect_at_;  // not before
  std::atomic<bool> connected_{false};
  std::atomic<bool> stopping_{false};
  std::thread connector_;
  std::atomic<std::uint64_t> inflight_{0};

  std::atomic<std::uint64_t> c_published_{0}, c_not_connected_{0}, c_backpressure_{0}, c_error_{0},
      c_delivery_failures_{0}, c_received_{0}, c_connects_{0}, c_losses_{0}, c_connect_failures_{0},
      c_subscribe_failures_{0}, c_nodelay_failures_{0};
};

}  // namespace

std::unique_ptr<Transport> MakePahoTransport(const ClientOptions& options) {
  try {
    return std::make_unique<PahoTransport>(options);
  } catch (const ::mqtt::exception& e) {
    throw std::invalid_argument(std::string("broker client: ") + e.what());
  }
}

}  // namespace aemc::mqtt
