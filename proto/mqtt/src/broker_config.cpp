// BrokerConfig from JSON, its checks and the Paho client options made from it.
#include "aemc/mqtt/broker_config.h"

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>

#include "aemc/proto/controller_config.h"

namespace aemc::mqtt {

namespace {

std::string Quote(const std::string& s) { return nlohmann::json(s).dump(); }

const char* const kUriRule =
    "must be tcp://, mqtt://, ssl://, mqtts://, ws:// or wss:// and a host";

}  // namespace

void ParseBrokerFields(proto::JsonFields& b, const std::string& default_client_id,
                       BrokerConfig* out) {
  BrokerConfig& br = *out;
  br.uri = b.String("uri", br.uri);
  if (!IsValidBrokerUri(br.uri)) {
    b.Fail("uri", std::string(kUriRule) + " (got " + Quote(br.uri) + ")");
  }
  br.client_id = b.String("client_id", default_client_id);
  if (br.client_id.empty() || br.client_id.size() > 256) {
    b.Fail("client_id", "must be 1 to 256 characters (got " + Quote(br.client_id) + ")");
  }
  br.username = b.String("username", "");
  br.password_file = b.String("password_file", "");
  if (!br.password_file.empty() && br.username.empty()) b.Fail("password_file", "needs a username");
  if (b.Has("tls")) {
    proto::JsonFields t = b.Object("tls");
    TlsConfig tls;
    tls.ca_file = t.String("ca_file", "");
    tls.cert_file = t.String("cert_file", "");
    tls.key_file = t.String("key_file", "");
    tls.verify = t.Boolean("verify", true);
    if (!tls.key_file.empty() && tls.cert_file.empty()) t.Fail("key_file", "needs cert_file");
    t.RejectUnknown();
    br.tls = tls;
  }
  const bool tls_uri = IsTlsUri(br.uri);
  if (br.tls && !tls_uri) {
    b.Fail("tls", "needs an ssl://, mqtts:// or wss:// uri (got " + Quote(br.uri) + ")");
  }
  if (tls_uri && !br.tls) br.tls = TlsConfig{};  // system trust store, verification on
  br.keepalive_s = static_cast<int>(b.Integer("keepalive_s", br.keepalive_s, 1, 65535));
  // Fractions of a second: the longest backoff bounds how long after the broker's return
  // the loop is back (ClientOptions).
  br.reconnect_min_s = b.Number("reconnect_min_s", br.reconnect_min_s, kMinReconnectS, 3600.0);
  br.reconnect_max_s = b.Number("reconnect_max_s", std::max(br.reconnect_max_s, br.reconnect_min_s),
                                br.reconnect_min_s, 3600.0);
}

void ValidateBrokerConfig(const BrokerConfig& b) {
  if (!IsValidBrokerUri(b.uri)) {
    throw std::invalid_argument("broker.uri: " + std::string(kUriRule) + " (got " + Quote(b.uri) +
                                ")");
  }
  if (b.client_id.empty() || b.client_id.size() > 256) {
    throw std::invalid_argument("broker.client_id: must be 1 to 256 characters (got " +
                                Quote(b.client_id) + ")");
  }
}

std::string ReadSecret(const std::string& file, const std::string& field) {
  std::ifstream in(file);
  if (!in) throw std::invalid_argument(field + ": cannot read " + Quote(file));
  std::ostringstream os;
  os << in.rdbuf();
  std::string s = os.str();
  while (!s.empty() && (s.back() == '\n' || s.back() == '\r')) s.pop_back();
  if (s.empty()) throw std::invalid_argument(field + ": " + Quote(file) + " is empty");
  return s;
}

void CheckReadable(const std::string& file, const std::string& field) {
  if (file.empty()) return;
  std::ifstream in(file);
  if (!in) throw std::invalid_argument(field + ": cannot read " + Quote(file));
}

ClientOptions MakeClientOptions(const BrokerConfig& b, const Message& will) {
  ClientOptions o;
  o.uri = b.uri;
  o.client_id = b.client_id;
  o.username = b.username;
  if (!b.password_file.empty()) o.password = ReadSecret(b.password_file, "broker.password_file");
  if (b.tls) {
    CheckReadable(b.tls->ca_file, "broker.tls.ca_file");
    CheckReadable(b.tls->cert_file, "broker.tls.cert_file");
    CheckReadable(b.tls->key_file, "broker.tls.key_file");
    o.tls = TlsOptions{b.tls->ca_file, b.tls->cert_file, b.tls->key_file, b.tls->verify};
  }
  o.keepalive_s = b.keepalive_s;
  o.connect_timeout_s = b.connect_timeout_s;
  o.reconnect_min_s = b.reconnect_min_s;
  o.reconnect_max_s = b.reconnect_max_s;
  o.will = will;
  try {
    o.Validate();
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(std::string("broker.") + e.what());
  }
  return o;
}

}  // namespace aemc::mqtt
