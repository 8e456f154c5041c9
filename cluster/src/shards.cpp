// FNV-1a shard hash and the rank-based fair share.
#include "aemc/cluster/shards.h"

#include <algorithm>

namespace aemc::cluster {

std::uint64_t Fnv1a64(std::string_view bytes) {
  std::uint64_t h = 0xcbf29ce484222325ULL;
  for (const char c : bytes) {
    h ^= static_cast<std::uint8_t>(c);
    h *= 0x100000001b3ULL;
  }
  return h;
}

int ShardOf(std::string_view plant_id, int shards) {
  return static_cast<int>(Fnv1a64(plant_id) % static_cast<std::uint64_t>(shards));
}

int FairShare(int shards, const std::vector<std::string>& members, const std::string& instance_id) {
  std::vector<std::string> sorted = members;
  std::sort(sorted.begin(), sorted.end());
  const auto it = std::find(sorted.begin(), sorted.end(), instance_id);
  if (it == sorted.end()) return 0;
  const int n = static_cast<int>(sorted.size());
  const int rank = static_cast<int>(it - sorted.begin());
  return shards / n + (rank < shards % n ? 1 : 0);
}

}  // namespace aemc::cluster
