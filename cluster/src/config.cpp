// OwnershipConfig::Validate: one message per field, naming it, its value and the rule.
#include "aemc/cluster/config.h"

#include <algorithm>
#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>

#include "aemc/cluster/etcd_client.h"

namespace aemc::cluster {

namespace {

template <class T>
[[noreturn]] void Fail(const std::string& field, const T& value, const std::string& rule) {
  std::ostringstream os;
  os << "cluster." << field << " = " << nlohmann::json(value).dump() << ": " << rule;
  throw std::invalid_argument(os.str());
}

}  // namespace

void OwnershipConfig::Validate() const {
  if (etcd_endpoints.empty()) {
    Fail("etcd_endpoints", etcd_endpoints, "must list at least one etcd endpoint");
  }
  for (std::size_t i = 0; i < etcd_endpoints.size(); ++i) {
    const std::string why = CheckEtcdEndpoint(etcd_endpoints[i]);
    if (!why.empty()) Fail("etcd_endpoints[" + std::to_string(i) + "]", etcd_endpoints[i], why);
  }
  const bool id_ok = !instance_id.empty() && instance_id.size() <= 64 &&
                     std::all_of(instance_id.begin(), instance_id.end(), [](char c) {
                       return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') ||
                              (c >= '0' && c <= '9') || c == '.' || c == '_' || c == '-';
                     });
  if (!id_ok) Fail("instance_id", instance_id, "must be 1..64 characters of [A-Za-z0-9._-]");
  if (key_prefix.size() < 2 || key_prefix.front() != '/' || key_prefix.back() != '/') {
    Fail("key_prefix", key_prefix, "must start and end with '/' and not be \"/\"");
  }
  if (shards < 1 || shards > 65536) Fail("shards", shards, "must be 1..65536");
  if (lease_ttl_s < 1 || lease_ttl_s > 3600) Fail("lease_ttl_s", lease_ttl_s, "must be 1..3600");
  if (request_timeout_ms < 10 || request_timeout_ms > 60000) {
    Fail("request_timeout_ms", request_timeout_ms, "must be 10..60000");
  }
  const double ttl = static_cast<double>(lease_ttl_s);
  if (!(publish_margin_s >= 0.0) || publish_margin_s + request_timeout_ms / 1000.0 >= ttl * 2 / 3) {
    Fail("publish_margin_s", publish_margin_s,
         "must be >= 0 with publish_margin_s + request_timeout_ms / 1000 < 2/3 of lease_ttl_s "
         "(here " +
             std::to_string(ttl * 2 / 3) + " s)");
  }
  if (poll_interval_ms < 10 || poll_interval_ms > lease_ttl_s * 1000) {
    Fail("poll_interval_ms", poll_interval_ms, "must be 10 .. lease_ttl_s * 1000");
  }
}

}  // namespace aemc::cluster
