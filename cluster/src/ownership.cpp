// Ownership: lease upkeep, the poll that reconciles with etcd, and the balancing rule.
#include "aemc/cluster/ownership.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>

#include "aemc/cluster/etcd_client.h"
#include "aemc/cluster/shards.h"

namespace aemc::cluster {

const char* ToString(ShardEvent::Reason reason) {
  switch (reason) {
    case ShardEvent::Reason::kClaimed:
      return "claimed";
    case ShardEvent::Reason::kAdopted:
      return "adopted";
    case ShardEvent::Reason::kRebalance:
      return "rebalance";
    case ShardEvent::Reason::kLeaseLost:
      return "lease lost";
    case ShardEvent::Reason::kTakenOver:
      return "taken over";
    case ShardEvent::Reason::kStopped:
      return "stopped";
  }
  return "?";
}

namespace {

using Kind = ShardEvent::Kind;
using Reason = ShardEvent::Reason;

std::chrono::milliseconds Ms(int ms) { return std::chrono::milliseconds(ms); }

std::chrono::steady_clock::duration Seconds(double s) {
  return std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(s));
}

EtcdOptions ClientOptions(const OwnershipConfig& c) {
  EtcdOptions o;
  o.endpoints = c.etcd_endpoints;
  o.request_timeout = Ms(c.request_timeout_ms);
  o.connect_timeout = Ms(std::max(10, c.request_timeout_ms / 2));
  return o;
}

}  // namespace

Ownership::Ownership(OwnershipConfig config, Listener listener)
    : config_((config.Validate(), std::move(config))),
      listener_(std::move(listener)),
      etcd_(std::make_unique<EtcdClient>(ClientOptions(config_))) {}

Ownership::~Ownership() = default;

std::string Ownership::ShardKey(int shard) const {
  char digits[16];
  std::snprintf(digits, sizeof(digits), "%05d", shard);
  return config_.key_prefix + "shards/" + digits;
}

std::string Ownership::MemberKey(const std::string& instance_id) const {
  return config_.key_prefix + "members/" + instance_id;
}

bool Ownership::MayPublish(Clock::time_point now) const {
  return lease_id_ != 0 && now < deadline_;
}

bool Ownership::Owns(int shard, Clock::time_point now) const {
  return MayPublish(now) && owned_.count(shard) != 0;
}

std::vector<int> Ownership::OwnedShards() const {
  std::vector<int> out;
  for (const auto& [shard, epoch] : owned_) out.push_back(shard);
  return out;
}

std::int64_t Ownership::Epoch(int shard) const {
  const auto it = owned_.find(shard);
  return it == owned_.end() ? 0 : it->second;
}

void Ownership::Error(const std::string& what) {
  // One log line per outage (the first error after a successful poll), not one per call; the
  // rest is in last_error() and the counters.
  if (!failing_) spdlog::warn("cluster {}: {}", config_.instance_id, what);
  failing_ = true;
  last_error_ = what;
}

void Ownership::Emit(std::vector<ShardEvent>* events, ShardEvent e) {
  events->push_back(e);
  if (listener_) listener_(e);
}

void Ownership::LoseAll(Reason reason, std::vector<ShardEvent>* events) {
  const auto owned = std::move(owned_);
  owned_.clear();
  releasing_.clear();
  for (const auto& [shard, epoch] : owned) Emit(events, {Kind::kReleased, reason, shard, epoch});
}

std::vector<ShardEvent> Ownership::Step(Clock::time_point now) {
  std::vector<ShardEvent> events;
  if (stopped_) return events;
  if (lease_id_ == 0) {
    if (now < next_keepalive_ || !AcquireLease(now)) return events;
  } else if (now >= next_keepalive_) {
    KeepAlive(now, &events);
  }
  if (lease_id_ != 0 && now >= next_poll_) {
    next_poll_ = now + Ms(config_.poll_interval_ms);
    Poll(now, &events);
  }
  return events;
}

