// proto <-> loop conversions at the loop core's fixed capacities: a horizon longer than
// control::kMaxHorizon (32) is refused by the codec's default limits and, should a wider codec
// pass one, becomes a command the plant's buffer rejects instead of a write past its storage.
#include "aemc/proto/loop_messages.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "aemc/control/history.h"
#include "aemc/proto/codec.h"

namespace aemc::proto {
namespace {

std::string CmdWithHorizon(int entries) {
  std::string u;
  for (int k = 0; k < entries; ++k) u += (k ? ",[" : "[") + std::to_string(k) + "]";
  return R"({"v":1,"seq":7,"in_reply_to":3,"t_us":1000,"apply_at_us":2000,"u":[0.5],)"
         R"("valid_us":1000000,"horizon":{"dt_us":40000,"u":[)" +
         u + "]}}";
}

TEST(LoopMessages, DefaultLimitsMatchTheLoopCoreHorizon) {
  EXPECT_EQ(Limits{}.max_horizon, static_cast<std::size_t>(control::kMaxHorizon));
  const auto ok = decode_cmd(CmdWithHorizon(32), Limits{});
  ASSERT_TRUE(ok.ok()) << to_string(ok.error());
  const auto too_long = decode_cmd(CmdWithHorizon(33), Limits{});
  ASSERT_FALSE(too_long.ok());
  EXPECT_NE(too_long.error().field.find("horizon.u"), std::string::npos)
      << to_string(too_long.error());
}

TEST(LoopMessages, AHorizonBeyondTheCapacityBecomesARejectedCommand) {
  Limits wide;
  wide.max_horizon = 64;
  const auto c = decode_cmd(CmdWithHorizon(40), wide);
  ASSERT_TRUE(c.ok()) << to_string(c.error());
  const loop::Command l = ToLoop(c.value());
  ASSERT_EQ(l.horizon.cols(), 1);
  EXPECT_TRUE(std::isnan(l.horizon(0, 0)));
  const loop::Command fits = ToLoop(decode_cmd(CmdWithHorizon(32), wide).value());
  ASSERT_EQ(fits.horizon.cols(), 32);
  EXPECT_EQ(fits.horizon(0, 31), 31.0);
}

}  // namespace
}  // namespace aemc::proto

namespace aemc::proto {
namespace {

// A loop checkpoint survives the wire exactly: ToWire, encode, decode, ToLoop, ToWire again.
TEST(LoopMessages, CheckpointSurvivesTheWire) {
  loop::LoopCheckpoint c;
  c.next_seq = 99;
  c.meas_seq = 7;
  c.shift_us = -3;
  c.delay_known = true;
  c.offset_down_us = -100;
  c.uplink_min_us = 400;
  c.loop_delay_us = 250;
  c.unit.last_T_s = 0.04;
  control::HistoryEntry h;
  h.t_us = 1000;
  h.y = 0.25;
  h.state.x = control::VecX::Constant(3, 1.0 / 3.0);
  h.state.e = -0.125;
  h.T_s = 0.04;
  c.unit.history = {h};
  c.unit.reference.target = 2.0;
  c.unit.reference.seg_dt[1] = 1.5;
  control::CommandEntry e;
  e.seq = 98;
  e.ref_us = 1100;
  e.effect_us = 1150;
  e.u = control::VecU::Constant(1, 0.7);
  e.horizon.resize(1, 2);
  e.horizon << 0.5, 0.25;
  e.horizon_dt_us = 40000;
  e.valid_us = 300000;
  e.state = control::CommandEntry::State::kConfirmed;
  c.unit.commands = {e};
  Checkpoint wire;
  ToWire(c, 5, &wire);
  const auto r = decode_checkpoint(encode(wire), Limits{});
  ASSERT_TRUE(r.ok()) << to_string(r.error());
  loop::LoopCheckpoint back;
  ToLoop(r.value(), &back);
  Checkpoint again;
  ToWire(back, 5, &again);
  EXPECT_EQ(again, wire);
  EXPECT_EQ(back.unit.history[0].state.x, h.state.x);
  EXPECT_EQ(back.unit.commands[0].horizon, e.horizon);
  EXPECT_EQ(back.unit.commands[0].state, e.state);
  EXPECT_EQ(back.offset_down_us, -100);
}

}  // namespace
}  // namespace aemc::proto
