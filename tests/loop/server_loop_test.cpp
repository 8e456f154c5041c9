// ServerLoop against PlantStation in closed loop (constant delays, noise-free double
// integrator): tracking, the learned delay, the no-trace rule for rejected input, periodic
// mode and restarts. Expected numbers are from the loop's definition (delays add up; an exact
// model with no noise converges to the target), never from a previous run.
#include <gtest/gtest.h>

#include <cmath>
#include <optional>
#include <stdexcept>
#include <string>

#include "loop_test_util.h"

namespace aemc::loop {
namespace {

using testing::ClosedLoop;
using testing::MassLoopConfig;
using testing::PositionTarget;

TEST(ServerLoop, TracksATargetOverTheTableTwoDelayAndLearnsTheDelay) {
  ClosedLoop loop(MassLoopConfig());
  loop.server.SetTarget(PositionTarget(10.0), 0);  // kept until the first measurement
  loop.RunUntil(60000000);
  // The reference reaches 10 m after ~22.5 s (v_max 0.5, a_max 0.2); noise-free exact model:
  // the estimate and the mass converge on it.
  EXPECT_NEAR(loop.plant.position(), 10.0, 0.02);
  EXPECT_NEAR(loop.plant.velocity(), 0.0, 0.01);
  // Sample to actuation, the shortest over the window: uplink + downlink for the on-arrival
  // probes; scheduled commands add the 20 ms margin and up to one period.
  const double delay = loop.server.delay().loop_delay_s();
  EXPECT_NEAR(delay, 0.83, 1e-6);
  // Commands applied on time once learned: only the first on-arrival ones are late; none
  // expires (a new one takes over every 40 ms, validity 300 ms).
  const plant::CommandBufferCounters& b = loop.station.buffer().counters();
  EXPECT_EQ(b.expired, 0u);
  EXPECT_EQ(b.fallbacks, 0u);
  EXPECT_EQ(loop.rejected, 0u);
  EXPECT_EQ(loop.server.last_command_seq(), loop.commands);
}

TEST(ServerLoop, RejectedMeasurementWithAnEchoLeavesNoTrace) {
  // Two identical loops; one also gets measurements the loop must reject, each carrying an
  // echo that would change the command history (a command lost, an unknown seq): a NaN output
  // with the next seq and a newer stamp, and a duplicate seq. Every later command, the
  // estimate and the plant must be bit-identical.
  ClosedLoop a(MassLoopConfig()), b(MassLoopConfig());
  a.server.SetTarget(PositionTarget(5.0), 0);
  b.server.SetTarget(PositionTarget(5.0), 0);
  a.RunUntil(5000000);
  b.RunUntil(5000000);
  ASSERT_GT(a.server.last_command_seq(), 3u);
  Measurement bad;
  bad.seq = a.station.next_seq();  // the seq the next real sample takes: no trace allowed
  bad.t_us = a.server.unit().last_stamp_us() + 40000;
  bad.y = control::VecY::Constant(1, std::nan(""));
  bad.has_applied = true;
  bad.applied = Applied{a.server.last_command_seq() - 3, bad.t_us - 500000};  // newer ones lost
  Command c;
  MeasResult r = a.server.OnMeasurement(bad, a.now_us, a.now_us, &c);
  EXPECT_EQ(r.outcome, MeasOutcome::kController);
  EXPECT_EQ(r.status, control::Status::kNonFinite);
  EXPECT_FALSE(r.command);
  bad.y = control::VecY::Constant(1, 1.0);
  bad.seq = a.server.newest_seq();  // seen before
  bad.applied = Applied{a.server.last_command_seq() + 77, bad.t_us - 10};
  r = a.server.OnMeasurement(bad, a.now_us, a.now_us, &c);
  EXPECT_EQ(r.outcome, MeasOutcome::kDuplicateSeq);
  a.RunUntil(20000000);
  b.RunUntil(20000000);
  EXPECT_EQ(a.server.last_command_seq(), b.server.last_command_seq());
  EXPECT_EQ(a.plant.position(), b.plant.position());
  EXPECT_EQ(a.server.unit().estimate(), b.server.unit().estimate());
  EXPECT_EQ(a.server.delay().offset_down_us(), b.server.delay().offset_down_us());
}

TEST(ServerLoop, DuplicateAndBackwardSeqsAreRejectedUntilTheyProveARestart) {
  LoopConfig cfg = MassLoopConfig();
  cfg.controller.resync_after_rejects = 3;
  ServerLoop loop(cfg);
  Command c;
  Measurement m;
  m.y = control::VecY::Constant(1, 0.0);
  for (int k = 1; k <= 10; ++k) {
    m.seq = static_cast<std::uint64_t>(k);
    m.t_us = 1000000 + k * 40000;
    ASSERT_TRUE(loop.OnMeasurement(m, m.t_us, m.t_us, &c).accepted());
  }
  m.seq = 5;  // seen before
  EXPECT_EQ(loop.OnMeasurement(m, 0, 0, &c).outcome, MeasOutcome::kDuplicateSeq);
  m.seq = 11;
  m.t_us = 1000000;  // newer seq, older stamp than seq 10
  EXPECT_EQ(loop.OnMeasurement(m, 0, 0, &c).outcome, MeasOutcome::kStampBackwards);
  EXPECT_EQ(loop.counters().resyncs, 0u);
  // The plant restarted: seqs from 1 and its clock from its epoch. The seq window gives up
  // first (its third contradiction in a row), the controller after as many too-old stamps.
  int samples = 0;
  MeasResult r;
  r.outcome = MeasOutcome::kDuplicateSeq;
  for (int k = 1; k <= 10 && !r.accepted(); ++k) {
    m.seq = static_cast<std::uint64_t>(k);
    m.t_us = k * 40000;
    r = loop.OnMeasurement(m, 0, 0, &c);
    samples = k;
  }
  EXPECT_TRUE(r.accepted());
  EXPECT_TRUE(r.restarted);
  EXPECT_LE(samples, 1 + cfg.controller.resync_after_rejects);
  EXPECT_EQ(loop.unit().last_stamp_us(), m.t_us);
}

TEST(ServerLoop, PeriodicModeStopsCommandingASilentPlant) {
  LoopConfig cfg = MassLoopConfig();
  cfg.execution.mode = ExecutionConfig::Mode::kPeriodic;
  cfg.execution.period_s = 0.04;
  ServerLoop loop(cfg);
  loop.StartSchedule(0);
  Command c;
  EXPECT_EQ(loop.next_command_us(), 40000);
  EXPECT_FALSE(loop.Tick(40000, &c));  // nothing measured yet
  Measurement m;
  m.seq = 1;
  m.t_us = 5000000;
  m.y = control::VecY::Constant(1, 1.0);
  const MeasResult r = loop.OnMeasurement(m, 50000, 50000, &c);
  EXPECT_TRUE(r.accepted());
  EXPECT_FALSE(r.command);  // periodic: commands come from Tick
  EXPECT_TRUE(loop.Tick(80000, &c));
  EXPECT_EQ(c.in_reply_to, 1u);
  // Silent for longer than max_interval_s (2 s): no command on a stale estimate.
  EXPECT_FALSE(loop.Tick(50000 + 2000000 + 40000, &c));
}

TEST(ServerLoop, AlwaysOnArrivalNeverSchedulesAhead) {
  LoopConfig cfg = MassLoopConfig();
  cfg.command.always_on_arrival = true;
  ClosedLoop loop(cfg);
  loop.RunUntil(10000000);
  ASSERT_GT(loop.commands, 0u);
  EXPECT_TRUE(loop.server.delay().learned());  // echoes are still learned from
  const plant::CommandBufferCounters& b = loop.station.buffer().counters();
  EXPECT_EQ(b.late_applied, 0u);  // apply_at 0: never "late"
}

TEST(ServerLoop, HorizonSpacingDefaultsToTheHoldInterval) {
  LoopConfig cfg = MassLoopConfig();
  cfg.command.horizon_steps = 4;
  ServerLoop loop(cfg);
  Command c;
  Measurement m;
  m.y = control::VecY::Constant(1, 0.0);
  for (int k = 1; k <= 3; ++k) {
    m.seq = static_cast<std::uint64_t>(k);
    m.t_us = k * 40000;
    loop.OnMeasurement(m, m.t_us, m.t_us, &c);
  }
  EXPECT_EQ(c.horizon.cols(), 4);
  EXPECT_EQ(c.horizon_dt_us, 40000);  // the newest T_i
  cfg.command.horizon_dt_us = 25000;
  ServerLoop fixed(cfg);
  m.seq = 1;
  fixed.OnMeasurement(m, 0, 0, &c);
  EXPECT_EQ(c.horizon_dt_us, 25000);
}

TEST(ServerLoop, TimingModeMismatchIsRejected) {
  LoopConfig cfg = MassLoopConfig();
  cfg.timing.mode = TimingConfig::Mode::kCounter;
  ServerLoop loop(cfg);
  Command c;
  Measurement m;
  m.seq = 1;
  m.t_us = 1000;
  m.y = control::VecY::Constant(1, 0.0);
  EXPECT_EQ(loop.OnMeasurement(m, 0, 0, &c).outcome, MeasOutcome::kTimingMode);
  m.has_ticks = true;
  m.ticks = 1u << 16;  // does not fit 16 bits
  EXPECT_EQ(loop.OnMeasurement(m, 0, 0, &c).outcome, MeasOutcome::kTicksOutOfRange);
  m.ticks = 100;
  EXPECT_TRUE(loop.OnMeasurement(m, 0, 0, &c).accepted());
  EXPECT_EQ(loop.unit().last_stamp_us(), 100 * 100);  // 0.1 ms ticks
}

TEST(ServerLoop, ALateCounterSampleIsReplayedInItsPlace) {
  // Counter timing (16 bits, 0.1 ms): samples every 40 ms, seq 3 arrives after seq 4 and 5,
  // with the raw counter wrapping in between. It must be replayed at its own instant, not
  // taken as 6.55 s in the future (too long an interval) or rejected.
  LoopConfig cfg = MassLoopConfig();
  cfg.timing.mode = TimingConfig::Mode::kCounter;
  ServerLoop loop(cfg);
  Command c;
  const std::int64_t t0 = 65536 - 1000;  // ticks
  auto sample = [&](std::uint64_t seq) {
    Measurement m;
    m.seq = seq;
    m.has_ticks = true;
    m.ticks = static_cast<std::uint64_t>((t0 + 400 * static_cast<std::int64_t>(seq)) % 65536);
    m.y = control::VecY::Constant(1, 0.0);
    return m;
  };
  auto recv = [&](std::uint64_t seq, std::int64_t extra_us) {
    return (t0 + 400 * static_cast<std::int64_t>(seq)) * 100 + 20'000 + extra_us;
  };
  for (std::uint64_t s : {1u, 2u, 4u, 5u}) {
    ASSERT_TRUE(loop.OnMeasurement(sample(s), recv(s, 0), recv(s, 0), &c).accepted()) << s;
  }
  const std::int64_t newest = loop.unit().last_stamp_us();
  const MeasResult r = loop.OnMeasurement(sample(3), recv(3, 150'000), recv(3, 150'000), &c);
  EXPECT_TRUE(r.accepted());
  EXPECT_TRUE(r.replayed);
  EXPECT_EQ(r.t_us, newest - 2 * 40'000);
  EXPECT_EQ(loop.unit().last_stamp_us(), newest);
}

}  // namespace
}  // namespace aemc::loop

namespace aemc::loop {
namespace {

// A position channel and a velocity channel, both stamping t_us (the fused design of
// tests/control/multirate_test.cpp).
LoopConfig TwoChannelConfig() {
  LoopConfig c = testing::MassLoopConfig();
  control::EmbeddedModel& m = c.controller.model;
  m.ny = 2;
  m.C.setZero(2, 3);
  m.C(0, 0) = 1.0;
  m.C(1, 1) = 1.0;
  c.controller.eso.eigenvalues_rad_s = {{-8.0, 0.0}, {-6.0, 0.0}, {-1.5, 0.0}};
  c.controller.channel_rows = {0, 1};
  c.controller.channel_noise_density = {0.05, 5e-5};
  c.channel_timing = {TimingConfig{}, TimingConfig{}};
  return c;
}

Measurement Sample(std::uint64_t seq, int ch, std::int64_t t_us, double y) {
  Measurement m;
  m.seq = seq;
  m.channel = ch;
  m.t_us = t_us;
  m.y = control::VecY::Constant(1, y);
  return m;
}

// Every measurement of every channel is accounted for under its channel: processed (late ones
// also counted late) or rejected for one reason; bad ones leave the estimate untouched.
TEST(ServerLoop, CountsEveryMeasurementUnderItsChannel) {
  ServerLoop loop(TwoChannelConfig());
  Command c;
  std::uint64_t seq = 1;
  const std::int64_t t0 = 5'000'000;
  // Seqs in sampling (stamp) order, as one plant station gives them; the position sample of
  // k = 19 is held back and delivered after the velocity sample that followed it: replayed.
  std::optional<Measurement> held;
  for (int k = 0; k < 20; ++k) {
    const std::int64_t t = t0 + 20000 * k;
    if (k % 10 == 0 || k == 19) {
      const Measurement p = Sample(seq++, 0, t, 0.0);
      if (k == 19) {
        held = p;
      } else {
        ASSERT_TRUE(loop.OnMeasurement(p, t + 9000, t + 9000, &c).accepted());
      }
    }
    ASSERT_TRUE(
        loop.OnMeasurement(Sample(seq++, 1, t + 7000, 0.2), t + 9500, t + 9500, &c).accepted());
  }
  const std::int64_t recv = t0 + 20000 * 19 + 30000;
  MeasResult r = loop.OnMeasurement(*held, recv, recv, &c);
  ASSERT_TRUE(r.accepted());
  EXPECT_TRUE(r.replayed);
  const control::VecX before = loop.unit().estimate();
  const std::int64_t stamp = loop.unit().last_stamp_us();
  // Bad input per channel.
  Measurement ticks = Sample(seq++, 1, 0, 0.2);  // a counter stamp on a t_us channel
  ticks.has_ticks = true;
  ticks.ticks = 1234;
  EXPECT_EQ(loop.OnMeasurement(ticks, recv, recv, &c).outcome, MeasOutcome::kTimingMode);
  Measurement wide = Sample(seq++, 1, stamp + 20000, 0.2);  // y of the wrong size
  wide.y = control::VecY::Constant(2, 0.2);
  r = loop.OnMeasurement(wide, recv + 20000, recv + 20000, &c);
  EXPECT_EQ(r.status, control::Status::kWrongSize);
  r = loop.OnMeasurement(Sample(seq++, 3, stamp + 20000, 0.2), recv + 20000, recv + 20000, &c);
  EXPECT_EQ(r.status, control::Status::kUnknownChannel);
  EXPECT_EQ(loop.unit().last_stamp_us(), stamp);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(loop.unit().estimate()(i), before(i));

  const ChannelCounters& pos = loop.channel_counters(0);
  const ChannelCounters& vel = loop.channel_counters(1);
  EXPECT_EQ(pos.received, 3u);
  EXPECT_EQ(pos.processed, 3u);
  EXPECT_EQ(pos.late_replayed, 1u);
  EXPECT_EQ(pos.rejected(), 0u);
  EXPECT_EQ(vel.received, 22u);
  EXPECT_EQ(vel.processed, 20u);
  EXPECT_EQ(vel.rejected_loop[static_cast<std::size_t>(MeasOutcome::kTimingMode)], 1u);
  EXPECT_EQ(vel.rejected_controller[static_cast<std::size_t>(control::Status::kWrongSize)], 1u);
  EXPECT_EQ(vel.received, vel.processed + vel.rejected());
  EXPECT_EQ(loop.counters().unknown_channel, 1u);
  std::uint64_t named = 0;
  vel.ForEach([&](const char* n, std::uint64_t v) {
    if (std::string(n).rfind("rejected_", 0) == 0) named += v;
  });
  EXPECT_EQ(named, 2u);
}

TEST(ServerLoop, SeveralChannelsRefuseACounterChannel) {
  LoopConfig c = TwoChannelConfig();
  c.channel_timing[1].mode = TimingConfig::Mode::kCounter;
  try {
    ServerLoop loop(c);
    ADD_FAILURE() << "accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("sensors[1].timing.mode = counter"), std::string::npos);
  }
}

}  // namespace
}  // namespace aemc::loop
