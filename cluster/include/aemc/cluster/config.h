// The settings of one ownership instance (the `cluster` section of a server config).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace aemc::cluster {

/// Field names are those of the `cluster` config section; Validate() names them so.
struct OwnershipConfig {
  /// etcd client URLs, "http://HOST:PORT", at least one (several: failover).
  std::vector<std::string> etcd_endpoints;
  /// This instance's name, unique among live instances: 1..64 of [A-Za-z0-9._-].
  std::string instance_id;
  /// Every key lives under it ("<prefix>members/<id>", "<prefix>shards/<NNNNN>"); starts and
  /// ends with '/'.
  std::string key_prefix = "/aemc/";
  /// Fixed number of shards plants are hashed to (ShardOf), 1..65536; the same on all instances.
  int shards = 64;
  /// Lease TTL asked of etcd, 1..3600 s; etcd may grant more (its minimum, 2 s by default),
  /// and the granted TTL is what the instance uses. Keep-alive every granted TTL / 3.
  std::int64_t lease_ttl_s = 2;
  /// MayPublish() ends this long before the lease could expire: the publish deadline is
  /// (send time of the last keep-alive that succeeded) + TTL - margin. It covers a clock on
  /// etcd's leader running faster than ours and a command's time on the wire. >= 0, and
  /// margin + request timeout < 2/3 TTL so that a healthy instance never drops between renewals.
  double publish_margin_s = 0.5;
  /// Per etcd call and endpoint (connect + request + reply), 10..60000 ms.
  int request_timeout_ms = 500;
  /// How often Step() reads the members and shards from etcd, 10 ms .. TTL.
  int poll_interval_ms = 200;

  /// @throws std::invalid_argument "cluster.<field> = <value>: <rule>" for the first bad field.
  void Validate() const;
};

}  // namespace aemc::cluster
