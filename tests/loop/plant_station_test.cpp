// Tests of loop::PlantStation: the command buffer's changes reach the model at their own
// instants, the echo and the seq of each sample, and no allocation after construction.
#include "aemc/loop/plant_station.h"

#include <gtest/gtest.h>

#include <cstdint>
#include <limits>
#include <vector>

#include "alloc_counter.h"

namespace aemc::loop {
namespace {

constexpr std::int64_t kNever = std::numeric_limits<std::int64_t>::max();
constexpr std::int64_t kOffset = 1'000'000;  // plant clock = host time + 1 s
constexpr double kSafe = -1.0;

// Records every call with the model's time, so a test sees when each input took over.
class RecordingModel : public PlantModel {
 public:
  struct Input {
    std::int64_t t_us;
    double u;
  };
  void AdvanceTo(std::int64_t t_us) override {
    EXPECT_GE(t_us, now_us) << "integrated backwards";
    now_us = t_us;
  }
  void SetInput(const std::vector<double>& u) override {
    ASSERT_EQ(u.size(), 1u);
    inputs.push_back({now_us, u[0]});
  }
  std::int64_t now_us = std::numeric_limits<std::int64_t>::min();
  std::vector<Input> inputs;
};

StationConfig Config() {
  StationConfig c;
  c.buffer.nu = 1;
  c.buffer.safe_u = std::vector<double>{kSafe};
  c.buffer.max_horizon = 8;
  c.clock_offset_us = kOffset;
  return c;
}

// apply_at_us is on the plant clock (0: on arrival).
Command Cmd(std::uint64_t seq, std::int64_t apply_at_us, double u, std::int64_t valid_us,
            const std::vector<double>& horizon = {}, std::int64_t dt_us = 0) {
  Command c;
  c.seq = seq;
  c.apply_at_us = apply_at_us;
  c.u = control::VecU::Constant(1, u);
  c.valid_us = valid_us;
  c.horizon_dt_us = dt_us;
  c.horizon.resize(1, static_cast<Eigen::Index>(horizon.size()));
  for (std::size_t k = 0; k < horizon.size(); ++k) {
    c.horizon(0, static_cast<Eigen::Index>(k)) = horizon[k];
  }
  return c;
}

control::VecY Y(double y) { return control::VecY::Constant(1, y); }

TEST(LoopPlantStation, SafeCommandUntilTheFirstCommandAndNoEcho) {
  RecordingModel model;
  PlantStation st(Config(), &model);
  EXPECT_EQ(st.NextEventUs(), kNever);
  const Measurement m = st.Sample(0, Y(0.5));
  ASSERT_EQ(model.inputs.size(), 1u);  // the first Advance sets the safe command
  EXPECT_EQ(model.inputs[0].t_us, 0);
  EXPECT_EQ(model.inputs[0].u, kSafe);
  EXPECT_FALSE(m.has_applied);
  EXPECT_FALSE(st.applied().has_command);
}

TEST(LoopPlantStation, CommandTakesEffectAtItsApplyTime) {
  RecordingModel model;
  PlantStation st(Config(), &model);
  st.Advance(0);
  EXPECT_EQ(st.OnCommand(Cmd(1, kOffset + 10'000, 2.0, 100'000), 1'000),
            plant::SubmitResult::kAccepted);
  EXPECT_EQ(st.NextEventUs(), 10'000);  // host time of the apply time
  EXPECT_EQ(st.input()[0], kSafe);
  st.Advance(20'000);
  ASSERT_EQ(model.inputs.size(), 2u);
  EXPECT_EQ(model.inputs[1].t_us, 10'000);  // at the instant, not at 20 ms
  EXPECT_EQ(model.inputs[1].u, 2.0);
  EXPECT_EQ(model.now_us, 20'000);
  EXPECT_EQ(st.applied().seq, 1u);
  EXPECT_EQ(st.applied().t_us, kOffset + 10'000);
  EXPECT_EQ(st.counters().late_applied, 0u);
}

TEST(LoopPlantStation, ApplyAtZeroTakesEffectOnArrival) {
  RecordingModel model;
  PlantStation st(Config(), &model);
  st.Advance(0);
  st.OnCommand(Cmd(1, 0, 3.0, 100'000), 5'000);
  ASSERT_EQ(model.inputs.size(), 2u);
  EXPECT_EQ(model.inputs[1].t_us, 5'000);
  EXPECT_EQ(model.inputs[1].u, 3.0);
  EXPECT_EQ(st.applied().t_us, kOffset + 5'000);
  EXPECT_EQ(st.NextEventUs(), 105'000);  // its expiry: arrival + valid
}

TEST(LoopPlantStation, LateCommandTakesEffectAtArrivalAndIsCounted) {
  RecordingModel model;
  PlantStation st(Config(), &model);
  st.Advance(0);
  st.OnCommand(Cmd(1, kOffset + 2'000, 4.0, 100'000), 5'000);
  ASSERT_EQ(model.inputs.size(), 2u);
  EXPECT_EQ(model.inputs[1].t_us, 5'000);
  EXPECT_EQ(st.applied().t_us, kOffset + 5'000);
  EXPECT_EQ(st.counters().late_applied, 1u);
  // Still expires relative to its apply time, not its arrival.
  EXPECT_EQ(st.NextEventUs(), 102'000);
}

StationConfig HoldConfig() {
  StationConfig c = Config();
  c.buffer.end_of_horizon = plant::EndOfHorizon::kHold;
  return c;
}

TEST(LoopPlantStation, HorizonStepsEachAtItsInstantThenHoldThenSafe) {
  RecordingModel model;
  PlantStation st(HoldConfig(), &model);
  st.Advance(0);
  st.OnCommand(Cmd(1, kOffset + 10'000, 1.0, 50'000, {2.0, 3.0}, 1'000), 0);
  EXPECT_EQ(st.NextEventUs(), 10'000);
  st.Advance(10'500);
  EXPECT_EQ(st.NextEventUs(), 11'000);  // the first horizon entry
  st.Advance(100'000);                  // one call over every change
  ASSERT_EQ(model.inputs.size(), 5u);
  const std::vector<RecordingModel::Input> want = {
      {0, kSafe}, {10'000, 1.0}, {11'000, 2.0}, {12'000, 3.0}, {60'000, kSafe}};
  for (std::size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(model.inputs[i].t_us, want[i].t_us) << i;
    EXPECT_EQ(model.inputs[i].u, want[i].u) << i;
  }
  EXPECT_EQ(st.counters().horizon_steps_used, 2u);
  EXPECT_EQ(st.counters().fallbacks, 1u);
  EXPECT_EQ(st.NextEventUs(), kNever);
}

TEST(LoopPlantStation, ExpiryFallsBackToTheSafeCommandAndDropsTheEcho) {
  RecordingModel model;
  PlantStation st(Config(), &model);
  st.OnCommand(Cmd(7, 0, 2.5, 30'000), 0);
  const Measurement before = st.Sample(29'999, Y(0.0));
  ASSERT_TRUE(before.has_applied);
  EXPECT_EQ(before.applied.seq, 7u);
  EXPECT_EQ(before.applied.t_us, kOffset);
  const Measurement after = st.Sample(30'000, Y(0.0));
  EXPECT_FALSE(after.has_applied);  // the safe command is in force, no server command
  EXPECT_TRUE(st.applied().fallback);
  EXPECT_EQ(st.applied().seq, 7u);  // the buffer still names the last command
  EXPECT_EQ(model.inputs.back().t_us, 30'000);
  EXPECT_EQ(model.inputs.back().u, kSafe);
  EXPECT_EQ(st.input()[0], kSafe);
  // A newer command recovers.
  st.OnCommand(Cmd(8, 0, 1.5, 30'000), 40'000);
  const Measurement recovered = st.Sample(41'000, Y(0.0));
  ASSERT_TRUE(recovered.has_applied);
  EXPECT_EQ(recovered.applied.seq, 8u);
  EXPECT_EQ(recovered.applied.t_us, kOffset + 40'000);
}

TEST(LoopPlantStation, StaleAndExpiredCommandsAreRejectedWithoutTouchingTheModel) {
  RecordingModel model;
  PlantStation st(Config(), &model);
  EXPECT_EQ(st.OnCommand(Cmd(5, 0, 1.0, 100'000), 0), plant::SubmitResult::kAccepted);
  const std::size_t n = model.inputs.size();
  EXPECT_EQ(st.OnCommand(Cmd(5, 0, 9.0, 100'000), 1'000), plant::SubmitResult::kStale);
  EXPECT_EQ(st.OnCommand(Cmd(4, 0, 9.0, 100'000), 2'000), plant::SubmitResult::kStale);
  EXPECT_EQ(st.OnCommand(Cmd(6, kOffset + 1'000, 9.0, 1'000), 3'000),
            plant::SubmitResult::kExpired);
  EXPECT_EQ(st.counters().stale, 2u);
  EXPECT_EQ(st.counters().expired, 1u);
  EXPECT_EQ(model.inputs.size(), n);
  EXPECT_EQ(st.input()[0], 1.0);
  EXPECT_EQ(st.applied().seq, 5u);
}

TEST(LoopPlantStation, InvalidCommandsAreRejected) {
  PlantStation st(Config(), nullptr);
  Command wrong_rows = Cmd(1, 0, 1.0, 100'000);
  wrong_rows.horizon = control::HorizonMat::Zero(2, 3);  // nu = 1
  wrong_rows.horizon_dt_us = 1'000;
  EXPECT_EQ(st.OnCommand(wrong_rows, 0), plant::SubmitResult::kInvalid);
  Command too_long = Cmd(2, 0, 1.0, 100'000, std::vector<double>(9, 1.0), 1'000);  // max 8
  EXPECT_EQ(st.OnCommand(too_long, 0), plant::SubmitResult::kInvalid);
  Command wrong_nu = Cmd(3, 0, 1.0, 100'000);
  wrong_nu.u = control::VecU::Zero(2);
  EXPECT_EQ(st.OnCommand(wrong_nu, 0), plant::SubmitResult::kInvalid);
  EXPECT_EQ(st.counters().invalid, 3u);
  EXPECT_EQ(st.OnCommand(Cmd(1, 0, 1.0, 100'000), 0), plant::SubmitResult::kAccepted);
}

TEST(LoopPlantStation, SampleCarriesSeqStampChannelOutputsAndEcho) {
  PlantStation st(Config(), nullptr);
  EXPECT_EQ(st.next_seq(), 1u);
  const Measurement m1 = st.Sample(1'000, Y(0.25), 2);
  EXPECT_EQ(m1.seq, 1u);
  EXPECT_EQ(m1.t_us, kOffset + 1'000);
  EXPECT_EQ(m1.channel, 2);
  ASSERT_EQ(m1.y.size(), 1);
  EXPECT_EQ(m1.y(0), 0.25);
  EXPECT_FALSE(m1.has_ticks);
  EXPECT_FALSE(m1.has_applied);
  st.OnCommand(Cmd(42, kOffset + 1'500, 1.0, 100'000), 1'200);
  const Measurement m2 = st.Sample(1'499, Y(0.0));
  EXPECT_EQ(m2.seq, 2u);
  EXPECT_FALSE(m2.has_applied);  // not yet in force
  const Measurement m3 = st.Sample(1'500, Y(0.0));
  EXPECT_EQ(m3.seq, 3u);
  ASSERT_TRUE(m3.has_applied);
  EXPECT_EQ(m3.applied.seq, 42u);
  EXPECT_EQ(m3.applied.t_us, kOffset + 1'500);
  EXPECT_EQ(st.next_seq(), 4u);
}

TEST(LoopPlantStation, SampleTicksStampsTheRawCounter) {
  PlantStation st(Config(), nullptr);
  const Measurement m = st.SampleTicks(2'000, 65'535, Y(0.0524));
  EXPECT_EQ(m.seq, 1u);
  EXPECT_TRUE(m.has_ticks);
  EXPECT_EQ(m.ticks, 65'535u);
  EXPECT_EQ(m.t_us, kOffset + 2'000);
  EXPECT_EQ(st.SampleTicks(3'000, 0, Y(0.0)).seq, 2u);
}

TEST(LoopPlantStation, TimeNeverGoesBackwards) {
  RecordingModel model;
  PlantStation st(Config(), &model);
  st.Advance(10'000);
  const Measurement m = st.Sample(5'000, Y(0.0));  // acts at the latest time
  EXPECT_EQ(m.t_us, kOffset + 10'000);
  EXPECT_EQ(st.now_us(), 10'000);
  st.OnCommand(Cmd(1, 0, 2.0, 100'000), 1'000);
  EXPECT_EQ(st.applied().t_us, kOffset + 10'000);
  EXPECT_EQ(model.inputs.back().t_us, 10'000);
}

// The ramp's steps reach the model each at its own instant too. Horizon end 10000 + 3 * 1000 =
// 13000; ramp 2000 us in 1000 us steps: 3 + (kSafe - 3) * 1000 / 2000 = (3 + kSafe) / 2 on
// [13000, 14000), then the safe command (the buffer's own values: no new change at expiry).
TEST(LoopPlantStation, RampStepsEachAtItsInstant) {
  RecordingModel model;
  StationConfig c = Config();
  c.buffer.end_of_horizon = plant::EndOfHorizon::kRamp;
  c.buffer.ramp_us = 2'000;
  PlantStation st(c, &model);
  st.Advance(0);
  st.OnCommand(Cmd(1, kOffset + 10'000, 1.0, 50'000, {2.0, 3.0}, 1'000), 0);
  st.Advance(100'000);
  const std::vector<RecordingModel::Input> want = {
      {0, kSafe}, {10'000, 1.0}, {11'000, 2.0}, {12'000, 3.0}, {13'000, (3.0 + kSafe) / 2},
      {14'000, kSafe}};
  ASSERT_EQ(model.inputs.size(), want.size());
  for (std::size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(model.inputs[i].t_us, want[i].t_us) << i;
    EXPECT_EQ(model.inputs[i].u, want[i].u) << i;
  }
  EXPECT_EQ(st.counters().horizon_ends, 1u);
  EXPECT_EQ(st.counters().fallbacks, 1u);  // at 60000, without a change of the input
}

TEST(LoopPlantStation, NextEventUsFollowsPendingThenHorizonThenExpiry) {
  PlantStation st(HoldConfig(), nullptr);
  st.OnCommand(Cmd(1, kOffset + 20'000, 1.0, 10'000, {2.0}, 4'000), 0);
  st.OnCommand(Cmd(2, kOffset + 40'000, 1.0, 10'000), 0);
  EXPECT_EQ(st.NextEventUs(), 20'000);
  st.Advance(20'000);
  EXPECT_EQ(st.NextEventUs(), 24'000);  // horizon entry
  st.Advance(24'000);
  EXPECT_EQ(st.NextEventUs(), 30'000);  // expiry of seq 1 before seq 2 is due
  st.Advance(30'000);
  EXPECT_TRUE(st.applied().fallback);
  EXPECT_EQ(st.NextEventUs(), 40'000);
  st.Advance(40'000);
  EXPECT_FALSE(st.applied().fallback);
  EXPECT_EQ(st.applied().seq, 2u);
  EXPECT_EQ(st.NextEventUs(), 50'000);
}

TEST(LoopPlantStation, NoAllocationAfterConstruction) {
  RecordingModel model;
  model.inputs.reserve(1'000);
  PlantStation st(Config(), &model);
  const Command with_horizon =
      Cmd(1, kOffset + 1'000, 1.0, 20'000, {2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0}, 500);
  Command next = with_horizon;
  const control::VecY y = Y(0.0);
  plant::test::start_counting_allocations();
  std::uint64_t seq = 1;
  for (std::int64_t t = 0; t < 200'000; t += 10'000) {
    next.seq = seq++;
    next.apply_at_us = kOffset + t + 1'000;
    st.OnCommand(next, t);
    const Measurement m = st.Sample(t + 5'000, y);
    (void)m;
    st.Advance(t + 7'000);
  }
  EXPECT_EQ(plant::test::stop_counting_allocations(), 0);
  EXPECT_EQ(st.counters().accepted, 20u);
}

}  // namespace
}  // namespace aemc::loop
