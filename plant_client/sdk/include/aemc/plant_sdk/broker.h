// The plant's broker connection settings, their JSON form, the Paho client options made from
// them and the plant's retained status messages (the online message and the last will).
#pragma once

#include <cstddef>
#include <optional>
#include <string>

#include "aemc/mqtt/paho_transport.h"
#include "aemc/mqtt/transport.h"
#include "aemc/proto/controller_config.h"
#include "aemc/proto/messages.h"

namespace aemc::plant_sdk {

struct TlsConfig {
  std::string ca_file;
  std::string cert_file;
  std::string key_file;
  bool verify = true;
};

struct BrokerConfig {
  std::string uri = "tcp://127.0.0.1:1883";
  /// Unique on the broker; the parser fills in its default when the file has none.
  std::string client_id;
  std::string username;
  /// File holding the password, read when the client options are made.
  std::string password_file;
  std::optional<TlsConfig> tls;
  int keepalive_s = 10;
  int connect_timeout_s = 5;
  double reconnect_min_s = 0.05;  ///< [s], see mqtt::ClientOptions
  double reconnect_max_s = 0.2;
  /// How long start-up waits for the first connection before the clock starts anyway [s].
  double connect_wait_s = 5.0;
  /// Measurements kept while the broker is unreachable and published, in stamp order, once
  /// it is back (the server replays or propagates through them instead of starting over);
  /// beyond it the oldest are dropped (not_connected). 0 = none kept. Commands are never kept:
  /// a stale command is worse than none.
  std::size_t offline_buffer = 256;
  /// After a reconnect the kept measurements wait for the first command (the server is
  /// subscribed again), at most this long [s]; 0 = published at once.
  double offline_flush_wait_s = 0.5;
};

/// Reads the object `b` (a JsonFields on the "broker" member). Every member is range-checked,
/// unknown ones are rejected. @throws std::invalid_argument "<path>.<member>: <problem> (got
/// <value>)".
BrokerConfig ParseBrokerConfig(proto::JsonFields b, const std::string& default_client_id);

/// The checks of the parser that a struct built in code can miss: the uri and the client id.
/// @throws std::invalid_argument "broker.<member>: ...".
void ValidateBrokerConfig(const BrokerConfig& b);

/// Paho client options with `will` as the last will. @throws std::invalid_argument naming
/// broker.<member> (unreadable password or TLS file, options the client refuses).
mqtt::ClientOptions MakeClientOptions(const BrokerConfig& b, const mqtt::Message& will);

/// The plant's retained status (QoS 1) on {prefix}/plant/{plant_id}/status.
mqtt::Message StatusMessage(const std::string& topic_prefix, const std::string& plant_id,
                            proto::Status::State state, const std::string& version);

}  // namespace aemc::plant_sdk
