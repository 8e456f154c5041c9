// The lean MQTT 5 client of aemc-load (QoS 0 only, see load_mqtt.h).
#include "load_mqtt.h"

#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <mutex>
#include <stdexcept>
#include <thread>
#include <utility>
#include <vector>

namespace aemc::load {

namespace {

using Clock = std::chrono::steady_clock;

// MQTT control packet types (high nibble of the first byte).
constexpr std::uint8_t kConnect = 0x10, kConnack = 0x20, kPublish = 0x30, kPuback = 0x40,
                       kSubscribe = 0x82, kSuback = 0x90, kPingreq = 0xc0, kPingresp = 0xd0,
                       kDisconnect = 0xe0;
constexpr std::size_t kMaxPacket = 1u << 20;  // larger inbound packets end the connection
constexpr std::size_t kFiltersPerSubscribe = 64;

void PutVarint(std::string* out, std::size_t v) {
  do {
    std::uint8_t b = static_cast<std::uint8_t>(v & 0x7f);
    v >>= 7;
    if (v > 0) b = static_cast<std::uint8_t>(b | 0x80);
    out->push_back(static_cast<char>(b));
  } while (v > 0);
}

void PutU16(std::string* out, std::size_t v) {
  out->push_back(static_cast<char>((v >> 8) & 0xff));
  out->push_back(static_cast<char>(v & 0xff));
}

void PutString(std::string* out, const std::string& s) {
  PutU16(out, s.size());
  out->append(s);
}

// Fixed header + body.
std::string Packet(std::uint8_t first, const std::string& body) {
  std::string p;
  p.reserve(body.size() + 5);
  p.push_back(static_cast<char>(first));
  PutVarint(&p, body.size());
  p.append(body);
  return p;
}

// Reads a variable byte integer at data[*pos]; false if incomplete or malformed.
bool GetVarint(const std::uint8_t* data, std::size_t size, std::size_t* pos, std::size_t* v) {
  std::size_t value = 0;
  for (int i = 0; i < 4; ++i) {
    if (*pos >= size) return false;
    const std::uint8_t b = data[(*pos)++];
    value |= static_cast<std::size_t>(b & 0x7f) << (7 * i);
    if ((b & 0x80) == 0) {
      *v = value;
      return true;
    }
  }
  return false;
}

struct HostPort {
  std::string host;
  std::string port;
};

HostPort ParseUri(const std::string& uri) {
  std::string rest;
  for (const char* scheme : {"tcp://", "mqtt://"}) {
    if (uri.rfind(scheme, 0) == 0) rest = uri.substr(std::strlen(scheme));
  }
  if (rest.empty()) {
    throw std::invalid_argument("lean MQTT client: only tcp:// and mqtt:// uris (got \"" + uri +
                                "\")");
  }
  const auto colon = rest.rfind(':');
  HostPort hp;
  if (colon == std::string::npos) {
    hp.host = rest;
    hp.port = "1883";
  } else {
    hp.host = rest.substr(0, colon);
    hp.port = rest.substr(colon + 1);
  }
  if (hp.host.empty() || hp.port.empty()) {
    throw std::invalid_argument("lean MQTT client: no host or port in \"" + uri + "\"");
  }
  return hp;
}

class RawTransport final : public mqtt::Transport {
 public:
  explicit RawTransport(RawClientOptions options)
      : options_(std::move(options)), hp_(ParseUri(options_.uri)) {
    if (options_.client_id.empty() || options_.client_id.size() > 256) {
      throw std::invalid_argument("lean MQTT client: client id must be 1..256 characters");
    }
  }
  ~RawTransport() override { Stop(std::nullopt, std::chrono::milliseconds(500)); }

  void SetMessageHandler(MessageHandler handler) override { on_message_ = std::move(handler); }
  void SetConnectionHandler(ConnectionHandler handler) override {
    on_connection_ = std::move(handler);
  }
  void Subscribe(const std::string& filter, int /*qos*/) override { filters_.push_back(filter); }
  void SetOnlineMessage(const mqtt::Message& message) override { online_ = message; }

  void Start() override {
    if (started_.exchange(true)) return;
    reader_ = std::thread([this] { Run(); });
  }

