// ServerLoop::Snapshot() and Restore(): a server that dies and is replaced by one warmed from
// its checkpoint continues control without a new transient; a cold replacement does not.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <optional>

#include "aemc/loop/server_loop.h"
#include "loop_test_util.h"

namespace aemc::loop {
namespace {

using testing::ClosedLoop;
using testing::MassLoopConfig;
using testing::PositionTarget;

constexpr std::int64_t kKillUs = 15'000'000;     // the first server dies
constexpr std::int64_t kRestartUs = 15'500'000;  // its successor starts
constexpr std::int64_t kEndUs = 30'000'000;

// Max |p - p_uninterrupted| after the restart (sampled every 40 ms), and the loop itself.
struct HandOver {
  double max_dev = 0.0;
  std::uint64_t restored = 0;
  bool suspect_after_restore = false;
  std::int64_t seeded_offset_us = 0;
  std::uint64_t first_seq_after = 0;
};

HandOver RunHandOver(bool warm) {
  const LoopConfig cfg = MassLoopConfig();
  ClosedLoop ref(cfg), x(cfg);
  ref.server.SetTarget(PositionTarget(5.0), 0);
  x.server.SetTarget(PositionTarget(5.0), 0);
  ref.RunUntil(kKillUs);
  x.RunUntil(kKillUs);
  EXPECT_TRUE(x.server.delay().learned());
  const LoopCheckpoint cp = x.server.Snapshot();  // the newest one it published
  // The successor: numbers its commands above (a later wall clock), gets the retained target.
  x.server = ServerLoop(cfg, 1'000'000);
  x.server.SetTarget(PositionTarget(5.0), kRestartUs);
  HandOver h;
  std::optional<LoopCheckpoint> pending;
  if (warm) pending = cp;
  x.before_server = [&](const Measurement& m, std::int64_t t) {
    if (t < kRestartUs) return false;
    if (pending) {
      const control::RestoreResult r = x.server.Restore(*pending, m, t);
      EXPECT_TRUE(r.ok()) << r.field << ": " << r.detail;
      h.restored += r.ok() ? 1 : 0;
      h.suspect_after_restore = x.server.delay().suspect();
      h.seeded_offset_us = x.server.delay().offset_down_us();
      pending.reset();
    }
    return true;
  };
  const std::size_t sent_before = x.sent.size();
  for (std::int64_t t = kRestartUs; t <= kEndUs; t += 40'000) {
    ref.RunUntil(t);
    x.RunUntil(t);
    h.max_dev = std::max(h.max_dev, std::abs(x.plant.position() - ref.plant.position()));
  }
  if (x.sent.size() > sent_before) h.first_seq_after = x.sent[sent_before].seq;
  EXPECT_NEAR(x.plant.position(), 5.0, 0.05);  // both end on the target
  return h;
}

// Table II delays (0.4 s up, 0.43 s down), 300 ms validity: the plant falls back to its safe
// command during the 0.5 s outage either way. The warm successor continues from the estimate
// and the reference of the checkpoint; the cold one starts at rest on the first sample with no
// velocity, no disturbance estimate and no delay, and re-plans the reference from there.
TEST(HandOver, WarmSuccessorShowsNoNewTransientColdOneDoes) {
  const HandOver warm = RunHandOver(true);
  const HandOver cold = RunHandOver(false);
  EXPECT_EQ(warm.restored, 1u);
  EXPECT_TRUE(warm.suspect_after_restore);  // seeded, re-checked on this server's own clock
  EXPECT_GE(warm.first_seq_after, 1'000'000u);
  // Same clock here (the test's server time), so the seeded offset is the learned one to
  // within the uplink's jitter (none): plant clock = server time - 3 s, downlink 0.43 s.
  EXPECT_NEAR(static_cast<double>(warm.seeded_offset_us), -3'000'000.0 + 430'000.0, 1.0);
  printf("max |p - p_uninterrupted| after the hand-over: warm %.4f m, cold %.4f m\n", warm.max_dev,
         cold.max_dev);
  EXPECT_LT(warm.max_dev, 0.25 * cold.max_dev);
}

// The delay offset travels as the clock-free round trip (offset + uplink lag) and is turned
// into the successor's offset through the first sample's lag on the successor's clock.
TEST(HandOver, OffsetIsConvertedToTheSuccessorsClock) {
  const LoopConfig cfg = MassLoopConfig();
  ClosedLoop a(cfg);
  a.server.SetTarget(PositionTarget(1.0), 0);
  a.RunUntil(5'000'000);
  LoopCheckpoint cp = a.server.Snapshot();
  ASSERT_TRUE(cp.delay_known);
  cp.offset_down_us = -1000;  // sender's clock: plant = sender - 1000 us + downlink
  cp.uplink_min_us = 1500;    // round trip 500 us
  ServerLoop b(cfg, 1);
  Measurement m;
  m.seq = cp.meas_seq + 1;
  m.t_us = cp.unit.history.back().t_us + 40'000;
  m.y = control::VecY::Constant(1, 0.0);
  const std::int64_t recv = 7'000'000;  // successor's clock: lag = recv - t_us
  ASSERT_TRUE(b.Restore(cp, m, recv).ok());
  EXPECT_EQ(b.delay().offset_down_us(), 500 - (recv - m.t_us));
  EXPECT_TRUE(b.delay().suspect());
  EXPECT_EQ(b.delay().ApplyAt(recv, 0), 0);  // on arrival until its own samples confirm it
  EXPECT_GE(b.next_command_seq(), cp.next_seq);
}

TEST(HandOver, RefusedCheckpointLeavesTheLoopUntouched) {
  const LoopConfig cfg = MassLoopConfig();
  ClosedLoop a(cfg);
  a.RunUntil(3'000'000);
  const LoopCheckpoint good = a.server.Snapshot();
  ServerLoop b(cfg, 5);
  Measurement m;
  m.seq = good.meas_seq + 1;
  m.t_us = good.unit.history.back().t_us + 40'000;
  m.y = control::VecY::Constant(1, 0.0);
  LoopCheckpoint bad = good;
  bad.delay_known = true;
  bad.offset_down_us = -10'000;
  bad.uplink_min_us = 5'000;  // a negative round trip
  control::RestoreResult r = b.Restore(bad, m, 1'000'000);
  EXPECT_EQ(r.error, control::RestoreError::kOutOfRange);
  EXPECT_EQ(r.field, "delay.offset_us");
  bad = good;
  bad.unit.history.back().state.x(0) = std::nan("");
  r = b.Restore(bad, m, 1'000'000);
  EXPECT_EQ(r.error, control::RestoreError::kNonFinite);
  EXPECT_EQ(r.field, "history[1].x");
  m.t_us = good.unit.history.back().t_us - 1;  // the plant clock restarted
  r = b.Restore(good, m, 1'000'000);
  EXPECT_EQ(r.error, control::RestoreError::kFuture);
  EXPECT_FALSE(b.unit().initialized());
  EXPECT_EQ(b.next_command_seq(), 5u);
  EXPECT_FALSE(b.delay().learned());
}

}  // namespace
}  // namespace aemc::loop