std::vector<ShardEvent> Ownership::Stop(Clock::time_point) {
  std::vector<ShardEvent> events;
  if (stopped_) return events;
  stopped_ = true;
  LoseAll(Reason::kStopped, &events);
  if (lease_id_ != 0) {
    // Revoking deletes the member key and every shard key bound to the lease in one step;
    // if it fails they expire with the lease.
    const auto r = etcd_->RevokeLease(lease_id_);
    if (!r.ok()) Error(r.error);
  }
  lease_id_ = 0;
  deadline_ = {};
  return events;
}

bool Ownership::AcquireLease(Clock::time_point now) {
  const auto r = etcd_->GrantLease(config_.lease_ttl_s);
  if (!r.ok()) {
    ++counters_.lease_grant_failures;
    Error(r.error);
    next_keepalive_ = now + Ms(config_.poll_interval_ms);
    return false;
  }
  ++counters_.lease_grants;
  lease_id_ = r->id;
  ttl_s_ = r->ttl_s;
  // etcd starts the lease when it handles the grant, which is after `now`.
  deadline_ = now + Seconds(static_cast<double>(ttl_s_) - config_.publish_margin_s);
  next_keepalive_ = now + Seconds(static_cast<double>(ttl_s_) / 3);
  next_poll_ = now;
  spdlog::info("cluster {}: lease {} granted, TTL {} s", config_.instance_id, lease_id_, ttl_s_);
  return true;
}

void Ownership::KeepAlive(Clock::time_point now, std::vector<ShardEvent>* events) {
  const auto r = etcd_->KeepAlive(lease_id_);
  if (!r.ok()) {
    ++counters_.keepalive_failures;
    Error(r.error);
    // Retry soon; the deadline of the last success stands.
    next_keepalive_ = now + std::min<Clock::duration>(Ms(config_.poll_interval_ms),
                                                      Seconds(static_cast<double>(ttl_s_) / 3));
    return;
  }
  if (*r <= 0) {
    ++counters_.leases_lost;
    Error("lease " + std::to_string(lease_id_) + " is gone from etcd (expired or revoked)");
    spdlog::warn("cluster {}: lease {} lost, releasing {} shards", config_.instance_id, lease_id_,
                 owned_.size());
    lease_id_ = 0;
    deadline_ = {};
    LoseAll(Reason::kLeaseLost, events);
    next_keepalive_ = now;
    AcquireLease(now);
    return;
  }
  ++counters_.keepalives;
  ttl_s_ = *r;
  // etcd renews from when it handles the request, which is after `now` (the send time).
  deadline_ = now + Seconds(static_cast<double>(ttl_s_) - config_.publish_margin_s);
  next_keepalive_ = now + Seconds(static_cast<double>(ttl_s_) / 3);
}

