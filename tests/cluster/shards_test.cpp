// The shard hash (FNV-1a test vectors) and the fair share rule.
#include "aemc/cluster/shards.h"

#include <gtest/gtest.h>

#include <numeric>

namespace aemc::cluster {
namespace {

TEST(Shards, Fnv1a64MatchesPublishedVectors) {
  // From the FNV reference test suite (draft-eastlake-fnv, test vectors for FNV-1a 64-bit).
  EXPECT_EQ(Fnv1a64(""), 0xcbf29ce484222325ULL);
  EXPECT_EQ(Fnv1a64("a"), 0xaf63dc4c8601ec8cULL);
  EXPECT_EQ(Fnv1a64("foobar"), 0x85944171f73967e8ULL);
}

TEST(Shards, ShardOfIsTheHashModuloShards) {
  EXPECT_EQ(ShardOf("foobar", 64), static_cast<int>(0x85944171f73967e8ULL % 64));
  EXPECT_EQ(ShardOf("a", 1), 0);
  for (int i = 0; i < 200; ++i) {
    const int s = ShardOf("plant-" + std::to_string(i), 7);
    EXPECT_GE(s, 0);
    EXPECT_LT(s, 7);
  }
}

TEST(Shards, FairShareAddsUpAndDiffersByAtMostOne) {
  const std::vector<std::string> members = {"c", "a", "b"};
  for (int shards : {1, 2, 3, 10, 32, 64, 65536}) {
    int total = 0;
    int lo = shards, hi = 0;
    for (const auto& m : members) {
      const int q = FairShare(shards, members, m);
      total += q;
      lo = std::min(lo, q);
      hi = std::max(hi, q);
    }
    EXPECT_EQ(total, shards) << shards;
    EXPECT_LE(hi - lo, 1) << shards;
  }
  // 32 over 3: 32 = 3 * 10 + 2, so the two first ids in byte order get 11.
  EXPECT_EQ(FairShare(32, members, "a"), 11);
  EXPECT_EQ(FairShare(32, members, "b"), 11);
  EXPECT_EQ(FairShare(32, members, "c"), 10);
  EXPECT_EQ(FairShare(32, members, "d"), 0);
  EXPECT_EQ(FairShare(32, {"a"}, "a"), 32);
}

}  // namespace
}  // namespace aemc::cluster
