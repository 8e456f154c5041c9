// ServerLoop::Snapshot() and Restore(): a server that dies and is replaced by one warmed from
// its checkpoint continues control without a new transient; a cold replacement does not.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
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

// A kill -9 take-over as the cluster has it: the successor starts 2 s after the owner died,
// from the owner's newest retained checkpoint, taken `age_us` before the death (checkpoints at
// 5 Hz: up to 0.2 s, during which the owner went on commanding). The plant is noise-free and
// exactly the model, so the successor's a priori estimate at its first sample after the gap is
// exact if, and only if, its command history models what the plant applied over the gap: the
// dead owner's last command and its horizon, the end-of-horizon rule, the safe command.
struct GapModel {
  double dp = 0.0;  // estimate - true position at the successor's first sample [m]
  double dv = 0.0;  // estimate - true velocity [m/s]
};

GapModel RunGap(std::int64_t age_us, std::int64_t valid_us, int horizon_steps) {
  LoopConfig cfg = MassLoopConfig();
  cfg.command.valid_us = valid_us;
  cfg.command.horizon_steps = horizon_steps;
  cfg.controller.interval.max_interval_s = 5.0;
  ClosedLoop x(cfg);
  std::map<std::uint64_t, std::pair<double, double>> truth;  // sample seq -> (p, v)
  x.tamper = [&](Measurement* m) {
    m->y(0) = x.plant.position();  // exact at the stamp (the plant was advanced to it)
    truth[m->seq] = {x.plant.position(), x.plant.velocity()};
  };
  x.server.SetTarget(PositionTarget(5.0), 0);
  constexpr std::int64_t kDeath = 11'500'000;  // braking towards the target
  x.RunUntil(kDeath - age_us);
  const LoopCheckpoint cp = x.server.Snapshot();
  x.RunUntil(kDeath);
  x.server = ServerLoop(cfg, 1'000'000);
  x.server.SetTarget(PositionTarget(5.0), kDeath + 2'000'000);
  GapModel g;
  bool restored = false;
  x.before_server = [&](const Measurement& m, std::int64_t t) {
    if (t < kDeath + 2'000'000) return false;
    if (!restored) {
      const control::RestoreResult r = x.server.Restore(cp, m, t);
      EXPECT_TRUE(r.ok()) << r.field << ": " << r.detail;
      restored = true;
    }
    return true;
  };
  bool first = true;
  x.on_result = [&](const MeasResult& r) {
    if (!first || !restored) return;
    first = false;
    EXPECT_TRUE(r.accepted());
    const control::VecX e = x.server.unit().estimate();
    const auto it = truth.find(x.server.newest_seq());
    g.dp = e(0) - it->second.first;
    g.dv = e(1) - it->second.second;
  };
  x.RunUntil(kDeath + 3'000'000);
  EXPECT_FALSE(first);
  return g;
}

// With a checkpoint of the instant of death the successor's model of the gap is exact, for the
// shipped command settings (1 s validity, 10-step horizon: horizon, ramp, safe command, the
// validity's end) and for a validity and horizon covering the gap (3 s, 32 steps: horizon, ramp,
// still in force). What it cannot model are the commands the dead owner sent after its last
// checkpoint (up to 1 / rate_hz of them): with the shipped settings, 0.2 s of them leave the
// successor 0.04 m/s off in velocity here (the plant was braking at about 10 N, and took the
// safe command 0.2 s later than the successor thinks); a horizon covering the gap predicts
// them (noise-free here, so almost exactly) and leaves a tenth of that.
TEST(HandOver, SuccessorModelsTheGapOfAKillTakeOver) {
  for (const auto& [valid_us, horizon] :
       {std::pair<std::int64_t, int>{1'000'000, 10}, std::pair<std::int64_t, int>{3'000'000, 32}}) {
    const GapModel g = RunGap(0, valid_us, horizon);
    EXPECT_LT(std::abs(g.dp), 1e-6) << valid_us << " us, " << horizon << " steps";
    EXPECT_LT(std::abs(g.dv), 1e-6) << valid_us << " us, " << horizon << " steps";
  }
  const GapModel shipped = RunGap(200'000, 1'000'000, 10);
  const GapModel covering = RunGap(200'000, 3'000'000, 32);
  printf(
      "checkpoint 0.2 s before the death: velocity off by %.4f m/s (1 s, 10 steps), "
      "%.4f m/s (3 s, 32 steps)\n",
      shipped.dv, covering.dv);
  EXPECT_GT(std::abs(shipped.dv), 0.02);  // the unseen commands' impulse / mass
  EXPECT_LT(std::abs(covering.dv), 0.25 * std::abs(shipped.dv));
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
