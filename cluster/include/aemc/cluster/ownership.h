// Shard ownership for one instance: a lease, a member key, shard claims by transaction, the
// fair-share balancing rule and the publish deadline (design: docs/cluster.md).
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "aemc/cluster/config.h"

namespace aemc::cluster {

class EtcdClient;

struct ShardEvent {
  enum class Kind { kAcquired, kReleased };
  enum class Reason {
    kClaimed,    ///< acquired: this instance's claim transaction created the shard key
    kAdopted,    ///< acquired: etcd holds a key bound to our lease we did not know (lost reply)
    kRebalance,  ///< released: above the fair share, given up for another instance
    kLeaseLost,  ///< released: etcd no longer knows our lease (expired while we were away)
    kTakenOver,  ///< released: etcd shows the key gone or created by another claim
    kStopped,    ///< released: Stop()
  };
  Kind kind;
  Reason reason;
  int shard;
  /// The create_revision of the claim's key: unique per claim and strictly increasing over the
  /// successive owners of a shard, so usable as a fencing epoch.
  std::int64_t epoch;
};

const char* ToString(ShardEvent::Reason reason);

/// Runtime counters (etcd trouble is runtime input: counted, never thrown).
struct OwnershipCounters {
  std::uint64_t lease_grants = 0;
  std::uint64_t lease_grant_failures = 0;  ///< etcd unreachable or refusing; retried each poll
  std::uint64_t keepalives = 0;
  std::uint64_t keepalive_failures = 0;
  std::uint64_t leases_lost = 0;
  std::uint64_t polls = 0;
  std::uint64_t poll_failures = 0;
  std::uint64_t claims = 0;
  std::uint64_t claim_conflicts = 0;  ///< another instance created the key first
  std::uint64_t claim_failures = 0;   ///< etcd error during a claim
  std::uint64_t releases = 0;
  std::uint64_t release_failures = 0;  ///< the delete failed; retried at the next poll
  std::uint64_t duplicate_id = 0;      ///< our member key is held by another lease
  std::uint64_t foreign_keys = 0;      ///< keys under <prefix>shards/ that are not shard keys
};

/// Single-threaded and driven by the caller: Step(now) does all the work (blocking etcd calls,
/// each bounded by request_timeout_ms per endpoint) and must be called often, at least every
/// poll_interval_ms; `now` is read from std::chrono::steady_clock just before the call (it is
/// taken as the send time of the keep-alive the step sends, which is then conservative).
/// All other methods are cheap and do no I/O. Not thread-safe: one thread per instance.
class Ownership {
 public:
  using Clock = std::chrono::steady_clock;
  using Listener = std::function<void(const ShardEvent&)>;

  /// Validates the config (std::invalid_argument naming the field); connects to nothing yet.
  /// `listener`, if set, is called from Step()/Stop() at the moment of each event: for a
  /// release before the shard key is deleted (so the caller has stopped publishing before
  /// another instance can claim it), for an acquisition after the claim committed.
  explicit Ownership(OwnershipConfig config, Listener listener = {});
  ~Ownership();
  Ownership(const Ownership&) = delete;
  Ownership& operator=(const Ownership&) = delete;

  /// Grants a lease if there is none, keeps it alive every TTL/3, and every poll_interval_ms
  /// reads members and shards, registers this instance, reconciles its view with etcd and
  /// claims or releases shards toward its fair share. Returns the events of this step.
  std::vector<ShardEvent> Step(Clock::time_point now);
  /// Graceful stop: releases every shard (events), then revokes the lease, which deletes the
  /// member key and the shard keys at once. Step() does nothing afterwards.
  std::vector<ShardEvent> Stop(Clock::time_point now);

  /// True while the lease cannot have expired: now < publish_deadline().
  bool MayPublish(Clock::time_point now) const;
  /// True if this instance holds `shard` and MayPublish(now): the test before publishing a
  /// command for a plant of that shard.
  bool Owns(int shard, Clock::time_point now) const;
  /// The shards this instance holds, whatever the deadline, ascending.
  std::vector<int> OwnedShards() const;
  /// The epoch of a held shard, 0 if not held.
  std::int64_t Epoch(int shard) const;
  /// (send time of the last successful keep-alive or grant) + granted TTL - publish_margin_s;
  /// Clock::time_point{} without a lease.
  Clock::time_point publish_deadline() const { return deadline_; }
  std::int64_t lease_id() const { return lease_id_; }
  std::int64_t granted_ttl_s() const { return ttl_s_; }
  /// The live instances seen at the last poll, sorted.
  const std::vector<std::string>& members() const { return members_; }
  const OwnershipCounters& counters() const { return counters_; }
  /// The last etcd error, cleared by the next poll that completes.
  const std::string& last_error() const { return last_error_; }
  const OwnershipConfig& config() const { return config_; }

  /// "<key_prefix>shards/<shard, 5 digits>".
  std::string ShardKey(int shard) const;
  /// "<key_prefix>members/<instance_id>".
  std::string MemberKey(const std::string& instance_id) const;

 private:
  bool AcquireLease(Clock::time_point now);
  void KeepAlive(Clock::time_point now, std::vector<ShardEvent>* events);
  void Poll(Clock::time_point now, std::vector<ShardEvent>* events);
  void Emit(std::vector<ShardEvent>* events, ShardEvent e);
  void LoseAll(ShardEvent::Reason reason, std::vector<ShardEvent>* events);
  void Error(const std::string& what);

  OwnershipConfig config_;
  Listener listener_;
  std::unique_ptr<EtcdClient> etcd_;
  std::int64_t lease_id_ = 0;
  std::int64_t ttl_s_ = 0;
  Clock::time_point deadline_{};
  Clock::time_point next_keepalive_{};
  Clock::time_point next_poll_{};
  std::map<int, std::int64_t> owned_;      ///< shard -> epoch
  std::map<int, std::int64_t> releasing_;  ///< released by us, key maybe still in etcd
  std::vector<std::string> members_;
  OwnershipCounters counters_;
  std::string last_error_;
  bool stopped_ = false;
  bool failing_ = false;  ///< an error since the last complete poll (logged once)
};

}  // namespace aemc::cluster