  bool WaitConnected(std::chrono::milliseconds timeout) override {
    std::unique_lock<std::mutex> lock(mu_);
    cv_.wait_for(lock, timeout, [this] { return connected_.load() || finished_; });
    return connected_.load();
  }

  bool connected() const override { return connected_.load(); }

  mqtt::PublishResult Publish(const mqtt::Message& m) override {
    if (!connected_.load()) {
      ++c_not_connected_;
      return mqtt::PublishResult::kNotConnected;
    }
    if (m.qos != 0 || m.topic.empty() || m.topic.size() > 65535) {
      ++c_error_;
      return mqtt::PublishResult::kError;
    }
    std::string body;
    body.reserve(m.topic.size() + m.payload.size() + 10);
    PutString(&body, m.topic);
    if (m.message_expiry_s > 0) {
      PutVarint(&body, 5);
      body.push_back(0x02);  // message expiry interval, four-byte integer
      for (int shift = 24; shift >= 0; shift -= 8) {
        body.push_back(static_cast<char>((m.message_expiry_s >> shift) & 0xff));
      }
    } else {
      PutVarint(&body, 0);
    }
    body.append(m.payload);
    const std::uint8_t first = static_cast<std::uint8_t>(kPublish | (m.retained ? 1 : 0));
    if (!Write(Packet(first, body))) {
      ++c_not_connected_;
      return mqtt::PublishResult::kNotConnected;
    }
    ++c_published_;
    return mqtt::PublishResult::kOk;
  }

  void Stop(const std::optional<mqtt::Message>& final_message,
            std::chrono::milliseconds /*timeout*/) override {
    if (stopping_.exchange(true)) return;
    if (connected_.load()) {
      if (final_message) Publish(*final_message);
      Write(Packet(kDisconnect, std::string()));
    }
    connected_ = false;
    {
      std::lock_guard<std::mutex> lock(wmu_);
      if (fd_ >= 0) ::shutdown(fd_, SHUT_RDWR);
    }
    if (reader_.joinable()) reader_.join();
    std::lock_guard<std::mutex> lock(wmu_);
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
  }

  mqtt::TransportCounters counters() const override {
    mqtt::TransportCounters c;
    c.published = c_published_.load();
    c.publish_not_connected = c_not_connected_.load();
    c.publish_error = c_error_.load();
    c.received = c_received_.load();
    c.connects = c_connects_.load();
    c.connection_losses = c_losses_.load();
    c.connect_failures = c_connect_failures_.load();
    c.subscribe_failures = c_subscribe_failures_.load();
    return c;
  }

 private:
  bool Write(const std::string& bytes) {
    std::lock_guard<std::mutex> lock(wmu_);
    if (fd_ < 0) return false;
    std::size_t done = 0;
    // Bounded: each successful send() makes progress; errors end the loop.
    while (done < bytes.size()) {
      const ssize_t n = ::send(fd_, bytes.data() + done, bytes.size() - done, MSG_NOSIGNAL);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) return false;
      done += static_cast<std::size_t>(n);
    }
    last_write_ = Clock::now();
    return true;
  }

  void Finish(const std::string& cause, bool was_connected) {
    connected_ = false;
    {
      std::lock_guard<std::mutex> lock(mu_);
      finished_ = true;
    }
    cv_.notify_all();
    if (was_connected) ++c_losses_;
    if (!stopping_.load() && on_connection_) on_connection_(false, cause);
  }

  int Connect() {
    addrinfo hints{};
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    addrinfo* res = nullptr;
    if (::getaddrinfo(hp_.host.c_str(), hp_.port.c_str(), &hints, &res) != 0) return -1;
    int fd = -1;
    for (addrinfo* a = res; a != nullptr && fd < 0; a = a->ai_next) {
      fd = ::socket(a->ai_family, a->ai_socktype | SOCK_CLOEXEC, a->ai_protocol);
      if (fd < 0) continue;
      if (::connect(fd, a->ai_addr, a->ai_addrlen) != 0) {
        ::close(fd);
        fd = -1;
      }
    }
    ::freeaddrinfo(res);
    if (fd >= 0 && options_.tcp_nodelay) {
      const int one = 1;
      ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof(one));
    }
    return fd;
  }

