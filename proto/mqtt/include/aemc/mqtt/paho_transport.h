// The Transport over the Paho MQTT C++ async client: MQTT 5, clean start, reconnect with
// backoff, re-subscription and a retained online status with an offline last will.
#pragma once

#include <cstddef>
#include <memory>
#include <optional>
#include <string>

#include "aemc/mqtt/transport.h"

namespace aemc::mqtt {

/// TLS settings (Paho is built with OpenSSL). Paths are PEM files.
struct TlsOptions {
  std::string ca_file;    ///< trust store; empty = OpenSSL's default locations
  std::string cert_file;  ///< client certificate (mutual TLS); empty = none
  std::string key_file;   ///< its private key; empty = the key is in cert_file
  bool verify = true;     ///< verify the broker's certificate and host name
};

/// Shortest reconnect delay accepted [s].
inline constexpr double kMinReconnectS = 0.01;

struct ClientOptions {
  /// tcp://host:port, mqtt://, ssl://, mqtts://, ws:// or wss://.
  std::string uri = "tcp://127.0.0.1:1883";
  std::string client_id;  ///< required; unique on the broker
  std::string username;   ///< empty = anonymous
  std::string password;   ///< only with a username
  /// Required for ssl://, mqtts:// and wss://, refused for the others.
  std::optional<TlsOptions> tls;
  int keepalive_s = 10;
  int connect_timeout_s = 5;
  /// Reconnect backoff [s]: the first retry after a loss or a failed attempt comes
  /// reconnect_min_s later, each next one twice as late up to reconnect_max_s (each shortened
  /// by up to a fifth at random, so a fleet does not retry in step). reconnect_max_s bounds how
  /// long after the broker's return the connection is back: a control loop wants it short (a
  /// retry to a broker that is down costs one refused TCP connect). The transport retries
  /// itself, not through Paho's automatic reconnect (whole seconds only).
  double reconnect_min_s = 0.05;
  double reconnect_max_s = 0.2;
  /// Last will, normally the retained "offline" status.
  std::optional<Message> will;
  /// Publishes handed over and not yet completed; beyond it Publish() drops (kBackpressure).
  /// Paho's own bound on queued publishes (max_buffered_messages, 100 by default, which
  /// refused publishes while connected) is set above it, so this one is the bound in force.
  std::size_t max_inflight = 4096;
  /// TCP_NODELAY on the broker connection, set on every connect: without it a command waits
  /// for the ACK of the previous segment (Nagle) that the broker delays (delayed ACK), up to
  /// 40 ms on Linux. Only for tcp:// and ssl:// style uris (ws:// too: the same socket).
  bool tcp_nodelay = true;

  /// Throws std::invalid_argument naming the member and its value when a member is out of
  /// range or inconsistent (TLS for a tcp:// uri, a password without a username, ...).
  void Validate() const;
};

/// True when `uri` has a scheme Paho accepts and a non-empty host part.
bool IsValidBrokerUri(const std::string& uri);
/// True for the schemes that need TLS (ssl://, mqtts://, wss://).
bool IsTlsUri(const std::string& uri);

/// A Paho-backed Transport. @throws std::invalid_argument if options.Validate() does or Paho
/// refuses the uri or client id.
std::unique_ptr<Transport> MakePahoTransport(const ClientOptions& options);

}  // namespace aemc::mqtt
