// EtcdClient: JSON bodies over libcurl easy handles, one per endpoint, with failover.
#include "aemc/cluster/etcd_client.h"

#include <curl/curl.h>

#include <algorithm>
#include <mutex>
#include <stdexcept>

#include "aemc/cluster/base64.h"

namespace aemc::cluster {

using nlohmann::json;

namespace {

void GlobalInit() {
  static std::once_flag once;
  std::call_once(once, [] { curl_global_init(CURL_GLOBAL_DEFAULT); });
}

std::size_t Collect(char* data, std::size_t size, std::size_t n, void* user) {
  static_cast<std::string*>(user)->append(data, size * n);
  return size * n;
}

// The gateway writes int64 fields as JSON strings and leaves out zero values (proto3).
std::int64_t I64(const json& j, const char* key) {
  const auto it = j.find(key);
  if (it == j.end() || it->is_null()) return 0;
  if (it->is_number_integer()) return it->get<std::int64_t>();
  if (it->is_string()) {
    const std::string& s = it->get_ref<const std::string&>();
    try {
      std::size_t used = 0;
      const long long v = std::stoll(s, &used);
      if (used == s.size()) return v;
    } catch (const std::exception&) {
    }
  }
  throw std::runtime_error(std::string("field \"") + key + "\" is not an integer: " + it->dump());
}

std::string B64Field(const json& j, const char* key) {
  const auto it = j.find(key);
  if (it == j.end()) return {};
  if (!it->is_string()) throw std::runtime_error(std::string("field \"") + key + "\" not a string");
  auto bytes = Base64Decode(it->get_ref<const std::string&>());
  if (!bytes) throw std::runtime_error(std::string("field \"") + key + "\" is not base64");
  return *bytes;
}

std::string Snippet(const std::string& body) {
  return body.size() <= 200 ? body : body.substr(0, 200) + "...";
}

// Turns a reply into T, or an error naming the path and what did not fit.
template <class T, class F>
EtcdResult<T> Decode(const std::string& path, const EtcdResult<json>& r, F&& f) {
  if (!r.ok()) return EtcdResult<T>::Fail(r.error);
  try {
    return EtcdResult<T>::Ok(f(*r));
  } catch (const std::exception& e) {
    return EtcdResult<T>::Fail("etcd " + path + ": unexpected reply (" + e.what() +
                               "): " + Snippet(r->dump()));
  }
}

}  // namespace

std::string CheckEtcdEndpoint(const std::string& url) {
  const std::string scheme = "http://";
  if (url.compare(0, scheme.size(), scheme) != 0) {
    return "must start with http:// (only plain HTTP on a trusted network is supported)";
  }
  const std::string rest = url.substr(scheme.size());
  const std::size_t colon = rest.rfind(':');
  if (colon == std::string::npos || colon == 0) return "must be http://HOST:PORT";
  const std::string port = rest.substr(colon + 1);
  if (port.empty() || port.size() > 5 ||
      !std::all_of(port.begin(), port.end(), [](char c) { return c >= '0' && c <= '9'; }) ||
      std::stoi(port) < 1 || std::stoi(port) > 65535) {
    return "must be http://HOST:PORT with PORT 1..65535 and no path";
  }
  if (rest.find('/') != std::string::npos) return "must be http://HOST:PORT with no path";
  return {};
}

struct EtcdClient::Endpoint {
  std::string url;
  CURL* curl = nullptr;
  curl_slist* headers = nullptr;
  ~Endpoint() {
    if (curl) curl_easy_cleanup(curl);
    if (headers) curl_slist_free_all(headers);
  }
};

EtcdClient::EtcdClient(EtcdOptions options) : options_(std::move(options)) {
  if (options_.endpoints.empty()) throw std::invalid_argument("etcd endpoints: empty list");
  for (std::size_t i = 0; i < options_.endpoints.size(); ++i) {
    const std::string why = CheckEtcdEndpoint(options_.endpoints[i]);
    if (!why.empty()) {
      throw std::invalid_argument("etcd endpoints[" + std::to_string(i) + "] = \"" +
                                  options_.endpoints[i] + "\": " + why);
    }
  }
  if (options_.request_timeout.count() <= 0) {
    throw std::invalid_argument(
        "etcd request_timeout = " + std::to_string(options_.request_timeout.count()) +
        " ms: must be > 0");
  }
  if (options_.connect_timeout.count() <= 0) {
    throw std::invalid_argument(
        "etcd connect_timeout = " + std::to_string(options_.connect_timeout.count()) +
        " ms: must be > 0");
  }
  GlobalInit();
  for (const auto& url : options_.endpoints) {
    auto e = std::make_unique<Endpoint>();
    e->url = url;
    e->curl = curl_easy_init();
    if (!e->curl) throw std::runtime_error("etcd: curl_easy_init failed");
    e->headers = curl_slist_append(e->headers, "Content-Type: application/json");
    // No "Expect: 100-continue" round trip before the body.
    e->headers = curl_slist_append(e->headers, "Expect:");
    endpoints_.push_back(std::move(e));
  }
}

EtcdClient::~EtcdClient() = default;

const std::string& EtcdClient::current_endpoint() const { return endpoints_[current_]->url; }

std::string EtcdClient::PrefixEnd(const std::string& prefix) {
  std::string end = prefix;
  while (!end.empty()) {
    if (static_cast<unsigned char>(end.back()) < 0xff) {
      end.back() = static_cast<char>(static_cast<unsigned char>(end.back()) + 1);
      return end;
    }
    end.pop_back();
  }
  return std::string(1, '\0');  // etcd: "\0" as range_end means every key >= key
}

EtcdResult<json> EtcdClient::Post(const std::string& path, const json& body) {
  const std::string payload = body.dump();
  const long timeout_ms = static_cast<long>(options_.request_timeout.count());
  const long connect_ms = std::min(timeout_ms, static_cast<long>(options_.connect_timeout.count()));
  std::string failures;
  for (std::size_t k = 0; k < endpoints_.size(); ++k) {
    const std::size_t i = (current_ + k) % endpoints_.size();
    Endpoint& e = *endpoints_[i];
    const std::string url = e.url + path;
    std::string reply;
    CURL* c = e.curl;
    curl_easy_reset(c);
    curl_easy_setopt(c, CURLOPT_URL, url.c_str());
    curl_easy_setopt(c, CURLOPT_NOSIGNAL, 1L);
    curl_easy_setopt(c, CURLOPT_TIMEOUT_MS, timeout_ms);
    curl_easy_setopt(c, CURLOPT_CONNECTTIMEOUT_MS, connect_ms);
    curl_easy_setopt(c, CURLOPT_HTTPHEADER, e.headers);
    curl_easy_setopt(c, CURLOPT_POST, 1L);
    curl_easy_setopt(c, CURLOPT_POSTFIELDS, payload.c_str());
    curl_easy_setopt(c, CURLOPT_POSTFIELDSIZE, static_cast<long>(payload.size()));
    curl_easy_setopt(c, CURLOPT_WRITEFUNCTION, &Collect);
    curl_easy_setopt(c, CURLOPT_WRITEDATA, &reply);
    curl_easy_setopt(c, CURLOPT_PROXY, "");  // never through an http_proxy of the environment
    const CURLcode rc = curl_easy_perform(c);
    if (rc != CURLE_OK) {
      failures += (failures.empty() ? "" : "; ") + e.url + ": " + curl_easy_strerror(rc) +
                  (rc == CURLE_OPERATION_TIMEDOUT ? " (after " + std::to_string(timeout_ms) + " ms)"
                                                  : std::string());
      continue;
    }
    long status = 0;
    curl_easy_getinfo(c, CURLINFO_RESPONSE_CODE, &status);
    if (status == 502 || status == 503 || status == 504) {
      failures += (failures.empty() ? "" : "; ") + e.url + ": HTTP " + std::to_string(status) +
                  " " + Snippet(reply);
      continue;
    }
    current_ = i;
    json j = json::parse(reply, nullptr, /*allow_exceptions=*/false);
    if (status != 200 || j.is_discarded() || !j.is_object() || j.contains("error")) {
      std::string what = "HTTP " + std::to_string(status);
      // grpc-gateway errors: {"error": "...", "code": N} (or {"error": {...}} on streams).
      const json* err = j.is_object() && j.contains("error") ? &j["error"] : nullptr;
      if (err && err->is_object() && err->contains("message")) err = &(*err)["message"];
      if (err && err->is_string()) {
        what += ": " + err->get<std::string>();
        if (j.contains("code")) what += " (code " + j["code"].dump() + ")";
      } else {
        what += ": " + Snippet(reply);
      }
      return EtcdResult<json>::Fail("etcd " + path + " at " + e.url + ": " + what);
    }
    return EtcdResult<json>::Ok(std::move(j));
  }
  return EtcdResult<json>::Fail("etcd " + path + ": no endpoint answered (" + failures + ")");
}

EtcdResult<LeaseGrant> EtcdClient::GrantLease(std::int64_t ttl_s) {
  const std::string path = "/v3/lease/grant";
  return Decode<LeaseGrant>(path, Post(path, {{"TTL", std::to_string(ttl_s)}}), [](const json& j) {
    LeaseGrant g{I64(j, "ID"), I64(j, "TTL")};
    if (g.id == 0 || g.ttl_s <= 0) throw std::runtime_error("no lease");
    return g;
  });
}

EtcdResult<std::int64_t> EtcdClient::KeepAlive(std::int64_t lease_id) {
  const std::string path = "/v3/lease/keepalive";
  // A one-message stream: the reply is {"result": LeaseKeepAliveResponse}; an unknown lease
  // comes back with TTL 0 (left out).
  return Decode<std::int64_t>(path, Post(path, {{"ID", std::to_string(lease_id)}}),
                              [](const json& j) {
                                if (!j.contains("result") || !j["result"].is_object()) {
                                  throw std::runtime_error("no \"result\"");
                                }
                                return I64(j["result"], "TTL");
                              });
}

EtcdResult<std::int64_t> EtcdClient::TimeToLive(std::int64_t lease_id) {
  const std::string path = "/v3/lease/timetolive";
  return Decode<std::int64_t>(path, Post(path, {{"ID", std::to_string(lease_id)}}),
                              [](const json& j) { return I64(j, "TTL"); });
}

EtcdResult<bool> EtcdClient::RevokeLease(std::int64_t lease_id) {
  const std::string path = "/v3/lease/revoke";
  auto r = Post(path, {{"ID", std::to_string(lease_id)}});
  if (!r.ok() && r.error.find("requested lease not found") != std::string::npos) {
    return EtcdResult<bool>::Ok(false);
  }
  return Decode<bool>(path, r, [](const json&) { return true; });
}

EtcdResult<RangeResult> EtcdClient::Range(const std::string& key, const std::string& range_end) {
  const std::string path = "/v3/kv/range";
  json body = {{"key", Base64Encode(key)}};
  if (!range_end.empty()) body["range_end"] = Base64Encode(range_end);
  return Decode<RangeResult>(path, Post(path, body), [](const json& j) {
    RangeResult r;
    r.revision = j.contains("header") ? I64(j["header"], "revision") : 0;
    if (j.contains("kvs")) {
      for (const json& kv : j["kvs"]) {
        r.kvs.push_back(KeyValue{B64Field(kv, "key"), B64Field(kv, "value"),
                                 I64(kv, "create_revision"), I64(kv, "mod_revision"),
                                 I64(kv, "version"), I64(kv, "lease")});
      }
    }
    return r;
  });
}

EtcdResult<RangeResult> EtcdClient::RangePrefix(const std::string& prefix) {
  return Range(prefix, PrefixEnd(prefix));
}

namespace {

TxnResult DecodeTxn(const json& j) {
  TxnResult t;
  t.succeeded = j.value("succeeded", false);
  t.revision = j.contains("header") ? I64(j["header"], "revision") : 0;
  return t;
}

}  // namespace

EtcdResult<TxnResult> EtcdClient::PutIfAbsent(const std::string& key, const std::string& value,
                                              std::int64_t lease_id) {
  const std::string path = "/v3/kv/txn";
  json put = {{"key", Base64Encode(key)}, {"value", Base64Encode(value)}};
  if (lease_id != 0) put["lease"] = std::to_string(lease_id);
  const json body = {{"compare",
                      {{{"target", "CREATE"},
                        {"result", "EQUAL"},
                        {"key", Base64Encode(key)},
                        {"create_revision", "0"}}}},
                     {"success", {{{"request_put", put}}}}};
  return Decode<TxnResult>(path, Post(path, body), DecodeTxn);
}

EtcdResult<TxnResult> EtcdClient::DeleteIfCreated(const std::string& key,
                                                  std::int64_t create_revision) {
  const std::string path = "/v3/kv/txn";
  const json body = {{"compare",
                      {{{"target", "CREATE"},
                        {"result", "EQUAL"},
                        {"key", Base64Encode(key)},
                        {"create_revision", std::to_string(create_revision)}}}},
                     {"success", {{{"request_delete_range", {{"key", Base64Encode(key)}}}}}}};
  return Decode<TxnResult>(path, Post(path, body), DecodeTxn);
}

}  // namespace aemc::cluster
