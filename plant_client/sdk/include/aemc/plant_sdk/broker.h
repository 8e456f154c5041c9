// The plant's broker connection settings, their JSON form, the Paho client options made from
// them and the plant's retained status messages (the online message and the last will).
#pragma once

#include <cstddef>
#include <string>

#include "aemc/mqtt/broker_config.h"
#include "aemc/mqtt/paho_transport.h"
#include "aemc/mqtt/transport.h"
#include "aemc/proto/controller_config.h"
#include "aemc/proto/messages.h"

namespace aemc::plant_sdk {

using TlsConfig = mqtt::TlsConfig;

/// The broker settings aemc-server shares (mqtt::BrokerConfig: uri, client id, credentials,
/// TLS, keepalive, connect timeout, backoff) and the plant's own.
struct BrokerConfig : mqtt::BrokerConfig {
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

/// Reads the object `b` (a JsonFields on the "broker" member): mqtt::ParseBrokerFields, then
/// connect_timeout_s and the plant's own members. Every member is range-checked, unknown ones
/// are rejected. @throws std::invalid_argument "<path>.<member>: <problem> (got
/// <value>)".
BrokerConfig ParseBrokerConfig(proto::JsonFields b, const std::string& default_client_id);

/// The checks of the parser a struct built in code can miss, and the Paho client options with
/// a last will (mqtt/broker_config.h).
using mqtt::MakeClientOptions;
using mqtt::ValidateBrokerConfig;

/// The plant's retained status (QoS 1) on {prefix}/plant/{plant_id}/status.
mqtt::Message StatusMessage(const std::string& topic_prefix, const std::string& plant_id,
                            proto::Status::State state, const std::string& version);

}  // namespace aemc::plant_sdk
