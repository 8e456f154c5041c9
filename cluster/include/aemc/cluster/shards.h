// Plants to shards (a stable hash) and the fair share of shards per live instance.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace aemc::cluster {

/// 64-bit FNV-1a of `bytes` (offset basis 0xcbf29ce484222325, prime 0x100000001b3): stable
/// across processes, machines, compilers and releases, unlike std::hash.
std::uint64_t Fnv1a64(std::string_view bytes);

/// The shard of plant `plant_id`: Fnv1a64(plant_id) mod `shards`, in [0, shards).
/// Changing `shards` remaps plants, so it is fixed for the life of a deployment.
/// @pre shards >= 1.
int ShardOf(std::string_view plant_id, int shards);

/// How many of `shards` shards the instance `instance_id` should own when `members` (the live
/// instance ids, any order, no duplicates) share them: with the ids sorted bytewise and
/// rank r of `instance_id` among them, floor(shards / N) + (r < shards mod N ? 1 : 0), so the
/// quotas of all members add up to `shards` and differ by at most one. 0 if `instance_id` is
/// not in `members`.
int FairShare(int shards, const std::vector<std::string>& members, const std::string& instance_id);

}  // namespace aemc::cluster