  void Run() {
    const int fd = Connect();
    if (fd < 0) {
      ++c_connect_failures_;
      Finish("cannot connect to " + options_.uri, false);
      return;
    }
    {
      std::lock_guard<std::mutex> lock(wmu_);
      fd_ = fd;
    }
    std::string body;
    body.append("\x00\x04MQTT", 6);
    body.push_back(5);     // protocol level: MQTT 5
    body.push_back(0x02);  // clean start
    PutU16(&body, static_cast<std::size_t>(options_.keepalive_s));
    PutVarint(&body, 0);  // no properties
    PutString(&body, options_.client_id);
    if (!Write(Packet(kConnect, body))) {
      ++c_connect_failures_;
      Finish("cannot send CONNECT", false);
      return;
    }
    const auto handshake_deadline =
        Clock::now() + std::chrono::milliseconds(options_.connect_timeout_ms);
    std::vector<std::uint8_t> buf;
    buf.reserve(1 << 16);
    std::size_t pending_subacks = 0;
    bool handshake = true;
    std::uint8_t chunk[1 << 16];
    // Ends on stop, EOF, error or a protocol violation; each pass waits at most 200 ms.
    while (!stopping_.load()) {
      if (handshake && Clock::now() > handshake_deadline) {
        ++c_connect_failures_;
        Finish("no CONNACK/SUBACK within the connect timeout", false);
        return;
      }
      pollfd p{fd, POLLIN, 0};
      const int r = ::poll(&p, 1, 200);
      if (r < 0 && errno == EINTR) continue;
      if (r < 0) break;
      if (r == 0) {
        if (!handshake &&
            Clock::now() - last_write_.load() > std::chrono::seconds(options_.keepalive_s) / 3) {
          Write(Packet(kPingreq, std::string()));
        }
        continue;
      }
      const ssize_t n = ::recv(fd, chunk, sizeof(chunk), 0);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) break;
      buf.insert(buf.end(), chunk, chunk + n);
      // Complete packets in the buffer.
      std::size_t pos = 0;
      for (;;) {
        std::size_t hdr = pos + 1, len = 0;
        if (pos >= buf.size() || !GetVarint(buf.data(), buf.size(), &hdr, &len)) break;
        if (len > kMaxPacket) {
          Finish("oversized packet", connected_.load());
          return;
        }
        if (buf.size() - hdr < len) break;
        const std::uint8_t type = buf[pos];
        const std::uint8_t* b = buf.data() + hdr;
        if ((type & 0xf0) == kPublish) {
          if (!OnPublish(type, b, len)) {
            Finish("malformed PUBLISH", connected_.load());
            return;
          }
        } else if (type == kConnack) {
          if (len < 2 || b[1] != 0) {
            ++c_connect_failures_;
            Finish("connection refused, reason " + std::to_string(len >= 2 ? b[1] : 0), false);
            return;
          }
          pending_subacks = SendSubscribes();
          if (pending_subacks == 0) handshake = !Connected();
        } else if (type == kSuback) {
          // packet id (2), properties (varint + bytes), one reason code per filter
          std::size_t q = 2, plen = 0;
          if (len < 3 || !GetVarint(b, len, &q, &plen) || q + plen > len) {
            Finish("malformed SUBACK", false);
            return;
          }
          for (std::size_t i = q + plen; i < len; ++i) {
            if (b[i] >= 0x80) ++c_subscribe_failures_;
          }
          if (pending_subacks > 0 && --pending_subacks == 0) handshake = !Connected();
        } else if (type == kDisconnect) {
          Finish("DISCONNECT from the broker", connected_.load());
          return;
        }
        // PINGRESP, PUBACK etc.: nothing to do.
        pos = hdr + len;
      }
      buf.erase(buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(pos));
    }
    Finish(stopping_.load() ? "stopped" : "connection closed", connected_.load());
  }

  // Returns the number of SUBSCRIBE packets sent (each answered by one SUBACK).
  std::size_t SendSubscribes() {
    std::size_t packets = 0;
    for (std::size_t i = 0; i < filters_.size(); i += kFiltersPerSubscribe) {
      std::string body;
      PutU16(&body, ++packet_id_);
      PutVarint(&body, 0);
      for (std::size_t j = i; j < std::min(filters_.size(), i + kFiltersPerSubscribe); ++j) {
        PutString(&body, filters_[j]);
        body.push_back(0x00);  // maximum QoS 0
      }
      if (Write(Packet(kSubscribe, body))) ++packets;
    }
    return packets;
  }

  // Marks the connection up; returns true.
  bool Connected() {
    ++c_connects_;
    {
      std::lock_guard<std::mutex> lock(mu_);
      connected_ = true;
    }
    cv_.notify_all();
    if (online_) Publish(*online_);
    if (on_connection_) on_connection_(true, "connected");
    return true;
  }

  bool OnPublish(std::uint8_t type, const std::uint8_t* b, std::size_t len) {
    const int qos = (type >> 1) & 0x03;
    if (len < 2) return false;
    const std::size_t tlen = (static_cast<std::size_t>(b[0]) << 8) | b[1];
    std::size_t q = 2 + tlen;
    if (q > len) return false;
    mqtt::Message m;
    m.topic.assign(reinterpret_cast<const char*>(b + 2), tlen);
    m.qos = qos;
    m.retained = (type & 0x01) != 0;
    std::size_t packet_id = 0;
    if (qos > 0) {
      if (q + 2 > len) return false;
      packet_id = (static_cast<std::size_t>(b[q]) << 8) | b[q + 1];
      q += 2;
    }
    std::size_t plen = 0;
    if (!GetVarint(b, len, &q, &plen) || q + plen > len) return false;
    // Properties: only the message expiry is kept; parsing stops at one it does not know.
    for (std::size_t i = q, end = q + plen; i < end;) {
      const std::uint8_t id = b[i++];
      std::size_t skip = 0;
      if (id == 0x02) {  // message expiry interval
        if (i + 4 > end) return false;
        m.message_expiry_s = (static_cast<std::uint32_t>(b[i]) << 24) |
                             (static_cast<std::uint32_t>(b[i + 1]) << 16) |
                             (static_cast<std::uint32_t>(b[i + 2]) << 8) | b[i + 3];
        skip = 4;
      } else if (id == 0x01) {  // payload format indicator
        skip = 1;
      } else if (id == 0x23) {  // topic alias
        skip = 2;
      } else if (id == 0x03 || id == 0x08 || id == 0x09) {  // content type, response topic, data
        if (i + 2 > end) return false;
        skip = 2 + ((static_cast<std::size_t>(b[i]) << 8) | b[i + 1]);
      } else if (id == 0x0b) {  // subscription identifier
        std::size_t v = 0, j = i;
        if (!GetVarint(b, end, &j, &v)) return false;
        skip = j - i;
      } else {
        break;
      }
      i += skip;
    }
    q += plen;
    m.payload.assign(reinterpret_cast<const char*>(b + q), len - q);
    if (qos == 1) {
      std::string ack;
      PutU16(&ack, packet_id);
      Write(Packet(kPuback, ack));
    }
    ++c_received_;
    if (on_message_ && !stopping_.load()) on_message_(std::move(m));
    return true;
  }

  const RawClientOptions options_;
  const HostPort hp_;
  MessageHandler on_message_;
  ConnectionHandler on_connection_;
  std::vector<std::string> filters_;
  std::optional<mqtt::Message> online_;
  std::size_t packet_id_ = 0;

  std::mutex wmu_;  // fd_ and writes
  int fd_ = -1;
  std::atomic<Clock::time_point> last_write_{Clock::now()};

  std::mutex mu_;  // finished_ and the condition
  std::condition_variable cv_;
  bool finished_ = false;
  std::atomic<bool> started_{false}, connected_{false}, stopping_{false};
  std::thread reader_;

  std::atomic<std::uint64_t> c_published_{0}, c_not_connected_{0}, c_error_{0}, c_received_{0},
      c_connects_{0}, c_losses_{0}, c_connect_failures_{0}, c_subscribe_failures_{0};
};

}  // namespace

std::unique_ptr<mqtt::Transport> MakeRawTransport(const RawClientOptions& options) {
  return std::make_unique<RawTransport>(options);
}

}  // namespace aemc::load
