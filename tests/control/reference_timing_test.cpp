// Reference generator limits and continuity; interval guards; counter unwrap across wraps.
#include <gtest/gtest.h>

#include <cmath>

#include "aemc/control/reference.h"
#include "aemc/control/timing.h"

namespace aemc::control {
namespace {

// Samples the profile every millisecond and checks the limits, continuity (finite
// differences against the sampled velocity/acceleration) and arrival.
void CheckProfile(const ReferenceGenerator& g, std::int64_t t0, std::int64_t t1,
                  const ReferenceLimits& lim) {
  ReferenceSample prev = g.At(t0);
  for (std::int64_t t = t0 + 1000; t <= t1; t += 1000) {
    const ReferenceSample s = g.At(t);
    EXPECT_LE(std::abs(s.v), lim.v_max + 1e-9) << t;
    EXPECT_LE(std::abs(s.a), lim.a_max + 1e-12) << t;
    // |dp| <= v_max dt, |dv| <= a_max dt: position and velocity continuous.
    EXPECT_LE(std::abs(s.p - prev.p), lim.v_max * 1e-3 + 1e-9) << t;
    EXPECT_LE(std::abs(s.v - prev.v), lim.a_max * 1e-3 + 1e-9) << t;
    prev = s;
  }
}

TEST(Reference, TrapezoidReachesTargetWithinLimits) {
  const ReferenceLimits lim{0.5, 0.25};
  ReferenceGenerator g(lim);
  g.Reset(0, 0.0);
  ASSERT_TRUE(g.SetTarget(0, 2.0, TargetMode::kPosition));
  // Analytic: accelerate 2 s to 0.5 m/s (0.5 m), coast 2 s (1 m), brake 2 s (0.5 m): 6 s.
  EXPECT_NEAR(g.At(2'000'000).v, 0.5, 1e-12);
  EXPECT_NEAR(g.At(2'000'000).p, 0.5, 1e-12);
  EXPECT_NEAR(g.At(4'000'000).p, 1.5, 1e-12);
  EXPECT_NEAR(g.At(5'999'000).p, 2.0, 1e-6);
  EXPECT_EQ(g.At(6'000'001).p, 2.0);
  EXPECT_EQ(g.At(6'000'001).v, 0.0);
  CheckProfile(g, 0, 8'000'000, lim);
}

TEST(Reference, TriangleWhenTheTargetIsClose) {
  const ReferenceLimits lim{10.0, 1.0};
  ReferenceGenerator g(lim);
  g.Reset(0, 0.0);
  g.SetTarget(0, 1.0, TargetMode::kPosition);
  // Peak speed sqrt(a D) = 1 at t = 1 s, arrival at 2 s (analytic).
  EXPECT_NEAR(g.At(1'000'000).v, 1.0, 1e-12);
  EXPECT_NEAR(g.At(1'000'000).p, 0.5, 1e-12);
  EXPECT_NEAR(g.At(2'000'000).p, 1.0, 1e-12);
}

TEST(Reference, ReplanMidMotionIsContinuousAndReverses) {
  const ReferenceLimits lim{1.0, 0.5};
  ReferenceGenerator g(lim);
  g.Reset(0, 0.0);
  g.SetTarget(0, 5.0, TargetMode::kPosition);
  const ReferenceSample before = g.At(1'500'000);
  g.SetTarget(1'500'000, -1.0, TargetMode::kPosition);
  const ReferenceSample after = g.At(1'500'000);
  EXPECT_DOUBLE_EQ(after.p, before.p);
  EXPECT_DOUBLE_EQ(after.v, before.v);
  CheckProfile(g, 1'500'000, 20'000'000, lim);
  EXPECT_EQ(g.At(20'000'000).p, -1.0);
}

TEST(Reference, VelocityModeRampsAndHolds) {
  const ReferenceLimits lim{100.0, 20.0};
  ReferenceGenerator g(lim);
  g.Reset(0, 0.0);
  g.SetTarget(0, 10.0, TargetMode::kVelocity);
  EXPECT_NEAR(g.At(250'000).v, 5.0, 1e-12);   // 20 rad/s^2 * 0.25 s
  EXPECT_NEAR(g.At(1'000'000).v, 10.0, 1e-12);
  // p = 0.5*20*0.5^2 + 10*(1 - 0.5) = 7.5
  EXPECT_NEAR(g.At(1'000'000).p, 7.5, 1e-12);
}

TEST(Reference, BadInputLeavesThePlanUntouched) {
  ReferenceGenerator g(ReferenceLimits{1.0, 1.0});
  g.Reset(0, 3.0);
  EXPECT_FALSE(g.SetTarget(0, std::nan(""), TargetMode::kPosition));
  EXPECT_FALSE(g.SetLimits(0, ReferenceLimits{-1.0, 1.0}));
  EXPECT_EQ(g.target(), 3.0);
  EXPECT_EQ(g.limits().v_max, 1.0);
  EXPECT_THROW(ReferenceGenerator(ReferenceLimits{0.0, 1.0}), std::invalid_argument);
}

TEST(Timing, IntervalGuards) {
  IntervalLimits lim;
  lim.min_interval_s = 1e-6;
  lim.max_interval_s = 2.0;
  EXPECT_EQ(CheckInterval(100, 100, lim), Status::kStampNotIncreasing);
  EXPECT_EQ(CheckInterval(100, 50, lim), Status::kStampNotIncreasing);
  EXPECT_EQ(CheckInterval(100, 101, lim), Status::kStampNotIncreasing);  // 1 us == min
  EXPECT_EQ(CheckInterval(100, 102, lim), Status::kOk);
  EXPECT_EQ(CheckInterval(0, 2'000'000, lim), Status::kOk);
  EXPECT_EQ(CheckInterval(0, 2'000'001, lim), Status::kIntervalTooLong);
}

// 16-bit counter, 0.1 ms: wraps every 6.5536 s (Table I). The true tick count is known; the
// coarse clock is the true time plus up to 0.5 s of error.
TEST(Timing, CounterUnwrapAcrossWrapsAndLongSilences) {
  CounterUnwrapper u(16, 1e-4);
  EXPECT_DOUBLE_EQ(u.wrap_period_s(), 6.5536);
  std::int64_t truth = 60000;  // 6 s
  const std::int64_t offset_us = 123'456'789;  // receiver clock epoch is arbitrary
  std::int64_t ticks = 0;
  // Steps: short, across a wrap, a silence of 2.5 wraps, then 10 fast samples.
  const std::int64_t steps[] = {10, 5536, 1, 163'840, 2, 2, 2, 65'535, 65'537, 131'072};
  int i = 0;
  ASSERT_TRUE(u.Unwrap(static_cast<std::uint64_t>(truth % 65536), offset_us + truth * 100,
                       &ticks));
  EXPECT_EQ(ticks, truth % 65536);
  const std::int64_t base = truth - ticks;
  for (std::int64_t s : steps) {
    truth += s;
    const std::int64_t coarse = offset_us + truth * 100 + ((i++ % 2) ? 400'000 : -400'000) / 4;
    ASSERT_TRUE(u.Unwrap(static_cast<std::uint64_t>(truth % 65536), coarse, &ticks));
    EXPECT_EQ(ticks + base, truth) << "after step " << s;
  }
  EXPECT_FALSE(u.Unwrap(65536, 0, &ticks));
  EXPECT_EQ(u.ToMicros(12345), 1'234'500);
  EXPECT_THROW(CounterUnwrapper(0, 1e-4), std::invalid_argument);
  EXPECT_THROW(CounterUnwrapper(16, -1.0), std::invalid_argument);
}

TEST(Timing, CounterUnwrapPutsReorderedSamplesBeforeTheNewest) {
  // 16 bits at 0.1 ms. Samples every 40 ms (400 ticks), each received 30 ms after it was taken;
  // a late one arrives after the newer ones (received 30 + 200 ms after its sample). Its true
  // place is before them, also when the newer ones are already past a wrap of the raw counter.
  CounterUnwrapper u(16, 1e-4);
  const std::int64_t M = 65536;
  std::int64_t ticks = 0;
  auto recv_us = [](std::int64_t truth_ticks, std::int64_t extra_us) {
    return truth_ticks * 100 + 30'000 + extra_us;
  };
  std::int64_t truth = M - 1200;  // just before a wrap of the raw counter
  ASSERT_TRUE(u.Unwrap(static_cast<std::uint64_t>(truth % M), recv_us(truth, 0), &ticks));
  const std::int64_t base = truth - ticks;
  for (int k = 1; k <= 5; ++k) {  // five in order, across the wrap, skipping k = 2
    if (k == 2) continue;
    const std::int64_t t = truth + 400 * k;
    ASSERT_TRUE(u.Unwrap(static_cast<std::uint64_t>(t % M), recv_us(t, 0), &ticks));
    EXPECT_EQ(ticks + base, t) << "in order, k = " << k;
  }
  // k = 2 (raw M - 400, before the wrap) arrives after k = 5 (raw 800, after it).
  const std::int64_t late = truth + 800;
  ASSERT_TRUE(u.Unwrap(static_cast<std::uint64_t>(late % M), recv_us(late, 200'000), &ticks));
  EXPECT_EQ(ticks + base, late);  // not one wrap (6.55 s) in the future
  // The newest sample stays the reference: the next in-order one continues from k = 5.
  const std::int64_t next = truth + 400 * 6;
  ASSERT_TRUE(u.Unwrap(static_cast<std::uint64_t>(next % M), recv_us(next, 0), &ticks));
  EXPECT_EQ(ticks + base, next);
}

}  // namespace
}  // namespace aemc::control

#include "aemc/control/delay.h"

namespace aemc::control {
namespace {

// Plant clock = server clock + 5 s (unknown to the estimator); downlink 400-430 ms, uplink
// 415 ms. On-arrival commands give exact samples: offset_down -> 5 s + 400 ms (the fastest
// downlink), loop delay = uplink + downlink.
TEST(Delay, LearnsOffsetAndLoopDelayFromEchoes) {
  DelayEstimator d(16);
  EXPECT_EQ(d.ApplyAt(1000, 20), 0);  // not learned: apply on arrival
  const std::int64_t skew = 5'000'000;
  for (std::uint64_t k = 1; k <= 40; ++k) {
    const std::int64_t stamp = static_cast<std::int64_t>(k) * 40'000 + skew;  // plant clock
    const std::int64_t send = stamp - skew + 415'000;                         // server clock
    d.OnSent(k, send, stamp, 0);
    const std::int64_t down = 400'000 + static_cast<std::int64_t>(k % 4) * 10'000;
    EXPECT_TRUE(d.OnEcho(k, send + skew + down));
    EXPECT_FALSE(d.OnEcho(k, send + skew + down));  // repeated echo of the same command
  }
  EXPECT_EQ(d.offset_down_us(), skew + 400'000);
  EXPECT_EQ(d.ApplyAt(2'000'000, 20'000), 2'000'000 + skew + 420'000);
  // delays 815..845 ms over the 16 most recent: the shortest is 415 + 400 = 815 ms
  EXPECT_NEAR(d.loop_delay_s(), 0.815, 1e-9);
  EXPECT_FALSE(d.OnEcho(999, 0));  // never sent
  d.Reset();
  EXPECT_FALSE(d.learned());
  EXPECT_THROW(DelayEstimator(0), std::invalid_argument);
}

// Robustness, by the definition of the order statistic: with trim = window/8 samples allowed
// below the truth, one sample off by any amount (here -1e12 us and +1e12 us) among correct
// ones leaves the offset on a correct sample. Before the fix (a plain minimum) the low one
// became the offset.
TEST(Delay, OneWildSampleAmongCorrectOnesDoesNotMoveTheOffset) {
  for (const std::int64_t wild : {-1'000'000'000'000LL, 1'000'000'000'000LL, -300'000LL}) {
    DelayEstimator d(64);
    EXPECT_EQ(d.trim(), 8u);
    for (std::uint64_t k = 1; k <= 80; ++k) {
      const std::int64_t send = static_cast<std::int64_t>(k) * 40'000;
      d.OnSent(k, send, send - 415'000, 0);
      const std::int64_t down = 400'000 + static_cast<std::int64_t>(k % 5) * 1'000;
      d.OnEcho(k, send + down + (k == 50 ? wild : 0));
      // Learned only once trim + 1 samples are in.
      EXPECT_EQ(d.learned(), k >= 9) << k;
    }
    EXPECT_EQ(d.offset_down_us(), 400'000) << wild;
  }
}

// The gate: what the stamps prove, reason by reason; a refusal changes nothing but its count.
TEST(Delay, GateRefusesEchoesTheStampsDisprove) {
  DelayEstimator d(8);
  d.OnSent(1, 1'000'000, 500'000, 0);           // on arrival, answering the sample at 0.5 s
  d.OnSent(2, 1'040'000, 540'000, 1'400'000);  // scheduled for 1.4 s
  EXPECT_EQ(d.Check(1, 900'000, 1'000'000), EchoVerdict::kOk);
  EXPECT_EQ(d.Check(1, 1'000'001, 1'000'000), EchoVerdict::kAfterSample);
  EXPECT_EQ(d.Check(1, 0, 1'000'000), EchoVerdict::kBeforeAnswered);
  EXPECT_EQ(d.Check(2, 1'399'999, 1'500'000), EchoVerdict::kBeforeApplyAt);
  EXPECT_EQ(d.Check(2, 1'400'000, 1'500'000), EchoVerdict::kOk);
  EXPECT_EQ(d.Check(7, 1'400'000, 1'500'000), EchoVerdict::kUnknown);
  d.Count(EchoVerdict::kBeforeAnswered);
  EXPECT_EQ(d.counters().echo_before_answered, 1u);
  d.ClockStepped(3);
  EXPECT_EQ(d.Check(2, 1'400'000, 1'500'000), EchoVerdict::kAcrossClockStep);
}

// Self-healing: a scheduled command still not in force stale_after after its apply time drops
// the offset; commands go on arrival until trim + 1 new exact samples replace the window.
TEST(Delay, OverdueScheduledCommandMakesTheOffsetSuspectUntilRelearned) {
  DelayEstimator d(16);  // trim 2
  std::uint64_t seq = 0;
  for (; seq < 10; ++seq) {
    d.OnSent(seq + 1, static_cast<std::int64_t>(seq) * 40'000, 0, 0);
    d.OnEcho(seq + 1, static_cast<std::int64_t>(seq) * 40'000 + 100'000);
  }
  ASSERT_TRUE(d.learned());
  ASSERT_EQ(d.offset_down_us(), 100'000);
  const std::int64_t at = d.ApplyAt(400'000, 0);
  ASSERT_EQ(at, 500'000);
  d.OnSent(11, 400'000, 390'000, at);
  EXPECT_FALSE(d.OnSample(true, 10, 500'000 + 399'999, 400'000));  // not overdue yet
  EXPECT_TRUE(d.OnSample(true, 10, 500'000 + 400'000, 400'000));  // still 10 in force
  EXPECT_EQ(d.counters().commands_not_applied, 1u);
  EXPECT_TRUE(d.suspect());
  EXPECT_EQ(d.ApplyAt(1'000'000, 0), 0);                     // probes now
  EXPECT_EQ(d.ExpectedArrival(1'000'000), 1'100'000);       // the old offset still predicts
  for (std::uint64_t k = 12; k <= 14; ++k) {                 // the link is now 2 s slower
    const std::int64_t send = 1'000'000 + static_cast<std::int64_t>(k) * 40'000;
    d.OnSent(k, send, send - 10'000, 0);
    d.OnEcho(k, send + 2'100'000);
  }
  EXPECT_FALSE(d.suspect());
  EXPECT_EQ(d.offset_down_us(), 2'100'000);  // only the new samples
}

// Commands applied on time carry no arrival information: the offset must not creep up by the
// margin (the ratchet), and a probe goes out after a window without exact samples, so a
// downlink that became faster is learned.
TEST(Delay, OnTimeEchoesDoNotRatchetAndProbesTrackAFasterLink) {
  DelayEstimator d(8);
  std::int64_t now = 0;
  std::uint64_t seq = 0;
  std::int64_t down = 400'000;
  auto step = [&] {
    const std::int64_t apply_at = d.ApplyAt(now, 5'000);
    d.OnSent(++seq, now, now - 400'000, apply_at);
    const std::int64_t arrival = now + down;
    d.OnEcho(seq, std::max(arrival, apply_at));
    now += 40'000;
  };
  for (int i = 0; i < 100; ++i) step();
  EXPECT_EQ(d.offset_down_us(), 400'000);  // no creep
  EXPECT_GT(d.probes(), 5u);
  EXPECT_LE(d.probes(), 100u / 8u);  // one probe per window of 8, not a burst of them
  down = 300'000;                         // the network got faster
  for (int i = 0; i < 40; ++i) step();
  EXPECT_EQ(d.offset_down_us(), 300'000);
}

}  // namespace
}  // namespace aemc::control
