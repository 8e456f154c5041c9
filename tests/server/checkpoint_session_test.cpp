// Session checkpoints through the Engine entry point, deterministic (explicit clock):
// published retained with expiry at the configured rate, restored by a restarted server's
// session at its first measurement, bad ones counted with the session left to start cold,
// late ones ignored; the config section and its errors.
#include <gtest/gtest.h>

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "aemc/proto/codec.h"
#include "aemc/server/engine.h"
#include "server_test_util.h"

namespace aemc::server {
namespace {

using testing::ConfigJson;
using testing::LoopSim;

const char kMeasTopic[] = "aemc/v1/plant/p1/meas";
const char kCheckpointTopic[] = "aemc/v1/plant/p1/checkpoint";

nlohmann::json CheckpointConfigJson() {
  nlohmann::json j = ConfigJson();
  j["checkpoint"] = {{"rate_hz", 10}, {"expiry_s", 5}, {"wait_s", 1}};
  return j;
}

std::map<std::string, std::uint64_t> Counters(const PlantSession& s) {
  std::map<std::string, std::uint64_t> m;
  s.counters().ForEach([&](const char* n, std::uint64_t v) { m[n] = v; });
  return m;
}

using Loop = testing::EngineLoop;

constexpr std::uint64_t kBoot = 1754000000000000;

TEST(ServerCheckpoint, PublishedRetainedWithExpiryAtTheRate) {
  Loop loop(ParseServerConfig(CheckpointConfigJson()), kBoot);
  loop.sim.y = 0.5;
  for (int k = 0; k < 100; ++k) loop.StepAndTick();  // 4 s at 25 Hz
  // 10 Hz over the 4 s after the first measurement (timed work runs at the arrivals here).
  EXPECT_GE(loop.checkpoints.size(), 38u);
  EXPECT_LE(loop.checkpoints.size(), 41u);
  for (const mqtt::Message& m : loop.checkpoints) {
    EXPECT_EQ(m.topic, kCheckpointTopic);
    EXPECT_TRUE(m.retained);
    EXPECT_EQ(m.message_expiry_s, 5u);
  }
  EXPECT_EQ(Counters(loop.session())["checkpoints_published"], loop.checkpoints.size());
  const auto c = proto::decode_checkpoint(loop.checkpoints.back().payload, proto::Limits{});
  ASSERT_TRUE(c.ok()) << proto::to_string(c.error());
  EXPECT_EQ(c.value().seq, loop.at_checkpoint.back().first);
  EXPECT_EQ(c.value().hist.back().t_us, loop.at_checkpoint.back().second);
  ASSERT_TRUE(c.value().delay.has_value());  // learned by 4 s (0.83 s loop delay)
}

TEST(ServerCheckpoint, OffPublishesNothingAndIgnoresCheckpoints) {
  Loop loop(ParseServerConfig(ConfigJson()), kBoot);
  for (int k = 0; k < 50; ++k) loop.StepAndTick();
  EXPECT_TRUE(loop.checkpoints.empty());
  EXPECT_FALSE(loop.engine->Serves(kCheckpointTopic));
}

// A restarted server's session finds the retained checkpoint before its first measurement
// and continues from it: the estimate, the reference and the command seqs carry over, and the
// delay learned by its predecessor predicts its first commands (sent on arrival until its own
// echoes confirm the offset).
TEST(ServerCheckpoint, RestartedSessionIsWarmedFromTheRetainedCheckpoint) {
  Loop loop(ParseServerConfig(CheckpointConfigJson()), kBoot);
  loop.sim.y = 0.5;
  loop.Inject("aemc/v1/plant/p1/target", R"({"v":1,"r":2.0})", 0, true);
  for (int k = 0; k < 100; ++k) loop.StepAndTick();
  const mqtt::Message last = loop.checkpoints.back();
  const double ref_before = *loop.session().ReferenceAtNewest();
  const std::uint64_t seq_before = loop.session().next_command_seq();
  const std::int64_t now = loop.sim.Next().recv_us;  // lost in the restart
  loop.RestartServer(now, kBoot + 5000000);
  loop.Inject(kCheckpointTopic, last.payload, now, true);
  loop.Inject("aemc/v1/plant/p1/target", R"({"v":1,"r":2.0})", now, true);
  EXPECT_FALSE(loop.session().unit().initialized());  // restored at the first measurement
  const std::size_t first_new = loop.cmds.size();
  loop.StepAndTick();
  const auto c = Counters(loop.session());
  EXPECT_EQ(c.at("checkpoints_restored"), 1u);
  EXPECT_EQ(c.at("processed"), 1u);
  ASSERT_GT(loop.cmds.size(), first_new);
  EXPECT_GE(loop.cmds[first_new].seq, kBoot + 5000000);
  EXPECT_GT(loop.cmds[first_new].seq, seq_before);
  EXPECT_EQ(loop.cmds[first_new].apply_at_us, 0);  // on arrival, predicted by the seeded offset
  EXPECT_TRUE(loop.session().delay().suspect());
  // The reference continued where it was (the profile towards 2.0), not reset to the estimate.
  EXPECT_GT(*loop.session().ReferenceAtNewest(), ref_before);
  for (int k = 0; k < 60; ++k) loop.StepAndTick();
  EXPECT_FALSE(loop.session().delay().suspect());  // re-learned on its own clock
  EXPECT_GT(loop.cmds.back().apply_at_us, 0);
  // The plant never refused a command of the successor as stale.
  EXPECT_EQ(loop.sim.stale(), 0u);
}

// Every bad checkpoint is counted by its reason; the session starts cold as if none had come.
TEST(ServerCheckpoint, BadCheckpointsAreCountedAndTheSessionStartsCold) {
  Loop old(ParseServerConfig(CheckpointConfigJson()), kBoot);
  old.sim.y = 0.5;
  for (int k = 0; k < 60; ++k) old.StepAndTick();
  const std::string good = old.checkpoints.back().payload;
  const proto::Checkpoint g = proto::decode_checkpoint(good, proto::Limits{}).value();
  struct Case {
    const char* name;
    std::string payload;
    std::int64_t delay_us;  // of the successor's first measurement after the old one's last
    const char* counter;
  };
  proto::Checkpoint wrong_x = g;
  wrong_x.hist.back().x.push_back(0.0);
  proto::Checkpoint wrong_u = g;
  wrong_u.cmds.back().u.push_back(0.0);  // nu = 2 on a 1-input plant: the codec's to refuse
  std::vector<Case> cases = {
      {"garbage", "{not json", 40000, "checkpoints_rejected"},
      {"wrong_version", R"({"v":2})", 40000, "checkpoints_rejected"},
      {"u_size", proto::encode(wrong_u), 40000, "checkpoints_rejected"},
      {"x_size", proto::encode(wrong_x), 40000, "checkpoints_refused_wrong_size"},
      {"stale", good, 2'500'000, "checkpoints_refused_stale"},  // max_interval_s = 2
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    Loop loop = Loop(ParseServerConfig(CheckpointConfigJson()), kBoot + 5000000);
    loop.sim = old.sim;
    loop.sim.y = 0.5;
    for (std::int64_t skip = 40000; skip < c.delay_us; skip += 40000) loop.sim.Next();
    const LoopSim::Sample s = loop.sim.Next();
    loop.RestartServer(s.recv_us - 2, kBoot + 5000000);  // started just before the sample arrives
    loop.Inject(kCheckpointTopic, c.payload, s.recv_us - 1, true);
    loop.Inject(kMeasTopic, s.payload, s.recv_us);
    const auto n = Counters(loop.session());
    EXPECT_EQ(n.at(c.counter), 1u);
    EXPECT_EQ(n.at("checkpoints_restored"), 0u);
    EXPECT_EQ(n.at("processed"), 1u);
    // Cold: the estimate starts on the measurement, at rest, with no disturbance estimate.
    const control::VecX x = loop.session().unit().estimate();
    EXPECT_EQ(x(0), 0.5);
    EXPECT_EQ(x(1), 0.0);
    EXPECT_EQ(x(2), 0.0);
    EXPECT_FALSE(loop.session().delay().learned());
  }
}

// After the first measurement (or after wait_s) a checkpoint is no state to start from: its
// own coming back, or a stale owner's. It is ignored: nothing counted, nothing changed.
TEST(ServerCheckpoint, CheckpointsAfterTheWindowAreIgnored) {
  Loop loop(ParseServerConfig(CheckpointConfigJson()), kBoot);
  loop.sim.y = 0.5;
  for (int k = 0; k < 30; ++k) loop.StepAndTick();
  const std::string own = loop.checkpoints.back().payload;
  // Within wait_s (1 s) of the start, but after the first measurement (which started cold).
  Loop fresh(ParseServerConfig(CheckpointConfigJson()), kBoot + 5000000);
  fresh.sim = loop.sim;
  const LoopSim::Sample s = fresh.sim.Next();
  fresh.RestartServer(s.recv_us - 2, kBoot + 5000000);
  fresh.Inject(kMeasTopic, s.payload, s.recv_us);
  const control::VecX before = fresh.session().unit().estimate();
  fresh.Inject(kCheckpointTopic, own, s.recv_us + 100000, true);
  fresh.Inject(kCheckpointTopic, "{garbage", s.recv_us + 100001, true);
  const LoopSim::Sample s2 = fresh.sim.Next();
  const auto n = Counters(fresh.session());
  EXPECT_EQ(n.at("checkpoints_restored") + n.at("checkpoints_rejected"), 0u);
  EXPECT_EQ(fresh.session().unit().estimate(), before);
  fresh.Inject(kMeasTopic, s2.payload, s2.recv_us);
  EXPECT_EQ(Counters(fresh.session()).at("checkpoints_restored"), 0u);
  // No measurement for wait_s after the start: a checkpoint then is ignored too.
  Loop idle(ParseServerConfig(CheckpointConfigJson()), kBoot + 5000000);
  idle.sim = loop.sim;
  const LoopSim::Sample s3 = idle.sim.Next();
  idle.RestartServer(s3.recv_us - 1'000'002, kBoot + 5000000);
  idle.Inject(kCheckpointTopic, own, s3.recv_us - 1, true);
  idle.Inject(kMeasTopic, s3.payload, s3.recv_us);
  EXPECT_EQ(Counters(idle.session()).at("checkpoints_restored"), 0u);
  EXPECT_EQ(idle.session().unit().estimate()(1), 0.0);  // cold
}

TEST(ServerCheckpoint, ConfigSectionAndItsErrors) {
  const ServerConfig c = ParseServerConfig(CheckpointConfigJson());
  EXPECT_DOUBLE_EQ(c.checkpoint.rate_hz, 10.0);
  EXPECT_DOUBLE_EQ(c.checkpoint.expiry_s, 5.0);
  EXPECT_DOUBLE_EQ(c.checkpoint.wait_s, 1.0);
  EXPECT_DOUBLE_EQ(ParseServerConfig(ConfigJson()).checkpoint.rate_hz, 0.0);  // off
  const std::vector<std::pair<std::pair<const char*, nlohmann::json>, std::string>> bad = {
      {{"rate_hz", -1}, "checkpoint.rate_hz: must be in"},
      {{"rate_hz", 101}, "checkpoint.rate_hz: must be in"},
      {{"expiry_s", 0.5}, "checkpoint.expiry_s: must be in"},
      {{"wait_s", "x"}, "checkpoint.wait_s"},
      {{"every", 1}, "checkpoint.every"},
  };
  for (const auto& [field, message] : bad) {
    nlohmann::json j = CheckpointConfigJson();
    j["checkpoint"][field.first] = field.second;
    try {
      ParseServerConfig(j);
      ADD_FAILURE() << field.first << " accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(message), std::string::npos) << e.what();
    }
  }
}

}  // namespace
}  // namespace aemc::server
