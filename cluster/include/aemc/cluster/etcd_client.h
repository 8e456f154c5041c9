// A client of etcd's v3 JSON gateway (/v3/...) over libcurl: leases, ranges and transactions,
// with a timeout on every call and failover over several endpoints.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

namespace aemc::cluster {

/// The outcome of one etcd call: a value, or an error that names the request path, the
/// endpoint(s) tried and what each said (a transport error, or etcd's own error and code).
template <class T>
struct EtcdResult {
  std::optional<T> value;
  std::string error;

  static EtcdResult Ok(T v) { return EtcdResult{std::move(v), {}}; }
  static EtcdResult Fail(std::string e) { return EtcdResult{std::nullopt, std::move(e)}; }
  bool ok() const { return value.has_value(); }
  const T& operator*() const { return *value; }
  const T* operator->() const { return &*value; }
};

struct EtcdOptions {
  /// Client URLs, "http://HOST:PORT" (no path); tried in order, starting from the last one that
  /// answered. At least one.
  std::vector<std::string> endpoints;
  /// Whole-request limit per endpoint (connect + send + reply), so one call takes at most
  /// endpoints.size() * request_timeout. > 0.
  std::chrono::milliseconds request_timeout{500};
  /// TCP connect limit per endpoint, capped at request_timeout. > 0.
  std::chrono::milliseconds connect_timeout{250};
};

/// One key as etcd stores it (mvccpb.KeyValue); revisions are etcd's store revisions.
struct KeyValue {
  std::string key;
  std::string value;
  std::int64_t create_revision = 0;
  std::int64_t mod_revision = 0;
  std::int64_t version = 0;
  std::int64_t lease = 0;  ///< 0: not bound to a lease
};

struct RangeResult {
  std::int64_t revision = 0;  ///< the store revision the read saw
  std::vector<KeyValue> kvs;
};

struct LeaseGrant {
  std::int64_t id = 0;
  std::int64_t ttl_s = 0;  ///< as granted: etcd raises a TTL below its minimum (2 s by default)
};

struct TxnResult {
  bool succeeded = false;     ///< the comparisons held and the success branch ran
  std::int64_t revision = 0;  ///< store revision after the txn (that of its writes, if any)
};

/// Empty if `url` is a usable endpoint ("http://HOST:PORT", PORT 1..65535, no path), else what is
/// wrong with it.
std::string CheckEtcdEndpoint(const std::string& url);

/// Not thread-safe: one thread per client (it keeps one curl handle per endpoint, reusing
/// connections).
class EtcdClient {
 public:
  /// @throws std::invalid_argument naming the bad option and its value.
  explicit EtcdClient(EtcdOptions options);
  ~EtcdClient();
  EtcdClient(const EtcdClient&) = delete;
  EtcdClient& operator=(const EtcdClient&) = delete;

  /// POST /v3/lease/grant.
  EtcdResult<LeaseGrant> GrantLease(std::int64_t ttl_s);
  /// One round of POST /v3/lease/keepalive: the lease's TTL after renewal, 0 if etcd no longer
  /// knows the lease (expired or revoked).
  EtcdResult<std::int64_t> KeepAlive(std::int64_t lease_id);
  /// POST /v3/lease/timetolive: remaining whole seconds, -1 if the lease expired or is unknown.
  EtcdResult<std::int64_t> TimeToLive(std::int64_t lease_id);
  /// POST /v3/lease/revoke (deletes the keys bound to it): false if etcd did not know it.
  EtcdResult<bool> RevokeLease(std::int64_t lease_id);
  /// POST /v3/kv/range of [key, range_end) (just `key` if range_end is empty); linearizable.
  EtcdResult<RangeResult> Range(const std::string& key, const std::string& range_end = "");
  /// Every key starting with `prefix`.
  EtcdResult<RangeResult> RangePrefix(const std::string& prefix);
  /// A txn that puts key=value bound to `lease_id` (0: none) only if the key does not exist
  /// (create_revision == 0). On success, result.revision is the new key's create_revision.
  EtcdResult<TxnResult> PutIfAbsent(const std::string& key, const std::string& value,
                                    std::int64_t lease_id);
  /// A txn that deletes `key` only if its create_revision is `create_revision` (so only the
  /// claim that created it is removed, never a later one).
  EtcdResult<TxnResult> DeleteIfCreated(const std::string& key, std::int64_t create_revision);

  /// POST `path` (e.g. "/v3/kv/range") with a JSON body and returns the JSON reply, with
  /// failover: an endpoint is skipped on a transport error, a timeout or HTTP 502/503/504;
  /// any other non-200 reply is etcd's answer and is returned as an error without failover.
  EtcdResult<nlohmann::json> Post(const std::string& path, const nlohmann::json& body);

  /// The endpoint that answered last (the first one tried on the next call).
  const std::string& current_endpoint() const;
  /// The smallest key greater than every key with `prefix` (etcd's prefix range end).
  static std::string PrefixEnd(const std::string& prefix);

 private:
  struct Endpoint;
  EtcdOptions options_;
  std::vector<std::unique_ptr<Endpoint>> endpoints_;
  std::size_t current_ = 0;
};

}  // namespace aemc::cluster
