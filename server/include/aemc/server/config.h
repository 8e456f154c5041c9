// aemc-server configuration: the JSON file's structure, defaults and validation
// (docs/config-server.md lists every field).
#pragma once

#include <cstddef>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "aemc/cluster/config.h"
#include "aemc/control/controller_unit.h"
#include "aemc/loop/server_loop.h"
#include "aemc/mqtt/broker_config.h"
#include "aemc/mqtt/paho_transport.h"

namespace aemc::server {

/// How a plant stamps its measurements, when commands are computed, and what they carry: the
/// loop core's settings (aemc/loop/server_loop.h documents every field and range).
using TimingConfig = loop::TimingConfig;
using ExecutionConfig = loop::ExecutionConfig;
/// "safe_u" in the file is PlantConfig::controller.safe_command: what the plant applies once a
/// command's validity ran out; it must equal the plant's command_buffer.safe_u. Likewise
/// "end_of_horizon" and "ramp_us" are PlantConfig::controller.end_of_horizon and end_ramp_us:
/// what the plant applies once a command's horizon ran out, equal to the plant's
/// command_buffer.end_of_horizon and ramp_us.
using CommandConfig = loop::CommandConfig;

struct PlantConfig {
  std::string id;
  /// safe_command is always set: command.safe_u of the file, zeros if absent.
  control::ControllerConfig controller;
  TimingConfig timing;
  /// "sensors": one per sensor channel (loop::LoopConfig::channel_timing); empty without.
  std::vector<TimingConfig> channel_timing;
  /// "sensors": nominal rate [Hz] and noise sigma [y unit] of each channel (the design's
  /// noise density sigma^2 / rate is in controller.channel_noise_density).
  std::vector<double> sensor_rate_hz;
  std::vector<double> sensor_noise;
  ExecutionConfig execution;
  CommandConfig command;
  std::size_t max_payload_bytes = 4096;  ///< [64, 1048576]
  /// Run a controller design the certificate (control/certificate.h) refuses, with a warning.
  bool allow_uncertified = false;
  /// The certificate's refusal when allow_uncertified let the design through, else empty.
  std::string uncertified_warning;
  /// The plant's object as the file gave it (nlohmann's dump, keys sorted): a reload restarts
  /// the session only when it differs. Empty for a config built in code.
  std::string source;
};

/// The "broker" object, shared with the plant side (aemc/mqtt/broker_config.h); the server's
/// client id defaults to "aemc-server-<server_id>" and connect_timeout_s is not a member of its
/// file (ClientOptions' 5 s).
using TlsConfig = mqtt::TlsConfig;
using BrokerConfig = mqtt::BrokerConfig;

/// An HTTP listen address: an IPv4 address, [IPv6 address] or localhost, and a port.
struct ListenAddress {
  std::string host;  ///< numeric: "127.0.0.1", "::1" (localhost is 127.0.0.1)
  int port = 0;      ///< [1, 65535]
  bool ipv6 = false;
  /// civetweb's listening_ports form: "127.0.0.1:9464", "[::1]:9464".
  std::string civetweb() const;
};

/// Parses "HOST:PORT"; false (out untouched) unless HOST is an IPv4 address, a bracketed IPv6
/// address or "localhost" and PORT an integer in [1, 65535].
bool ParseListenAddress(const std::string& text, ListenAddress* out);
/// What ParseListenAddress() accepts, for error messages.
extern const char* const kListenAddressRule;

/// The metrics and health endpoint (GET /metrics, /livez, /readyz).
struct MetricsConfig {
  std::string listen;  ///< as given, e.g. "127.0.0.1:9464"
  ListenAddress address;
  /// What set it, for errors: "metrics.listen" or "--metrics".
  std::string field = "metrics.listen";
};

/// Session checkpoints for a warm hand-over (docs/protocol.md "Checkpoint").
struct CheckpointConfig {
  /// [0, 100] Hz: each plant's retained checkpoint; 0 = off (none published, none restored).
  double rate_hz = 0.0;
  /// [1, 86400] s: MQTT 5 message expiry of each checkpoint, so a dead owner's last one
  /// disappears from the broker.
  double expiry_s = 10.0;
  /// [0, 60] s: how long after its start a session accepts a checkpoint (it restores from it at
  /// its first measurement); later ones, including its own, are ignored.
  double wait_s = 2.0;
};

struct ServerConfig {
  std::string server_id;
  std::string topic_prefix = "aemc/v1";
  BrokerConfig broker;
  int workers = 1;                      ///< [1, 64]
  double state_rate_hz = 5.0;           ///< [0, 1000], 0 = no state topic
  double counters_log_period_s = 10.0;  ///< [0, 86400], 0 = never
  /// Worker 0 also subscribes to {prefix}/plant/+/meas and +/target, so messages for plants
  /// that are not declared are counted (unknown_plant). Off: the broker delivers only the
  /// declared plants' topics, so floods for other plant ids never reach the daemon.
  bool watch_undeclared_plants = false;
  std::vector<PlantConfig> plants;      ///< at least one, ids unique
  std::optional<MetricsConfig> metrics;  ///< absent: no HTTP endpoint
  /// Several instances sharing the plants through etcd (docs/cluster.md): each serves only
  /// the plants of the shards it owns. Absent: one instance serves every plant (no etcd).
  /// instance_id defaults to server_id.
  std::optional<cluster::OwnershipConfig> cluster;
  CheckpointConfig checkpoint;           ///< absent: off
  /// The file's top-level fields other than "plants", as given (null for a config built in
  /// code): what a reload compares to refuse changes that need a restart.
  nlohmann::json restart_fields;
};

/// The top-level fields whose value differs between two configs' restart_fields (added,
/// removed or changed), sorted: every field but "plants" needs a restart.
std::vector<std::string> RestartOnlyChanges(const ServerConfig& running, const ServerConfig& next);

/// Parses and validates a configuration. Unknown fields are errors.
/// @throws std::invalid_argument "<json path>: <problem> (got <value>)", e.g.
///         "plants[0].timing.mode: must be one of \"stamp\", \"counter\" (got \"tick\")".
ServerConfig ParseServerConfig(const nlohmann::json& j);

/// Reads `file` and parses it. @throws std::invalid_argument prefixed with the file name.
ServerConfig LoadServerConfig(const std::string& file);

/// Broker client options for the server: uri, client id, credentials (reads the password
/// file), TLS, keepalive, backoff, and the retained offline last will on the server status
/// topic. @throws std::invalid_argument naming the broker field (unreadable password file...).
mqtt::ClientOptions MakeClientOptions(const ServerConfig& config);

}  // namespace aemc::server
