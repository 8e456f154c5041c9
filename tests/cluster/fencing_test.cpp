// Epoch seqs (the fencing rule a plant's "seq above every seq accepted" enforces) and the
// lock-free ownership view.
#include "aemc/cluster/fencing.h"

#include <gtest/gtest.h>

namespace aemc::cluster {
namespace {

TEST(Fencing, FirstSeqPutsTheEpochAboveTheBaseInTheHighBits) {
  // (1 + 4096) << 40 | 1 = 4097 * 1099511627776 + 1.
  EXPECT_EQ(FirstSeqOfEpoch(1).value(), 4097ULL * 1099511627776ULL + 1);
  EXPECT_EQ(EpochOfSeq(FirstSeqOfEpoch(1).value()), 1);
  EXPECT_EQ(EpochOfSeq(FirstSeqOfEpoch(123456).value() + kSeqsPerEpoch - 1), 123456);
  EXPECT_FALSE(FirstSeqOfEpoch(0).has_value());
  EXPECT_FALSE(FirstSeqOfEpoch(-5).has_value());
  EXPECT_FALSE(FirstSeqOfEpoch(kMaxSeqEpoch + 1).has_value());
  // The largest epoch still gives seqs below 2^63, through its last seq.
  EXPECT_LT(FirstSeqOfEpoch(kMaxSeqEpoch).value() + kSeqsPerEpoch - 1, 1ULL << 63);
}

TEST(Fencing, EverySeqOfAnEpochIsBelowEverySeqOfALaterOne) {
  for (std::int64_t e : {1LL, 2LL, 1000LL, 8000000LL}) {
    const std::uint64_t last_of_e = FirstSeqOfEpoch(e).value() + kSeqsPerEpoch - 1;
    EXPECT_LT(last_of_e, FirstSeqOfEpoch(e + 1).value()) << e;
  }
}

TEST(Fencing, ClusterSeqsAreAboveSingleInstanceSeqs) {
  // A single aemc-server numbers from the wall clock in us since 1970 (CommandSeqBaseNow):
  // 2100-01-01 is 4102444800 s after 1970, below the first cluster seq.
  EXPECT_LT(4102444800ULL * 1000000ULL, FirstSeqOfEpoch(1).value());
  EXPECT_EQ(EpochOfSeq(4102444800ULL * 1000000ULL), 0);
}

TEST(Fencing, ViewOwnsOnlyHeldShardsBeforeTheDeadline) {
  using Clock = OwnershipView::Clock;
  OwnershipView v(4);
  const Clock::time_point t0 = Clock::now();
  EXPECT_FALSE(v.MayPublish(t0));
  v.Set(2, 17);
  EXPECT_FALSE(v.Owns(2, t0));  // no deadline yet
  v.SetDeadline(t0 + std::chrono::seconds(1));
  EXPECT_TRUE(v.Owns(2, t0));
  EXPECT_FALSE(v.Owns(1, t0));
  EXPECT_FALSE(v.Owns(2, t0 + std::chrono::seconds(1)));
  EXPECT_FALSE(v.Owns(7, t0));  // out of range
  EXPECT_EQ(v.Epoch(2), 17);
  EXPECT_EQ(v.held(), 1);
  v.Clear(2);
  EXPECT_FALSE(v.Owns(2, t0));
  EXPECT_EQ(v.held(), 0);
  v.SetDeadline(Clock::time_point{});
  EXPECT_FALSE(v.MayPublish(t0));
}

}  // namespace
}  // namespace aemc::cluster
