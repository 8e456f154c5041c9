// Tests of the plant-side command buffer (aemc/plant/command_buffer.h): apply time, late
// apply, horizon, stale rejection, hold, fallback, recovery, and no allocation per call.
#include "aemc/plant/command_buffer.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include "alloc_counter.h"

namespace aemc::plant {
namespace {

// Braced lists are assigned through temporaries: GCC 12 -O3 warns falsely (-Wnonnull) on
// vector::operator=(initializer_list).
using Vec = std::vector<double>;
using Rows = std::vector<Vec>;

constexpr std::int64_t kNever = std::numeric_limits<std::int64_t>::max();

Command cmd(std::uint64_t seq, std::int64_t apply_at_us, double u, std::int64_t valid_us,
            std::vector<double> horizon = {}, std::int64_t dt_us = 0) {
  Command c;
  c.seq = seq;
  c.apply_at_us = apply_at_us;
  c.u = Vec{u};
  c.valid_us = valid_us;
  c.horizon_dt_us = dt_us;
  for (double h : horizon) c.horizon_u.push_back({h});
  return c;
}

// Most tests here are about the horizon itself and use kHold, the rule that keeps the last
// entry; the end-of-horizon rules have their own tests below.
CommandBuffer make(double safe = 0.0, EndOfHorizon rule = EndOfHorizon::kHold,
                   std::int64_t ramp_us = 0) {
  CommandBufferConfig c;
  c.nu = 1;
  c.safe_u = Vec{safe};
  c.end_of_horizon = rule;
  c.ramp_us = ramp_us;
  return CommandBuffer(c);
}

TEST(PlantCommandBuffer, SafeCommandBeforeAnyCommand) {
  CommandBuffer b = make(-1.5);
  EXPECT_EQ(b.at(0)[0], -1.5);
  EXPECT_FALSE(b.applied().has_command);
  EXPECT_TRUE(b.applied().fallback);
  EXPECT_EQ(b.counters().fallbacks, 0U);  // nothing ran out yet
  EXPECT_EQ(b.next_change_us(), kNever);
}

TEST(PlantCommandBuffer, TakesEffectAtItsApplyTime) {
  CommandBuffer b = make();
  ASSERT_EQ(b.submit(cmd(1, 1000, 2.5, 10000), 400), SubmitResult::kAccepted);
  EXPECT_EQ(b.pending(), 1U);
  EXPECT_EQ(b.next_change_us(), 1000);
  EXPECT_EQ(b.at(999)[0], 0.0);
  EXPECT_FALSE(b.applied().has_command);
  EXPECT_EQ(b.at(1000)[0], 2.5);
  const AppliedCommand& a = b.applied();
  EXPECT_TRUE(a.has_command);
  EXPECT_EQ(a.seq, 1U);
  EXPECT_EQ(a.t_us, 1000);
  EXPECT_EQ(a.horizon_index, 0U);
  EXPECT_FALSE(a.fallback);
  EXPECT_EQ(b.counters().accepted, 1U);
  EXPECT_EQ(b.counters().late_applied, 0U);
  EXPECT_EQ(b.pending(), 0U);
}

TEST(PlantCommandBuffer, ApplyAtZeroMeansOnArrival) {
  CommandBuffer b = make();
  ASSERT_EQ(b.submit(cmd(1, 0, 3.0, 500), 700), SubmitResult::kAccepted);
  EXPECT_EQ(b.current()[0], 3.0);
  EXPECT_EQ(b.applied().t_us, 700);
  // Valid from the arrival: falls back at 700 + 500.
  EXPECT_EQ(b.at(1199)[0], 3.0);
  EXPECT_EQ(b.at(1200)[0], 0.0);
  EXPECT_TRUE(b.applied().fallback);
  EXPECT_EQ(b.counters().late_applied, 0U);
}

// The plant clock steps back 300 us at clock 900: the command on arrival at 700, valid 500,
// keeps its real-time validity: it ended at 1200 on the old clock, 900 on the new one; a
// pending one (apply 1100 old) now comes at 800. Times kept on the old clock would have left it
// in force until 1200 on the new clock (300 us too long) and frozen the buffer's time at 900.
TEST(PlantCommandBuffer, AClockStepMovesEveryTimeItHolds) {
  CommandBuffer b = make();
  ASSERT_EQ(b.submit(cmd(1, 0, 3.0, 500), 700), SubmitResult::kAccepted);
  ASSERT_EQ(b.submit(cmd(2, 1100, 4.0, 50), 750), SubmitResult::kAccepted);
  EXPECT_EQ(b.at(900)[0], 3.0);
  b.shift_clock(-300);
  EXPECT_EQ(b.now_us(), 600);
  EXPECT_EQ(b.applied().t_us, 400);  // the echo on the new clock
  EXPECT_EQ(b.at(799)[0], 3.0);
  EXPECT_EQ(b.at(800)[0], 4.0);   // seq 2 at its real-time apply instant
  EXPECT_EQ(b.at(849)[0], 4.0);
  EXPECT_EQ(b.at(850)[0], 0.0);   // and its validity (50) from it
  // Forward: times move the other way.
  CommandBuffer f = make();
  ASSERT_EQ(f.submit(cmd(1, 0, 3.0, 500), 700), SubmitResult::kAccepted);
  f.shift_clock(+1000);
  EXPECT_EQ(f.at(2199)[0], 3.0);
  EXPECT_EQ(f.at(2200)[0], 0.0);
}

TEST(PlantCommandBuffer, ArrivingAfterItsApplyTimeIsAppliedLateAtArrival) {
  CommandBuffer b = make();
  ASSERT_EQ(b.submit(cmd(1, 1000, 2.0, 5000), 1500), SubmitResult::kAccepted);
  EXPECT_EQ(b.current()[0], 2.0);
  EXPECT_EQ(b.applied().t_us, 1500);
  EXPECT_EQ(b.counters().late_applied, 1U);
  // Validity still counts from the apply time: fallback at 1000 + 5000.
  EXPECT_EQ(b.at(5999)[0], 2.0);
  EXPECT_EQ(b.at(6000)[0], 0.0);
}

TEST(PlantCommandBuffer, HorizonEntriesTakeOverThenHoldThenFallBack) {
  // apply 1000, dt 100, horizon {2, 3, 4}, valid 1000: u on [1000, 1100), 2 on [1100, 1200),
  // 3 on [1200, 1300), 4 held on [1300, 2000), safe from 2000.
  CommandBuffer b = make();
  ASSERT_EQ(b.submit(cmd(1, 1000, 1.0, 1000, {2.0, 3.0, 4.0}, 100), 0), SubmitResult::kAccepted);
  EXPECT_EQ(b.at(1000)[0], 1.0);
  EXPECT_EQ(b.at(1099)[0], 1.0);
  EXPECT_EQ(b.next_change_us(), 1100);
  EXPECT_EQ(b.at(1100)[0], 2.0);
  EXPECT_EQ(b.applied().horizon_index, 1U);
  EXPECT_EQ(b.applied().since_us, 1100);
  EXPECT_EQ(b.applied().t_us, 1000);  // the echo names the command, not the entry
  EXPECT_EQ(b.at(1250)[0], 3.0);
  EXPECT_EQ(b.at(1300)[0], 4.0);
  EXPECT_EQ(b.applied().horizon_index, 3U);
  EXPECT_EQ(b.next_change_us(), 2000);
  EXPECT_EQ(b.at(1999)[0], 4.0);
  EXPECT_FALSE(b.applied().fallback);
  EXPECT_EQ(b.at(2000)[0], 0.0);
  EXPECT_TRUE(b.applied().fallback);
  EXPECT_EQ(b.applied().seq, 1U);
  EXPECT_EQ(b.applied().since_us, 2000);
  EXPECT_EQ(b.counters().horizon_steps_used, 3U);
  EXPECT_EQ(b.counters().fallbacks, 1U);
  EXPECT_EQ(b.next_change_us(), kNever);
}

// The end-of-horizon rules, all on one command: apply 1000, dt 100, horizon {2, 3, 4}: u on
// [1000, 1100), 2, 3, then the last entry 4 on [1300, 1400); the horizon ends at
// r + (H + 1) dt = 1000 + 4 * 100 = 1400.
Command planned(std::int64_t valid_us) { return cmd(1, 1000, 1.0, valid_us, {2.0, 3.0, 4.0}, 100); }

TEST(PlantCommandBuffer, DefaultRuleRampsOver200Ms) {
  const CommandBufferConfig c;
  EXPECT_EQ(c.end_of_horizon, EndOfHorizon::kRamp);
  EXPECT_EQ(c.ramp_us, 200000);
  EXPECT_STREQ(to_string(c.end_of_horizon), "ramp");
}

TEST(PlantCommandBuffer, HoldKeepsTheLastEntryUntilTheValidityEnds) {
  CommandBuffer b = make(-2.0, EndOfHorizon::kHold);
  ASSERT_EQ(b.submit(planned(2000), 0), SubmitResult::kAccepted);
  EXPECT_EQ(b.at(1400)[0], 4.0);  // past the horizon's end, the last entry
  EXPECT_EQ(b.at(2999)[0], 4.0);  // until r + valid = 3000
  EXPECT_EQ(b.applied().end_step, 0U);
  EXPECT_EQ(b.counters().horizon_ends, 0U);  // hold never leaves the horizon
  EXPECT_EQ(b.at(3000)[0], -2.0);
  EXPECT_TRUE(b.applied().fallback);
}

TEST(PlantCommandBuffer, SafeAppliesTheSafeCommandRightAfterTheLastEntrysStep) {
  CommandBuffer b = make(-2.0, EndOfHorizon::kSafe);
  ASSERT_EQ(b.submit(planned(2000), 0), SubmitResult::kAccepted);
  EXPECT_EQ(b.at(1399)[0], 4.0);  // the last entry's step [1300, 1400) is still its own
  EXPECT_EQ(b.next_change_us(), 1400);
  EXPECT_EQ(b.at(1400)[0], -2.0);  // the horizon's end: the safe command
  // Still the command in force (echoed), not a fallback: it is what the command asked for.
  EXPECT_FALSE(b.applied().fallback);
  EXPECT_EQ(b.applied().seq, 1U);
  EXPECT_EQ(b.applied().horizon_index, 3U);
  EXPECT_EQ(b.applied().end_step, 1U);
  EXPECT_EQ(b.applied().since_us, 1400);
  EXPECT_EQ(b.counters().horizon_ends, 1U);
  EXPECT_EQ(b.next_change_us(), 3000);  // only the expiry is left
  EXPECT_EQ(b.at(3000)[0], -2.0);
  EXPECT_TRUE(b.applied().fallback);
  EXPECT_EQ(b.counters().fallbacks, 1U);
}

TEST(PlantCommandBuffer, RampStepsLinearlyToTheSafeCommand) {
  // Ramp 400 us from the last entry 4 at the horizon's end 1400 to the safe command -2 at
  // 1800; each 100 us step applies the line at its own end: 4 + (-2 - 4) m 100 / 400, i.e.
  // 2.5, 1, -0.5 on steps m = 1, 2, 3 and the safe command from m = 4 (1700).
  CommandBuffer b = make(-2.0, EndOfHorizon::kRamp, 400);
  ASSERT_EQ(b.submit(planned(2000), 0), SubmitResult::kAccepted);
  EXPECT_EQ(b.at(1399)[0], 4.0);
  EXPECT_EQ(b.at(1400)[0], 2.5);
  EXPECT_EQ(b.applied().end_step, 1U);
  EXPECT_FALSE(b.applied().fallback);
  EXPECT_EQ(b.next_change_us(), 1500);
  // The ramp's midpoint (the line at 1600) is the mean of the last entry and the safe
  // command: (4 + -2) / 2 = 1.
  EXPECT_EQ(b.at(1599)[0], 1.0);
  EXPECT_EQ(b.at(1600)[0], -0.5);
  EXPECT_EQ(b.at(1700)[0], -2.0);
  EXPECT_EQ(b.applied().end_step, 4U);
  EXPECT_EQ(b.applied().since_us, 1700);
  EXPECT_EQ(b.next_change_us(), 3000);  // ramp done; the expiry at r + valid is left
  EXPECT_FALSE(b.applied().fallback);
  EXPECT_EQ(b.counters().horizon_ends, 1U);
  EXPECT_EQ(b.counters().horizon_steps_used, 3U);  // the ramp steps are not horizon entries
}

TEST(PlantCommandBuffer, RampTimeNotAMultipleOfTheStepEndsOnTheSafeCommand) {
  // 250 us in 100 us steps: ceil(250 / 100) = 3 steps, fractions 0.4, 0.8, then the safe
  // command exactly: 4 - 4 * 0.4 = 2.4, 4 - 4 * 0.8 = 0.8, 0.
  CommandBuffer b = make(0.0, EndOfHorizon::kRamp, 250);
  ASSERT_EQ(b.submit(planned(2000), 0), SubmitResult::kAccepted);
  EXPECT_DOUBLE_EQ(b.at(1400)[0], 2.4);
  EXPECT_DOUBLE_EQ(b.at(1500)[0], 0.8);
  EXPECT_EQ(b.at(1600)[0], 0.0);
  EXPECT_EQ(b.next_change_us(), 3000);
}

TEST(PlantCommandBuffer, RampNoLongerThanOneStepIsTheSafeRule) {
  // 100 us (= dt) and 0: the first step's fraction is already 1.
  for (std::int64_t ramp : {std::int64_t{100}, std::int64_t{0}}) {
    CommandBuffer b = make(-2.0, EndOfHorizon::kRamp, ramp);
    ASSERT_EQ(b.submit(planned(2000), 0), SubmitResult::kAccepted);
    EXPECT_EQ(b.at(1399)[0], 4.0) << ramp;
    EXPECT_EQ(b.at(1400)[0], -2.0) << ramp;
    EXPECT_EQ(b.next_change_us(), 3000) << ramp;
  }
}

TEST(PlantCommandBuffer, ValidityEndCutsTheRampShort) {
  // valid 550: expiry 1550, inside the ramp's second step [1500, 1600).
  CommandBuffer b = make(-2.0, EndOfHorizon::kRamp, 400);
  ASSERT_EQ(b.submit(planned(550), 0), SubmitResult::kAccepted);
  EXPECT_EQ(b.at(1500)[0], 1.0);  // step 2 of the ramp test above
  EXPECT_EQ(b.next_change_us(), 1550);
  EXPECT_EQ(b.at(1550)[0], -2.0);
  EXPECT_TRUE(b.applied().fallback);
  EXPECT_EQ(b.counters().fallbacks, 1U);
  EXPECT_EQ(b.next_change_us(), kNever);
}

TEST(PlantCommandBuffer, LateCommandStartsAtTheRampStepDueNow) {
  // Arrives at 1550 for apply_at 1000: index (1550 - 1000) / 100 = 5 = H + 2, ramp step 2.
  CommandBuffer b = make(-2.0, EndOfHorizon::kRamp, 400);
  ASSERT_EQ(b.submit(planned(2000), 1550), SubmitResult::kAccepted);
  EXPECT_EQ(b.current()[0], 1.0);
  EXPECT_EQ(b.applied().end_step, 2U);
  EXPECT_EQ(b.counters().horizon_ends, 1U);
  EXPECT_EQ(b.next_change_us(), 1600);
  EXPECT_EQ(b.at(1600)[0], -0.5);
  EXPECT_EQ(b.counters().horizon_ends, 1U);  // once per command
}

TEST(PlantCommandBuffer, NewerCommandEndsTheRamp) {
  CommandBuffer b = make(-2.0, EndOfHorizon::kRamp, 400);
  ASSERT_EQ(b.submit(planned(2000), 0), SubmitResult::kAccepted);
  EXPECT_EQ(b.at(1450)[0], 2.5);
  ASSERT_EQ(b.submit(cmd(2, 0, 7.0, 1000), 1450), SubmitResult::kAccepted);
  EXPECT_EQ(b.current()[0], 7.0);
  EXPECT_EQ(b.applied().end_step, 0U);
  EXPECT_EQ(b.applied().horizon_index, 0U);
}

TEST(PlantCommandBuffer, WithoutAHorizonTheCommandIsHeldForItsValidityUnderEveryRule) {
  // No horizon, no step length: the command has no end before its validity.
  for (EndOfHorizon rule : {EndOfHorizon::kHold, EndOfHorizon::kRamp, EndOfHorizon::kSafe}) {
    CommandBuffer b = make(-2.0, rule, 400);
    ASSERT_EQ(b.submit(cmd(1, 1000, 5.0, 1000), 0), SubmitResult::kAccepted);
    EXPECT_EQ(b.at(1999)[0], 5.0) << to_string(rule);
    EXPECT_EQ(b.at(2000)[0], -2.0) << to_string(rule);
    EXPECT_TRUE(b.applied().fallback) << to_string(rule);
  }
}

TEST(PlantCommandBuffer, VectorInputsRampElementWise) {
  CommandBufferConfig cfg;
  cfg.nu = 2;
  cfg.safe_u = Vec{0.0, 10.0};
  cfg.end_of_horizon = EndOfHorizon::kRamp;
  cfg.ramp_us = 200;
  CommandBuffer b(cfg);
  Command c;
  c.seq = 1;
  c.apply_at_us = 1000;
  c.u = Vec{1.0, 1.0};
  c.horizon_u = Rows{Vec{4.0, 2.0}};
  c.horizon_dt_us = 100;
  c.valid_us = 1000;
  ASSERT_EQ(b.submit(c, 0), SubmitResult::kAccepted);
  // Horizon end 1000 + 2 * 100 = 1200; step 1, fraction 100 / 200 = 0.5: the means
  // (4 + 0) / 2 = 2 and (2 + 10) / 2 = 6; step 2: the safe command.
  EXPECT_EQ(b.at(1200), (Vec{2.0, 6.0}));
  EXPECT_EQ(b.at(1300), (Vec{0.0, 10.0}));
}

TEST(PlantCommandBuffer, HorizonStepsAreCountedEvenWhenAtIsCalledRarely) {
  CommandBuffer b = make();
  b.submit(cmd(1, 1000, 1.0, 1000, {2.0, 3.0, 4.0}, 100), 0);
  EXPECT_EQ(b.at(1350)[0], 4.0);
  EXPECT_EQ(b.counters().horizon_steps_used, 3U);
  EXPECT_EQ(b.applied().since_us, 1300);
}

TEST(PlantCommandBuffer, NewerCommandEndsTheHorizon) {
  CommandBuffer b = make();
  b.submit(cmd(1, 1000, 1.0, 1000, {2.0, 3.0, 4.0}, 100), 0);
  b.submit(cmd(2, 1150, 9.0, 1000), 1050);
  EXPECT_EQ(b.at(1149)[0], 2.0);
  EXPECT_EQ(b.at(1150)[0], 9.0);
  EXPECT_EQ(b.at(1300)[0], 9.0);  // no entry of command 1 comes back
  EXPECT_EQ(b.applied().seq, 2U);
  EXPECT_EQ(b.counters().horizon_steps_used, 1U);
}

TEST(PlantCommandBuffer, LateCommandStartsAtTheHorizonEntryDueNow) {
  // apply 1000, dt 100, arrives 1250: entry 1 (due 1200) is in force at once.
  CommandBuffer b = make();
  ASSERT_EQ(b.submit(cmd(1, 1000, 1.0, 1000, {2.0, 3.0, 4.0}, 100), 1250), SubmitResult::kAccepted);
  EXPECT_EQ(b.current()[0], 3.0);
  EXPECT_EQ(b.applied().horizon_index, 2U);
  EXPECT_EQ(b.applied().t_us, 1250);
  EXPECT_EQ(b.counters().late_applied, 1U);
  EXPECT_EQ(b.counters().horizon_steps_used, 1U);
  EXPECT_EQ(b.at(1300)[0], 4.0);
}

TEST(PlantCommandBuffer, StaleSeqIsRejectedAndChangesNothing) {
  CommandBuffer b = make();
  ASSERT_EQ(b.submit(cmd(5, 0, 1.0, 10000), 100), SubmitResult::kAccepted);
  EXPECT_EQ(b.submit(cmd(5, 0, 7.0, 10000), 200), SubmitResult::kStale);  // duplicate
  EXPECT_EQ(b.submit(cmd(3, 0, 8.0, 10000), 300), SubmitResult::kStale);  // older
  EXPECT_EQ(b.at(400)[0], 1.0);
  EXPECT_EQ(b.applied().seq, 5U);
  EXPECT_EQ(b.counters().stale, 2U);
  EXPECT_EQ(b.counters().accepted, 1U);
  EXPECT_EQ(b.submit(cmd(6, 0, 2.0, 10000), 500), SubmitResult::kAccepted);
  EXPECT_EQ(b.current()[0], 2.0);
}

TEST(PlantCommandBuffer, SeqZeroIsAValidFirstCommand) {
  CommandBuffer b = make();
  EXPECT_EQ(b.submit(cmd(0, 0, 1.0, 100), 0), SubmitResult::kAccepted);
  EXPECT_EQ(b.submit(cmd(0, 0, 1.0, 100), 10), SubmitResult::kStale);
}

TEST(PlantCommandBuffer, FallbackAfterValidityAndRecoveryOnANewCommand) {
  CommandBuffer b = make(-1.0);
  b.submit(cmd(1, 100, 5.0, 400), 0);
  EXPECT_EQ(b.at(499)[0], 5.0);
  EXPECT_EQ(b.at(500)[0], -1.0);
  EXPECT_TRUE(b.applied().fallback);
  EXPECT_EQ(b.at(5000)[0], -1.0);
  EXPECT_EQ(b.counters().fallbacks, 1U);  // counted once per entry into fallback
  ASSERT_EQ(b.submit(cmd(2, 6000, 6.0, 400), 5500), SubmitResult::kAccepted);
  EXPECT_EQ(b.at(5999)[0], -1.0);
  EXPECT_EQ(b.at(6000)[0], 6.0);
  EXPECT_FALSE(b.applied().fallback);
  EXPECT_EQ(b.applied().seq, 2U);
  EXPECT_EQ(b.at(6400)[0], -1.0);
  EXPECT_EQ(b.counters().fallbacks, 2U);
}

TEST(PlantCommandBuffer, NextCommandAtTheExpiryInstantPreventsFallback) {
  CommandBuffer b = make();
  b.submit(cmd(1, 100, 5.0, 400), 0);   // expires at 500
  b.submit(cmd(2, 500, 6.0, 400), 10);  // takes effect at 500
  EXPECT_EQ(b.at(500)[0], 6.0);
  EXPECT_FALSE(b.applied().fallback);
  EXPECT_EQ(b.counters().fallbacks, 0U);
}

TEST(PlantCommandBuffer, PipelinedCommandsTakeEffectInTurn) {
  // Three commands in flight at once (apply times beyond the next arrival), as with a
  // buffering margin larger than the control period.
  CommandBuffer b = make();
  b.submit(cmd(1, 100, 1.0, 1000), 0);
  b.submit(cmd(2, 140, 2.0, 1000), 10);
  b.submit(cmd(3, 180, 3.0, 1000), 20);
  EXPECT_EQ(b.pending(), 3U);
  EXPECT_EQ(b.at(120)[0], 1.0);
  EXPECT_EQ(b.at(150)[0], 2.0);
  EXPECT_EQ(b.applied().t_us, 140);
  EXPECT_EQ(b.at(200)[0], 3.0);
  EXPECT_EQ(b.counters().superseded, 0U);
}

TEST(PlantCommandBuffer, OlderCommandWithALaterApplyTimeIsSuperseded) {
  CommandBuffer b = make();
  b.submit(cmd(1, 200, 1.0, 1000), 0);
  b.submit(cmd(2, 100, 2.0, 1000), 10);
  EXPECT_EQ(b.at(100)[0], 2.0);
  EXPECT_EQ(b.at(250)[0], 2.0);
  EXPECT_EQ(b.applied().seq, 2U);
  EXPECT_EQ(b.counters().superseded, 1U);
}

TEST(PlantCommandBuffer, ExpiredOnArrivalIsRejected) {
  CommandBuffer b = make();
  EXPECT_EQ(b.submit(cmd(1, 100, 1.0, 50), 150), SubmitResult::kExpired);
  EXPECT_EQ(b.counters().expired, 1U);
  EXPECT_FALSE(b.applied().has_command);
  // Not accepted, so seq 1 is still fresh.
  EXPECT_EQ(b.submit(cmd(1, 0, 1.0, 50), 160), SubmitResult::kAccepted);
}

TEST(PlantCommandBuffer, InvalidCommandsAreRejectedAndCounted) {
  CommandBufferConfig cfg;
  cfg.nu = 2;
  cfg.max_horizon = 2;
  CommandBuffer b(cfg);
  Command good;
  good.seq = 1;
  good.u = Vec{1.0, 2.0};
  good.valid_us = 100;
  Command c = good;
  c.u = Vec{1.0};
  EXPECT_EQ(b.submit(c, 0), SubmitResult::kInvalid);  // wrong size
  c = good;
  c.u[1] = std::nan("");
  EXPECT_EQ(b.submit(c, 0), SubmitResult::kInvalid);  // NaN
  c = good;
  c.valid_us = 0;
  EXPECT_EQ(b.submit(c, 0), SubmitResult::kInvalid);  // no validity
  c = good;
  c.horizon_u = Rows{{1, 1}, {2, 2}, {3, 3}};
  c.horizon_dt_us = 10;
  EXPECT_EQ(b.submit(c, 0), SubmitResult::kInvalid);  // longer than max_horizon
  c.horizon_u.pop_back();
  c.horizon_dt_us = 0;
  EXPECT_EQ(b.submit(c, 0), SubmitResult::kInvalid);  // horizon without a step
  c.horizon_u = Rows{{1.0}};
  c.horizon_dt_us = 10;
  EXPECT_EQ(b.submit(c, 0), SubmitResult::kInvalid);  // horizon entry of the wrong size
  c = good;
  c.apply_at_us = -5;
  EXPECT_EQ(b.submit(c, 0), SubmitResult::kInvalid);
  EXPECT_EQ(b.counters().invalid, 7U);
  EXPECT_EQ(b.counters().accepted, 0U);
  EXPECT_EQ(b.submit(good, 0), SubmitResult::kAccepted);  // invalid ones did not bump seq
  EXPECT_EQ(b.current(), (std::vector<double>{1.0, 2.0}));
}

TEST(PlantCommandBuffer, FullPendingQueueDropsTheOldestWaitingCommand) {
  CommandBufferConfig cfg;
  cfg.max_pending = 2;
  CommandBuffer b(cfg);
  b.submit(cmd(1, 100, 1.0, 1000), 0);
  b.submit(cmd(2, 200, 2.0, 1000), 0);
  b.submit(cmd(3, 300, 3.0, 1000), 0);
  EXPECT_EQ(b.counters().overflow, 1U);
  EXPECT_EQ(b.pending(), 2U);
  EXPECT_EQ(b.at(150)[0], 0.0);  // command 1 was dropped
  EXPECT_EQ(b.at(200)[0], 2.0);
  EXPECT_EQ(b.at(300)[0], 3.0);
}

TEST(PlantCommandBuffer, TimeNeverRunsBackwards) {
  CommandBuffer b = make();
  b.submit(cmd(1, 100, 1.0, 1000), 0);
  EXPECT_EQ(b.at(500)[0], 1.0);
  EXPECT_EQ(b.at(50)[0], 1.0);  // a past time reads the present
  EXPECT_EQ(b.now_us(), 500);
  // An arrival stamped in the past arrives now: apply_at 0 takes effect at 500.
  b.submit(cmd(2, 0, 2.0, 1000), 10);
  EXPECT_EQ(b.applied().t_us, 500);
}

TEST(PlantCommandBuffer, VectorInputsAndConfiguredSafeCommand) {
  CommandBufferConfig cfg;
  cfg.nu = 3;
  cfg.safe_u = Vec{0.1, 0.2, 0.3};
  CommandBuffer b(cfg);
  EXPECT_EQ(b.at(0), cfg.safe_u);
  Command c;
  c.seq = 1;
  c.u = Vec{1, 2, 3};
  c.horizon_dt_us = 10;
  c.horizon_u = Rows{{4, 5, 6}};
  c.valid_us = 100;
  b.submit(c, 0);
  EXPECT_EQ(b.at(5), (std::vector<double>{1, 2, 3}));
  EXPECT_EQ(b.at(10), (std::vector<double>{4, 5, 6}));
  EXPECT_EQ(b.at(100), cfg.safe_u);
}

TEST(PlantCommandBuffer, SubmitAndAtDoNotAllocate) {
  CommandBufferConfig cfg;
  cfg.nu = 2;
  cfg.max_horizon = 8;
  cfg.max_pending = 4;
  CommandBuffer b(cfg);
  std::vector<Command> cmds;
  for (std::uint64_t i = 1; i <= 500; ++i) {
    Command c;
    c.seq = i;
    c.apply_at_us = static_cast<std::int64_t>(i) * 40000 + 60000;
    c.u = Vec{1.0 * static_cast<double>(i), 2.0};
    c.horizon_dt_us = 40000;
    c.horizon_u.assign(8, {3.0, 4.0});
    c.valid_us = 400000;
    cmds.push_back(c);
  }
  test::start_counting_allocations();
  double sum = 0.0;
  for (std::size_t i = 0; i < cmds.size(); ++i) {
    const std::int64_t t = static_cast<std::int64_t>(i + 1) * 40000;
    if (i % 7 != 3) b.submit(cmds[i], t);  // some lost, so the horizon is used
    for (std::int64_t k = 0; k < 4; ++k) sum += b.at(t + k * 10000)[0];
  }
  EXPECT_EQ(test::stop_counting_allocations(), 0);
  EXPECT_GT(sum, 0.0);
  EXPECT_GT(b.counters().horizon_steps_used, 0U);
  // Sanity check that the counter counts: a vector allocation is seen.
  test::start_counting_allocations();
  std::vector<double>* v = new std::vector<double>(3);
  EXPECT_GE(test::stop_counting_allocations(), 1);
  delete v;
}

std::string error_of(const CommandBufferConfig& c) {
  try {
    CommandBuffer b(c);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(PlantCommandBuffer, BadConfigNamesTheField) {
  CommandBufferConfig c;
  c.nu = 0;
  EXPECT_EQ(error_of(c), "command_buffer.nu = 0 is outside the allowed range [1, 64]");
  c = CommandBufferConfig{};
  c.nu = 2;
  c.safe_u = Vec{1.0};
  EXPECT_NE(error_of(c).find("command_buffer.safe_u"), std::string::npos);
  c.safe_u = Vec{1.0, INFINITY};
  EXPECT_NE(error_of(c).find("command_buffer.safe_u[1] = inf"), std::string::npos);
  c = CommandBufferConfig{};
  c.max_pending = 0;
  EXPECT_NE(error_of(c).find("command_buffer.max_pending = 0"), std::string::npos);
  c = CommandBufferConfig{};
  c.ramp_us = -1;
  EXPECT_EQ(error_of(c),
            "command_buffer.ramp_us = -1 is outside the allowed range [0, 3600000000]");
  c = CommandBufferConfig{};
  c.end_of_horizon = static_cast<EndOfHorizon>(7);
  EXPECT_EQ(error_of(c), "command_buffer.end_of_horizon = 7 must be hold, ramp or safe");
  EXPECT_EQ(error_of(CommandBufferConfig{}), "");
}

}  // namespace
}  // namespace aemc::plant
