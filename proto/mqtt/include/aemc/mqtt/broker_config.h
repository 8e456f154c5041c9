// The broker connection settings aemc-server and the plant side (aemc-plant, the plant SDK)
// share: their JSON form (the "broker" object of either config file), the checks, the secret
// and TLS files, and the Paho client options made from them. One home, so the two programs
// accept the same members with the same defaults and the same error messages.
#pragma once

#include <optional>
#include <string>

#include "aemc/mqtt/paho_transport.h"
#include "aemc/mqtt/transport.h"

namespace aemc::proto {
class JsonFields;
}

namespace aemc::mqtt {

struct TlsConfig {
  std::string ca_file;    ///< empty = the system trust store
  std::string cert_file;  ///< client certificate, empty = none
  std::string key_file;   ///< its key, needs cert_file
  bool verify = true;
};

struct BrokerConfig {
  std::string uri = "tcp://127.0.0.1:1883";
  /// Unique on the broker; the parser fills in the program's default when the file has none
  /// ("aemc-server-<server_id>", "aemc-plant-<plant_id>").
  std::string client_id;
  std::string username;       ///< empty = anonymous
  std::string password_file;  ///< file holding the password (trailing newline ignored)
  std::optional<TlsConfig> tls;
  int keepalive_s = 10;
  /// Not a member of the server's config file (it keeps this default); the plant's
  /// ParseBrokerConfig reads it.
  int connect_timeout_s = 5;
  double reconnect_min_s = 0.05;  ///< [s], see mqtt::ClientOptions
  double reconnect_max_s = 0.2;
};

/// Reads the members both programs share from the "broker" object `b`: uri, client_id (default
/// `default_client_id`), username, password_file, tls {ca_file, cert_file, key_file, verify},
/// keepalive_s, reconnect_min_s, reconnect_max_s. An ssl://, mqtts:// or wss:// uri without a
/// tls object gets TlsConfig{} (system trust store, verification on). Does not reject unknown
/// members: the caller reads its own ones, then calls b.RejectUnknown().
/// @throws std::invalid_argument "<path>.<member>: <problem> (got <value>)".
void ParseBrokerFields(proto::JsonFields& b, const std::string& default_client_id,
                       BrokerConfig* out);

/// The checks of the parser that a struct built in code can miss: the uri and the client id.
/// @throws std::invalid_argument "broker.<member>: ...".
void ValidateBrokerConfig(const BrokerConfig& b);

/// The contents of a secret file without its trailing newlines.
/// @throws std::invalid_argument "<field>: cannot read \"<file>\"" or "... is empty".
std::string ReadSecret(const std::string& file, const std::string& field);

/// Nothing for an empty name. @throws std::invalid_argument "<field>: cannot read \"<file>\"".
void CheckReadable(const std::string& file, const std::string& field);

/// Paho client options with `will` as the last will; reads the password file and checks the
/// TLS files. @throws std::invalid_argument naming broker.<member> (unreadable password or TLS
/// file, options the client refuses).
ClientOptions MakeClientOptions(const BrokerConfig& b, const Message& will);

}  // namespace aemc::mqtt