void Ownership::Poll(Clock::time_point now, std::vector<ShardEvent>* events) {
  ++counters_.polls;
  const std::string member_prefix = MemberKey("");
  const std::string shard_prefix = config_.key_prefix + "shards/";
  const auto members = etcd_->RangePrefix(member_prefix);
  const auto shards = members.ok() ? etcd_->RangePrefix(shard_prefix) : members;
  if (!members.ok() || !shards.ok()) {
    ++counters_.poll_failures;
    Error(members.ok() ? shards.error : members.error);
    return;
  }

  // The shard keys as etcd has them.
  std::map<int, KeyValue> held;
  for (const KeyValue& kv : shards->kvs) {
    const std::string digits = kv.key.substr(shard_prefix.size());
    const bool number = digits.size() == 5 && std::all_of(digits.begin(), digits.end(), [](char c) {
                          return c >= '0' && c <= '9';
                        });
    const int shard = number ? std::stoi(digits) : -1;
    if (shard < 0 || shard >= config_.shards) {
      ++counters_.foreign_keys;
      continue;
    }
    held[shard] = kv;
  }

  // Reconcile: etcd is the truth. A shard we think we hold whose key is gone or belongs to
  // another claim is no longer ours; a key bound to our lease that we do not know (a claim
  // whose reply was lost) is adopted, unless we gave it up and its delete has not gone through.
  for (auto it = owned_.begin(); it != owned_.end();) {
    const auto h = held.find(it->first);
    if (h == held.end() || h->second.lease != lease_id_ ||
        h->second.create_revision != it->second) {
      const ShardEvent e{Kind::kReleased, Reason::kTakenOver, it->first, it->second};
      it = owned_.erase(it);
      Emit(events, e);
    } else {
      ++it;
    }
  }
  for (auto it = releasing_.begin(); it != releasing_.end();) {
    const auto h = held.find(it->first);
    if (h == held.end() || h->second.create_revision != it->second) {
      it = releasing_.erase(it);
      continue;
    }
    const auto del = etcd_->DeleteIfCreated(ShardKey(it->first), it->second);
    if (del.ok()) {
      held.erase(h);
      it = releasing_.erase(it);
    } else {
      ++counters_.release_failures;
      Error(del.error);
      ++it;
    }
  }
  for (const auto& [shard, kv] : held) {
    if (kv.lease == lease_id_ && owned_.count(shard) == 0 && releasing_.count(shard) == 0) {
      owned_[shard] = kv.create_revision;
      Emit(events, {Kind::kAcquired, Reason::kAdopted, shard, kv.create_revision});
    }
  }

  // Membership: our own key, bound to our lease.
  std::vector<std::string> ids;
  bool registered = false;
  std::int64_t other_lease = 0;
  for (const KeyValue& kv : members->kvs) {
    const std::string id = kv.key.substr(member_prefix.size());
    if (id == config_.instance_id) {
      if (kv.lease == lease_id_) {
        registered = true;
      } else {
        other_lease = kv.lease;
      }
    }
    ids.push_back(id);
  }
  if (!registered) {
    if (other_lease != 0) {
      ++counters_.duplicate_id;
      Error("member key " + MemberKey(config_.instance_id) + " is held by lease " +
            std::to_string(other_lease) + ", not ours (" + std::to_string(lease_id_) +
            "): another live instance with this instance_id, or this one before a restart; "
            "claiming nothing until it expires");
      members_ = ids;
      return;
    }
    const auto put =
        etcd_->PutIfAbsent(MemberKey(config_.instance_id), config_.instance_id, lease_id_);
    if (!put.ok()) {
      Error(put.error);
      return;
    }
    if (!put->succeeded) return;  // raced with a namesake; seen at the next poll
    ids.push_back(config_.instance_id);
  }
  std::sort(ids.begin(), ids.end());
  members_ = ids;
  if (failing_) spdlog::info("cluster {}: etcd answers again", config_.instance_id);
  failing_ = false;
  last_error_.clear();

  // Balance toward the fair share; no claim or release while the lease may be expiring.
  if (!MayPublish(now)) return;
  const std::size_t quota =
      static_cast<std::size_t>(FairShare(config_.shards, ids, config_.instance_id));
  while (owned_.size() > quota) {
    const auto last = std::prev(owned_.end());
    const ShardEvent e{Kind::kReleased, Reason::kRebalance, last->first, last->second};
    owned_.erase(last);
    ++counters_.releases;
    Emit(events, e);  // the caller stops publishing before the key goes
    const auto del = etcd_->DeleteIfCreated(ShardKey(e.shard), e.epoch);
    if (!del.ok()) {
      ++counters_.release_failures;
      releasing_[e.shard] = e.epoch;
      Error(del.error);
    }
  }
  if (owned_.size() >= quota) return;
  // Free shards, from an offset that differs per instance so that two claimers rarely collide.
  const int offset =
      static_cast<int>(Fnv1a64(config_.instance_id) % static_cast<std::uint64_t>(config_.shards));
  for (int k = 0; k < config_.shards && owned_.size() < quota; ++k) {
    const int shard = (offset + k) % config_.shards;
    if (held.count(shard) != 0 || releasing_.count(shard) != 0) continue;
    const auto claim = etcd_->PutIfAbsent(ShardKey(shard), config_.instance_id, lease_id_);
    if (!claim.ok()) {
      ++counters_.claim_failures;
      Error(claim.error);
      return;
    }
    if (!claim->succeeded) {
      ++counters_.claim_conflicts;
      continue;
    }
    ++counters_.claims;
    owned_[shard] = claim->revision;
    Emit(events, {Kind::kAcquired, Reason::kClaimed, shard, claim->revision});
  }
}

}  // namespace aemc::cluster
