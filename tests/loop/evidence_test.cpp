// Bad evidence (issue 10 items 1 and 2), in closed loop against the plant station: poisoned
// echoes, a plant clock step, commands scheduled into the plant's past, stale bursts and plant
// restarts. Expected numbers come from the loop's definition (constant link delays, so a
// correct loop's apply times are exactly reproducible by a twin loop without the fault), and
// each test fails on the code before the fix (noted per test).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <random>

#include "loop_test_util.h"

namespace aemc::loop {
namespace {

using testing::ClosedLoop;
using testing::MassLoopConfig;
using testing::PositionTarget;

// Runs the loop from from_us to end_us in 10 ms steps; returns the step in which the last
// command expired at the plant (0 if none did).
std::int64_t RunToLastExpiry(ClosedLoop* l, std::int64_t from_us, std::int64_t end_us) {
  std::int64_t last_us = 0;
  for (std::int64_t t = from_us + 10'000; t <= end_us; t += 10'000) {
    const std::uint64_t before = l->station.counters().expired;
    l->RunUntil(t);
    if (l->station.counters().expired != before) last_us = t;
  }
  return last_us;
}

// Apply time of each command seq (0 = on arrival).
std::map<std::uint64_t, std::int64_t> ApplyTimes(const ClosedLoop& l) {
  std::map<std::uint64_t, std::int64_t> out;
  for (const Command& c : l.sent) out[c.seq] = c.apply_at_us;
  return out;
}

// One poisoned echo of an on-arrival probe among correct ones: 300 ms low (passes the gate:
// still after the stamp it answered, so only robustness can help), or 0 (a plant that echoes
// t_us = 0 for on-arrival commands: refused by the gate). Before the fix the offset was a
// plain minimum: -300 ms for 64 exact samples, or about -1e5 s (every command expired).
class PoisonedProbeEcho : public ::testing::TestWithParam<std::int64_t> {};

TEST_P(PoisonedProbeEcho, MovesNoApplyTimeByAMillisecond) {
  const std::int64_t poison = GetParam();  // > 0: that much low; 0: echo t_us = 0
  ClosedLoop a(MassLoopConfig()), b(MassLoopConfig());
  a.server.SetTarget(PositionTarget(5.0), 0);
  b.server.SetTarget(PositionTarget(5.0), 0);
  bool poisoned = false;
  a.tamper = [&](Measurement* m) {
    if (poisoned || !m->has_applied || m->t_us < 8'000'000) return;
    for (const Command& c : a.sent) {
      if (c.seq == m->applied.seq && c.apply_at_us == 0 && a.server.delay().learned()) {
        m->applied.t_us = poison > 0 ? m->applied.t_us - poison : 0;
        poisoned = true;
        return;
      }
    }
  };
  a.RunUntil(40'000'000);
  b.RunUntil(40'000'000);
  ASSERT_TRUE(poisoned);
  const auto ta = ApplyTimes(a), tb = ApplyTimes(b);
  ASSERT_EQ(ta.size(), tb.size());
  // A refused probe echo is no exact sample, so the probe after it goes out one command later
  // (the probe cadence shifts by one): compare the commands scheduled in both loops, and the
  // number of on-arrival ones.
  int arrival_a = 0, arrival_b = 0;
  for (const auto& [seq, t] : ta) {
    const std::int64_t u = tb.at(seq);
    arrival_a += t == 0 ? 1 : 0;
    arrival_b += u == 0 ? 1 : 0;
    if (t != 0 && u != 0) {
      ASSERT_LT(std::llabs(t - u), 1000) << "command " << seq;
    }
  }
  EXPECT_LE(std::abs(arrival_a - arrival_b), 1);
  EXPECT_EQ(a.station.counters().expired, b.station.counters().expired);
  EXPECT_EQ(a.station.counters().fallbacks, 0u);
  EXPECT_NEAR(a.plant.position(), 5.0, 0.02);
  const control::DelayCounters& d = a.server.delay().counters();
  EXPECT_EQ(d.echo_before_answered, poison > 0 ? 0u : 1u);
}

INSTANTIATE_TEST_SUITE_P(Evidence, PoisonedProbeEcho, ::testing::Values(300'000, 0));

TEST(Evidence, EchoGateRefusesWhatTheStampsDisprove) {
  ClosedLoop a(MassLoopConfig());
  std::vector<MeasResult> results;
  a.on_result = [&](const MeasResult& r) { results.push_back(r); };
  int n = 0;
  a.tamper = [&](Measurement* m) {
    if (!m->has_applied || m->t_us < 8'000'000 || n >= 3) return;
    // After the sample, before its apply_at (a scheduled command), before the answered stamp.
    if (n == 0) m->applied.t_us = m->t_us + 1;
    if (n == 1) m->applied.t_us -= 1;
    if (n == 2) m->applied.t_us = m->t_us - 5'000'000;
    ++n;
  };
  a.RunUntil(12'000'000);
  const control::DelayCounters& d = a.server.delay().counters();
  EXPECT_EQ(d.echo_after_sample, 1u);
  EXPECT_EQ(d.echo_before_apply_at, 1u);
  EXPECT_EQ(d.echo_before_answered, 1u);
  const auto refused = std::count_if(results.begin(), results.end(),
                                     [](const MeasResult& r) { return r.echo_refused(); });
  EXPECT_EQ(refused, 3);
  // The measurements themselves were used.
  EXPECT_EQ(a.rejected, 0u);
}

// A +3 s step of the plant clock at t = 20 s, with an interval limit (5 s) that lets the 3 s
// interval through, as in the measurement. Before the fix every scheduled command
// expired at the plant for the rest of the run (the offset stayed on the old clock).
TEST(Evidence, PlantClockStepIsAbsorbedAndCommandsAreBackOnTimeWithinASecond) {
  LoopConfig cfg = MassLoopConfig();
  cfg.controller.interval.max_interval_s = 5.0;
  ClosedLoop a(cfg);
  a.server.SetTarget(PositionTarget(5.0), 0);
  a.RunUntil(20'000'000);
  double longest_interval = 0.0;
  a.on_result = [&](const MeasResult& r) {
    if (r.accepted()) longest_interval = std::max(longest_interval, a.server.unit().last_interval_s());
  };
  a.station.StepClock(3'000'000);
  const std::int64_t last_expiry_us = RunToLastExpiry(&a, 20'000'000, 60'000'000);
  std::printf("clock step +3 s at 20 s: %llu commands expired, the last at %.2f s\n",
              static_cast<unsigned long long>(a.station.counters().expired),
              static_cast<double>(last_expiry_us) * 1e-6);
  // The commands out at the step were timed on the old clock; none sent after detection.
  EXPECT_GT(a.station.counters().expired, 0u);
  EXPECT_LE(last_expiry_us, 21'000'000);
  EXPECT_EQ(a.server.counters().clock_steps, 1u);
  EXPECT_EQ(a.server.clock_shift_us(), 3'000'000);  // constant delays: the step exactly
  EXPECT_EQ(a.server.counters().resyncs, 0u);
  // The command in force at the step had 300 ms of validity left on the old clock: the plant's
  // own clock ran past it, so it fell back once, until the first command on the new clock.
  EXPECT_LE(a.station.counters().fallbacks, 1u);
  EXPECT_NEAR(a.plant.position(), 5.0, 0.02);
  // The observer never saw a 3 s interval: at most the one sample held back (80 ms).
  EXPECT_LE(longest_interval, 0.080 + 1e-9);
}

// The downlink gets 1 s slower at t = 20 s while commands are valid for 300 ms: every
// scheduled command now arrives after its validity and expires unseen, the echo keeps naming
// the last command applied, then none. Before the fix only the on-arrival probes (one per 64
// commands) brought samples, and 64 were needed to push the old minimum out.
TEST(Evidence, CommandsNotAppliedAreNoticedAndTheDelayIsRelearnedFromProbes) {
  ClosedLoop a(MassLoopConfig());
  a.server.SetTarget(PositionTarget(5.0), 0);
  a.RunUntil(20'000'000);
  a.downlink_us += 1'000'000;
  // Detection: stale_after (0.4 s) after the first overdue apply time, seen one uplink later;
  // the first on-arrival command then reaches the plant 1.43 s after it is sent.
  const std::int64_t last_expiry_us = RunToLastExpiry(&a, 20'000'000, 60'000'000);
  std::printf("downlink +1 s at 20 s: %llu commands expired, the last at %.2f s\n",
              static_cast<unsigned long long>(a.station.counters().expired),
              static_cast<double>(last_expiry_us) * 1e-6);
  EXPECT_GT(a.station.counters().expired, 0u);
  EXPECT_LE(last_expiry_us, 20'000'000 + 430'000 + 1'000'000 + 400'000 + 400'000 + 1'430'000);
  EXPECT_GE(a.server.delay().counters().commands_not_applied, 1u);
  EXPECT_LE(a.server.delay().counters().commands_not_applied, 3u);
  EXPECT_EQ(a.server.delay().offset_down_us(), a.downlink_us - 3'000'000);  // plant - server
  EXPECT_NEAR(a.plant.position(), 5.0, 0.02);
}

// A second of commands that could not be sent (the broker was down): the plant keeps the last
// one it got until its validity ends, then its safe command, and echoes that. Told which
// commands never left, the server neither waits for them (no commands_not_applied, the learned
// delay kept) nor models the plant as applying them. A twin that loses the same commands
// without knowing it takes their absence for overdue commands and drops its delay.
TEST(Evidence, CommandsThatCouldNotBeSentAreNotTakenForOverdueOnes) {
  ClosedLoop a(MassLoopConfig());
  ClosedLoop b(MassLoopConfig());
  for (ClosedLoop* l : {&a, &b}) {
    l->server.SetTarget(PositionTarget(5.0), 0);
    l->RunUntil(20'000'000);
  }
  const std::int64_t learned = a.server.delay().offset_down_us();
  ASSERT_EQ(learned, a.downlink_us - 3'000'000);  // plant clock - server clock + downlink
  a.not_sent_next_commands = 25;  // 1 s at 25 Hz
  b.drop_next_commands = 25;
  a.RunUntil(40'000'000);
  b.RunUntil(40'000'000);
  EXPECT_EQ(a.server.counters().not_sent, 25u);
  EXPECT_EQ(a.server.delay().counters().commands_not_applied, 0u);
  EXPECT_EQ(a.server.delay().offset_down_us(), learned);
  EXPECT_GE(b.server.delay().counters().commands_not_applied, 1u);  // what the report avoids
  EXPECT_NEAR(a.plant.position(), 5.0, 0.02);
}

// 64 stale packets, reordered: repeats of measurements seen 1-5 s ago (inside the seq window),
// of older ones (below it) and of the first seqs of the session. They must change nothing:
// the loop stays bit-identical to a twin that never saw them. Before the fix 5 too-old ones
// in a row re-initialised the controller from a stale packet.
TEST(Evidence, AStaleBurstOfSixtyFourReorderedPacketsResetsNothing) {
  ClosedLoop a(MassLoopConfig()), b(MassLoopConfig());
  a.server.SetTarget(PositionTarget(5.0), 0);
  b.server.SetTarget(PositionTarget(5.0), 0);
  std::vector<Measurement> seen;
  a.tamper = [&](Measurement* m) { seen.push_back(*m); };
  a.RunUntil(20'000'000);
  b.RunUntil(20'000'000);
  std::vector<Measurement> burst;
  for (std::size_t i = 0; i < 16; ++i) burst.push_back(seen[i]);  // seqs 1..16
  for (std::size_t i = 0; i < 24; ++i) burst.push_back(seen[100 + 7 * i]);  // below the window
  for (std::size_t i = 0; i < 24; ++i) burst.push_back(seen[seen.size() - 120 + 4 * i]);
  std::mt19937_64 rng(7);
  std::shuffle(burst.begin(), burst.end(), rng);
  ASSERT_EQ(burst.size(), 64u);
  Command c;
  for (const Measurement& m : burst) {
    const MeasResult r = a.server.OnMeasurement(m, a.now_us, a.now_us, &c);
    EXPECT_FALSE(r.accepted());
    EXPECT_FALSE(r.restarted);
  }
  EXPECT_EQ(a.server.counters().resyncs, 0u);
  a.RunUntil(40'000'000);
  b.RunUntil(40'000'000);
  EXPECT_EQ(a.server.counters().resyncs, 0u);
  EXPECT_EQ(a.server.unit().counters().resyncs, 0u);
  EXPECT_EQ(a.server.unit().estimate(), b.server.unit().estimate());
  EXPECT_EQ(a.plant.position(), b.plant.position());
  EXPECT_EQ(ApplyTimes(a), ApplyTimes(b));
}

// A real restart: seqs from 1 and the plant clock from its epoch, with stale packets of the
// old session still arriving in between. Detected at the third new sample.
TEST(Evidence, ARealRestartIsDetectedWithinThreeSamples) {
  ClosedLoop a(MassLoopConfig());
  a.server.SetTarget(PositionTarget(5.0), 0);
  std::vector<Measurement> seen;
  a.tamper = [&](Measurement* m) { seen.push_back(*m); };
  a.RunUntil(20'000'000);
  Command c;
  int samples = 0;
  bool restarted = false;
  for (std::uint64_t k = 1; k <= 10 && !restarted; ++k) {
    Measurement m;
    m.seq = k;
    m.t_us = 15'000 + static_cast<std::int64_t>(k) * 40'000;
    m.y = control::VecY::Constant(1, 1.5);
    const MeasResult r = a.server.OnMeasurement(m, a.now_us, a.now_us, &c);
    ++samples;
    restarted = r.restarted;
    if (!restarted) {
      EXPECT_FALSE(r.accepted());
      // A stale packet of the old session in between: neither evidence nor an interruption.
      EXPECT_FALSE(a.server.OnMeasurement(seen[seen.size() - 30 - k], a.now_us, a.now_us, &c)
                       .accepted());
    } else {
      EXPECT_TRUE(r.accepted());
    }
  }
  EXPECT_TRUE(restarted);
  EXPECT_EQ(samples, 3);
  EXPECT_EQ(a.server.counters().resyncs, 1u);
  EXPECT_EQ(a.server.unit().last_stamp_us(), 15'000 + 3 * 40'000);
  EXPECT_EQ(a.server.unit().estimate()(0), 1.5);
}

// Seqs 1..40 stamped 10 s + k 40 ms, each arriving at its stamp (an uplink of 0), all accepted.
void FeedFortyOnTime(ServerLoop* loop, Measurement* m, Command* c) {
  for (int k = 1; k <= 40; ++k) {
    m->seq = static_cast<std::uint64_t>(k);
    m->t_us = 10'000'000 + k * 40'000;
    ASSERT_TRUE(loop->OnMeasurement(*m, m->t_us, m->t_us, c).accepted());
  }
}

// The clock went back 9.06 s but the seqs went on, and the arrivals show it (recv - stamp grew
// by the step): a backward clock step, absorbed at the second sample (the first is held back),
// not a restart. Step = fastest uplink (0 here) - (recv - stamp) of the confirming sample:
// 0 - (11'740'042 - (1'000'000 + 42 * 40'000)) = -9'060'042 us.
TEST(Evidence, NewerSeqsWithAClockGoneBackAndLateArrivalsAreABackwardClockStep) {
  ServerLoop loop(MassLoopConfig());
  Command c;
  Measurement m;
  m.y = control::VecY::Constant(1, 0.0);
  FeedFortyOnTime(&loop, &m, &c);
  for (int k = 41; k <= 43; ++k) {
    m.seq = static_cast<std::uint64_t>(k);
    m.t_us = 1'000'000 + k * 40'000;
    const std::int64_t recv = 11'700'000 + (k - 41) * 40'000 + k;
    const MeasResult r = loop.OnMeasurement(m, recv, recv, &c);
    EXPECT_EQ(r.accepted(), k >= 42) << k;
    EXPECT_FALSE(r.restarted) << k;
    if (k == 41) {
      EXPECT_EQ(r.outcome, MeasOutcome::kStampBehind);
    }
    if (k == 42) {
      EXPECT_EQ(r.clock_step_us, -9'060'042);
    }
  }
  EXPECT_EQ(loop.counters().resyncs, 0u);
  EXPECT_EQ(loop.counters().clock_steps, 1u);
  EXPECT_EQ(loop.clock_shift_us(), -9'060'042);
}

// The clock went back but the seqs went on, arriving on time for their stamps (no arrival
// evidence of a step): newer seqs with older stamps, three in a row, are a restart.
TEST(Evidence, NewerSeqsWithAClockGoneBackAreARestartAfterThree) {
  ServerLoop loop(MassLoopConfig());
  Command c;
  Measurement m;
  m.y = control::VecY::Constant(1, 0.0);
  FeedFortyOnTime(&loop, &m, &c);
  for (int k = 41; k <= 43; ++k) {
    m.seq = static_cast<std::uint64_t>(k);
    m.t_us = 1'000'000 + k * 40'000;
    const MeasResult r = loop.OnMeasurement(m, m.t_us, m.t_us, &c);
    EXPECT_EQ(r.accepted(), k == 43) << k;
    EXPECT_EQ(r.restarted, k == 43) << k;
  }
}

// One stamp 2.5 s ahead of its arrival: held back, no trace; the next sample does not confirm
// it. Before the fix it was accepted as a 2.5 s interval (with max_interval_s 5 s).
TEST(Evidence, ASingleStampAheadChangesNothing) {
  LoopConfig cfg = MassLoopConfig();
  cfg.controller.interval.max_interval_s = 5.0;
  ClosedLoop a(cfg), b(cfg);
  a.server.SetTarget(PositionTarget(5.0), 0);
  b.server.SetTarget(PositionTarget(5.0), 0);
  // The twin loses the same sample another way that leaves no trace (a non-finite output).
  bool done = false, done_b = false;
  a.tamper = [&](Measurement* m) {
    if (done || m->t_us < 10'000'000) return;
    m->t_us += 2'500'000;
    done = true;
  };
  b.tamper = [&](Measurement* m) {
    if (done_b || m->t_us < 10'000'000) return;
    m->y(0) = std::nan("");
    done_b = true;
  };
  std::vector<MeasOutcome> outcomes;
  a.on_result = [&](const MeasResult& r) {
    if (!r.accepted()) outcomes.push_back(r.outcome);
  };
  a.RunUntil(30'000'000);
  b.RunUntil(30'000'000);
  ASSERT_EQ(outcomes.size(), 1u);
  EXPECT_EQ(outcomes[0], MeasOutcome::kStampAhead);
  EXPECT_EQ(a.server.counters().clock_steps, 0u);
  EXPECT_EQ(a.server.unit().estimate(), b.server.unit().estimate());
  EXPECT_EQ(ApplyTimes(a), ApplyTimes(b));
}

}  // namespace
}  // namespace aemc::loop
