// Session logic through the Engine entry point, deterministic (explicit clock): commands and
// their fields, apply time learned from echoes, targets, periodic and counter modes, and every
// bad-input class rejected with its reason counted and no trace on what follows.
#include <gtest/gtest.h>

#include <cstdio>
#include <map>
#include <memory>
#include <random>

#include "aemc/server/engine.h"
#include "aemc/server/server.h"
#include "server_test_util.h"

namespace aemc::server {
namespace {

using testing::Config;
using testing::ConfigJson;
using testing::LoopSim;

const char kMeasTopic[] = "aemc/v1/plant/p1/meas";
const char kTargetTopic[] = "aemc/v1/plant/p1/target";

std::map<std::string, std::uint64_t> CounterMap(const PlantSession& s) {
  std::map<std::string, std::uint64_t> m;
  s.counters().ForEach([&](const char* n, std::uint64_t v) { m[n] = v; });
  return m;
}

using Loop = testing::EngineLoop;

TEST(ServerSession, MeasurementGivesACommandWithEveryField) {
  Loop loop(Config());
  const LoopSim::Sample s = loop.sim.Next();
  const auto out = loop.Deliver(s);
  ASSERT_EQ(out.size(), 1u);
  const Publication& p = out[0];
  EXPECT_EQ(p.kind, Publication::Kind::kCommand);
  EXPECT_EQ(p.message.topic, "aemc/v1/plant/p1/cmd");
  EXPECT_EQ(p.message.qos, 0);
  EXPECT_FALSE(p.message.retained);
  EXPECT_EQ(p.message.message_expiry_s, 1u);  // ceil(300000 us / 1 s)
  const proto::Cmd& c = loop.cmds.at(0);
  EXPECT_EQ(c.seq, 1u);
  EXPECT_EQ(c.in_reply_to, s.seq);
  EXPECT_EQ(c.t_us, s.recv_us);  // processed (and sent) when received in this test
  EXPECT_EQ(c.apply_at_us, 0);   // nothing learned yet: apply on arrival
  EXPECT_EQ(c.valid_us, 300000);
  ASSERT_EQ(c.u.size(), 1u);
  EXPECT_FALSE(c.horizon.has_value());

  const LoopSim::Sample s2 = loop.sim.Next();
  loop.Deliver(s2);
  ASSERT_EQ(loop.cmds.size(), 2u);
  EXPECT_EQ(loop.cmds[1].seq, 2u);
  EXPECT_EQ(loop.cmds[1].in_reply_to, s2.seq);
  EXPECT_EQ(loop.session().counters().Get(Counter::kProcessed), 2u);
  EXPECT_EQ(loop.session().counters().Get(Counter::kCommandsSent), 2u);
}

TEST(ServerSession, MessageExpiryRoundsValidityUp) {
  nlohmann::json j = ConfigJson();
  j["plants"][0]["command"]["valid_us"] = 2000001;
  Loop loop(Config(j));
  const auto out = loop.Step();
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(out[0].message.message_expiry_s, 3u);
}

// ---- command seqs: from the injected base, +1 per command; above a previous server's -------

TEST(ServerSession, CommandSeqsStartAtTheInjectedBase) {
  const std::uint64_t base = 1754000000123456;  // a wall clock in us since the epoch
  Loop loop(Config(), base);
  EXPECT_EQ(loop.session().last_command_seq(), 0u);  // none yet
  EXPECT_EQ(loop.session().next_command_seq(), base);
  for (int k = 0; k < 3; ++k) loop.Step();
  ASSERT_EQ(loop.cmds.size(), 3u);
  EXPECT_EQ(loop.cmds[0].seq, base);
  EXPECT_EQ(loop.cmds[1].seq, base + 1);
  EXPECT_EQ(loop.cmds[2].seq, base + 2);
  EXPECT_EQ(loop.cmds[2].in_reply_to, 3u);  // measurement seqs are the plant's own
  EXPECT_EQ(loop.session().last_command_seq(), base + 2);
  EXPECT_EQ(loop.session().next_command_seq(), base + 3);
  // A rejected measurement uses no seq.
  loop.Inject(kMeasTopic, "{\"v\":1}", loop.cmds.back().t_us + 1);
  loop.Step();
  EXPECT_EQ(loop.cmds.back().seq, base + 3);
}

// With the daemon's base (the wall clock in us when the sessions are created), a session
// created later numbers above the last command of an earlier one: the earlier one would have
// to send more than one command per microsecond to catch up.
TEST(ServerSession, SessionCreatedLaterStartsAboveTheLastSeqOfTheFirst) {
  const std::uint64_t before = CommandSeqBaseNow();
  Loop first(Config(), CommandSeqBaseNow());
  const std::uint64_t after = CommandSeqBaseNow();
  for (int k = 0; k < 200; ++k) first.Step();
  ASSERT_EQ(first.cmds.size(), 200u);
  EXPECT_GE(first.cmds.front().seq, before);  // microseconds since the epoch at creation
  EXPECT_LE(first.cmds.front().seq, after);
  EXPECT_EQ(first.cmds.back().seq, first.cmds.front().seq + 199);
  Loop second(Config(), CommandSeqBaseNow());
  second.Step();
  ASSERT_EQ(second.cmds.size(), 1u);
  EXPECT_GT(second.cmds.front().seq, first.cmds.back().seq);
}

// The server process restarts mid-run; the plant (its command buffer drops seq <= the highest
// accepted) keeps running. Numbered from the new wall clock the new commands are taken at
// once, and the apply time is learned again from the new session's own echoes only. Numbered
// from 1 again, as before, every new command would be dropped as stale.
TEST(ServerSession, RestartedServerIsAcceptedByThePlantAtOnce) {
  const std::uint64_t boot = 1754000000000000;
  for (const bool from_clock : {true, false}) {
    SCOPED_TRACE(from_clock ? "seq base from the wall clock" : "seq base 1");
    Loop loop(Config(), boot);
    for (int k = 0; k < 100; ++k) loop.Step();  // 4 s of plant time
    ASSERT_GT(loop.cmds.back().apply_at_us, 0);
    const std::uint64_t old_last = loop.cmds.back().seq;
    // Restarted 5 s (wall clock) after the first boot.
    const std::int64_t now = loop.sim.Next().recv_us;  // this sample is lost in the restart
    loop.RestartServer(now, from_clock ? boot + 5000000 : 1);
    const std::size_t first_new = loop.cmds.size();
    for (int k = 0; k < 100; ++k) loop.Step();
    if (!from_clock) {
      EXPECT_EQ(loop.sim.stale(), 100u);  // all dropped: the plant ran on its fallback
      EXPECT_EQ(loop.sim.applied()->seq, old_last);
      continue;
    }
    EXPECT_EQ(loop.sim.stale(), 0u);
    EXPECT_GT(loop.cmds[first_new].seq, old_last);
    ASSERT_TRUE(loop.sim.applied().has_value());
    EXPECT_GE(loop.sim.applied()->seq, loop.cmds[first_new].seq);  // new commands in force
    // Until its own first echo is back (a loop delay, ~21 commands) the new session applies
    // on arrival: the echoes of the old server's seqs teach it nothing.
    std::size_t learned = first_new;
    while (learned < loop.cmds.size() && loop.cmds[learned].apply_at_us == 0) ++learned;
    EXPECT_GT(learned - first_new, 15u);
    ASSERT_LT(learned, loop.cmds.size());
    const std::int64_t offset = loop.sim.downlink_us + loop.sim.clock_offset_us;
    EXPECT_EQ(loop.cmds.back().apply_at_us - loop.cmds.back().t_us, offset + 20000);
  }
}

// Constant delays: once the first echo is back, apply_at = send + (downlink + clock offset) +
// margin exactly, and it stays exact over many echo windows. Learning from commands the plant
// buffered until their apply time would add the margin again every window (the offset creeps).
TEST(ServerSession, EchoesTeachTheApplyTimeWithoutCreep) {
  Loop loop(Config());
  const std::int64_t offset = loop.sim.downlink_us + loop.sim.clock_offset_us;
  const std::int64_t margin = 20000;
  for (int k = 0; k < 500; ++k) loop.Step();
  std::size_t first_learned = 0;
  while (first_learned < loop.cmds.size() && loop.cmds[first_learned].apply_at_us == 0) {
    ++first_learned;
  }
  // The first echo comes back after uplink + downlink (0.83 s), about 21 periods.
  ASSERT_GT(first_learned, 15u);
  ASSERT_LT(first_learned, 30u);
  // Scheduled commands are exact; the others are on-arrival probes (no exact echo for a
  // window of 64 commands), which keep a link that gets faster tracked.
  std::size_t probes = 0;
  for (std::size_t i = first_learned; i < loop.cmds.size(); ++i) {
    if (loop.cmds[i].apply_at_us == 0) {
      ++probes;
      continue;
    }
    ASSERT_EQ(loop.cmds[i].apply_at_us - loop.cmds[i].t_us, offset + margin) << "command " << i;
  }
  std::printf("%zu of %zu commands after learning were probes\n", probes,
              loop.cmds.size() - first_learned);
  EXPECT_GT(probes, 0u);
  EXPECT_LT(probes, (loop.cmds.size() - first_learned) / 2);
  EXPECT_EQ(loop.session().delay().probes(), probes);
  ASSERT_TRUE(loop.session().delay().learned());
  // Sample to actuation, the shortest in the window: uplink + downlink, plus the margin the
  // plant waits unless a command applied on arrival is among the last 64 echoes.
  const double up_down = static_cast<double>(loop.sim.uplink_us + loop.sim.downlink_us) * 1e-6;
  EXPECT_GE(loop.session().delay().loop_delay_s(), up_down - 1e-12);
  EXPECT_LE(loop.session().delay().loop_delay_s(), up_down + 0.02 + 1e-12);
  const proto::State st = loop.session().MakeState(0);
  ASSERT_TRUE(st.delay_s.has_value());
  EXPECT_EQ(*st.delay_s, loop.session().delay().loop_delay_s());
}

// A slower downlink: the scheduled commands now arrive after their apply time, so their echoes
// are exact samples (arrival times) again. The offset is the (trim+1)-th smallest of the last
// 64 exact samples: the old, shorter one is kept until 64 - trim late arrivals have replaced
// it, then the new one is used.
TEST(ServerSession, DelayTrackedWhenTheDownlinkSlowsDown) {
  Loop loop(Config());
  const std::int64_t old_offset = loop.sim.downlink_us + loop.sim.clock_offset_us;
  for (int k = 0; k < 100; ++k) loop.Step();
  const std::size_t slowed = loop.cmds.size();
  loop.sim.downlink_us += 100000;  // commands now arrive 80 ms after their apply time
  for (int k = 0; k < 300; ++k) loop.Step();
  const std::int64_t offset = loop.sim.downlink_us + loop.sim.clock_offset_us;
  // On-arrival probes (apply_at 0) aside, the old offset until the switch, the new one after.
  auto lead = [&](std::size_t i) { return loop.cmds[i].apply_at_us - loop.cmds[i].t_us; };
  std::size_t switched = slowed;
  while (switched < loop.cmds.size() &&
         (loop.cmds[switched].apply_at_us == 0 || lead(switched) == old_offset + 20000)) {
    ++switched;
  }
  // 64 - trim exact echoes from commands sent after the slowdown, the first of them back a loop
  // delay (~23 commands) after it.
  std::printf("switched to the new offset %zu commands after the slowdown\n", switched - slowed);
  const std::size_t needed = 64u - loop.session().delay().trim();
  EXPECT_GE(switched - slowed, needed + 20u);
  EXPECT_LE(switched - slowed, needed + 30u);
  std::size_t scheduled = 0;
  for (std::size_t i = switched; i < loop.cmds.size(); ++i) {
    if (loop.cmds[i].apply_at_us == 0) continue;
    ASSERT_EQ(lead(i), offset + 20000) << "command " << i;
    ++scheduled;
  }
  EXPECT_GT(scheduled, 100u);
}

TEST(ServerSession, TargetChangesTheCommand) {
  Loop a(Config()), b(Config());
  for (int k = 0; k < 30; ++k) {
    a.Step();
    b.Step();
  }
  EXPECT_NEAR(a.cmds.back().u[0], 0.0, 1e-9);
  proto::Target t;
  t.r = 1.0;
  const std::int64_t now = a.cmds.back().t_us + 1000;
  EXPECT_TRUE(a.Inject(kTargetTopic, proto::encode(t), now).empty());
  EXPECT_EQ(a.session().counters().Get(Counter::kTargetsApplied), 1u);
  a.Step();
  b.Step();
  EXPECT_GT(a.cmds.back().u[0], 1.0);  // pushes towards +1 m (acceleration-limited ramp)
  EXPECT_NEAR(b.cmds.back().u[0], 0.0, 1e-9);
  EXPECT_EQ(a.session().unit().reference().target(), 1.0);
}

TEST(ServerSession, TargetBeforeTheFirstMeasurementIsAppliedThen) {
  Loop a(Config());
  proto::Target t;
  t.r = -2.0;
  a.Inject(kTargetTopic, proto::encode(t), 1);
  EXPECT_EQ(a.session().counters().Get(Counter::kTargetsApplied), 0u);
  a.Step();
  EXPECT_EQ(a.session().counters().Get(Counter::kTargetsApplied), 1u);
  EXPECT_LT(a.cmds.at(0).u[0], -1.0);
  EXPECT_EQ(a.session().unit().reference().target(), -2.0);
}

// ---- every bad-input class: rejected, counted once, and no trace on what follows ----------

struct Bad {
  std::string topic = kMeasTopic;
  std::string payload;
  bool retained = false;
};

struct BadCase {
  const char* name;
  // From the previous good sample and the one about to be sent.
  Bad (*make)(const LoopSim::Sample& prev, const LoopSim::Sample& next, const Loop& loop);
  const char* counter;  // plant counter, or "unknown_plant" / "unknown_topic"
};

std::string Meas(const std::string& fields) { return "{\"v\":1," + fields + "}"; }
std::string SeqT(const LoopSim::Sample& s) {
  return "\"seq\":" + std::to_string(s.seq) + ",\"t_us\":" + std::to_string(s.t_us);
}
std::string Echo(const Loop& loop, const LoopSim::Sample& prev) {
  // A made-up echo: the newest command (still in flight) in force since just before the
  // previous sample. If it reached the unit, the next observer step would integrate it.
  return ",\"applied\":{\"seq\":" + std::to_string(loop.cmds.back().seq) +
         ",\"t_us\":" + std::to_string(prev.t_us - 1000) + "}";
}

const BadCase kBadCases[] = {
    {"malformed_json",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic, n.payload.substr(0, n.payload.size() - 1)};
     },
     "rejected_malformed_json"},
    {"wrong_version",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic, "{\"v\":2," + SeqT(n) + ",\"y\":[0.0]}"};
     },
     "rejected_wrong_version"},
    {"missing_field",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic, Meas(SeqT(n))};
     },
     "rejected_missing_field"},
    {"nan_literal",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic, Meas(SeqT(n) + ",\"y\":[NaN]")};
     },
     "rejected_malformed_json"},
    {"overflowing_number",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic, Meas(SeqT(n) + ",\"y\":[1e999]")};
     },
     "rejected_non_finite"},
    {"wrong_vector_size",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic, Meas(SeqT(n) + ",\"y\":[0.0,0.0]")};
     },
     "rejected_wrong_size"},
    {"stamp_backwards",  // the next seq with an older stamp; the next seq must stay usable
     [](const LoopSim::Sample& p, const LoopSim::Sample& n, const Loop& l) {
       return Bad{kMeasTopic, Meas("\"seq\":" + std::to_string(n.seq) + ",\"t_us\":" +
                                   std::to_string(p.t_us - 1) + ",\"y\":[0.5]" + Echo(l, p))};
     },
     "rejected_stamp_backwards"},
    {"stamp_repeated",
     [](const LoopSim::Sample& p, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic, Meas("\"seq\":" + std::to_string(n.seq) +
                                   ",\"t_us\":" + std::to_string(p.t_us) + ",\"y\":[0.5]")};
     },
     "rejected_stamp_backwards"},
    {"duplicate_seq",
     [](const LoopSim::Sample& p, const LoopSim::Sample&, const Loop&) {
       return Bad{kMeasTopic, p.payload};
     },
     "duplicates"},
    {"unknown_plant",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{"aemc/v1/plant/ghost/meas", n.payload};
     },
     "unknown_plant"},
    {"oversized",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic, n.payload + std::string(1100, ' ')};
     },
     "rejected_too_large"},
    {"retained",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic, n.payload, true};
     },
     "rejected_retained"},
    {"ticks_for_a_stamp_plant",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic,
                  Meas("\"seq\":" + std::to_string(n.seq) + ",\"ticks\":5,\"y\":[0.0]")};
     },
     "rejected_timing_mode"},
    {"unknown_field",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{kMeasTopic, Meas(SeqT(n) + ",\"y\":[0.0],\"z\":1")};
     },
     "rejected_unknown_field"},
    // Rejected by the controller after the echo was confirmed: the echo must be rolled back.
    // Stamped 2.5 s ahead but arriving on time: a plant clock step (held back until the next
    // sample confirms it), or one bad stamp.
    {"stamp_ahead_with_echo",
     [](const LoopSim::Sample& p, const LoopSim::Sample& n, const Loop& l) {
       return Bad{kMeasTopic, Meas("\"seq\":" + std::to_string(n.seq) + ",\"t_us\":" +
                                   std::to_string(p.t_us + 2500000) + ",\"y\":[0.5]" + Echo(l, p))};
     },
     "rejected_stamp_ahead"},
    {"unknown_channel_with_echo",
     [](const LoopSim::Sample& p, const LoopSim::Sample& n, const Loop& l) {
       return Bad{kMeasTopic, Meas(SeqT(n) + ",\"ch\":1,\"y\":[0.5]" + Echo(l, p))};
     },
     "rejected_unknown_channel"},
    {"older_than_history_with_echo",  // seq 0 precedes seq 1 but its stamp is before the buffer
     [](const LoopSim::Sample& p, const LoopSim::Sample&, const Loop& l) {
       return Bad{kMeasTopic, Meas("\"seq\":0,\"t_us\":" + std::to_string(l.sim.t0_plant_us) +
                                   ",\"y\":[0.5]" + Echo(l, p))};
     },
     "too_old"},
    {"bad_target",
     [](const LoopSim::Sample&, const LoopSim::Sample&, const Loop&) {
       return Bad{kTargetTopic, "{\"v\":1,\"r\":\"far\"}"};
     },
     "targets_rejected"},
    {"target_for_unknown_plant",
     [](const LoopSim::Sample&, const LoopSim::Sample&, const Loop&) {
       return Bad{"aemc/v1/plant/ghost/target", "{\"v\":1,\"r\":3.0}"};
     },
     "unknown_plant"},
    {"foreign_topic",
     [](const LoopSim::Sample&, const LoopSim::Sample& n, const Loop&) {
       return Bad{"aemc/v1/plant/p1/cmd", n.payload};
     },
     "unknown_topic"},
};

void PrintTo(const BadCase& c, std::ostream* os) { *os << c.name; }

class ServerBadInput : public ::testing::TestWithParam<BadCase> {};

TEST_P(ServerBadInput, IsCountedAndLeavesNoTrace) {
  const BadCase& bc = GetParam();
  nlohmann::json j = ConfigJson();
  j["plants"][0]["command"]["horizon_steps"] = 3;  // the plan depends on the whole state too
  j["state_rate_hz"] = 10;
  const ServerConfig cfg = Config(j);
  Loop a(cfg), twin(cfg);
  // Moving towards a target, so the commands differ from each other and from zero.
  proto::Target target;
  target.r = 1.0;
  a.Inject(kTargetTopic, proto::encode(target), 0);
  twin.Inject(kTargetTopic, proto::encode(target), 0);
  LoopSim::Sample prev;
  // Past the first echo, so the apply time is learned and echoes matter.
  for (int k = 0; k < 40; ++k) {
    prev = a.sim.Next();
    twin.sim.Next();
    const auto pa = a.Deliver(prev);
    const auto pb = twin.Deliver(prev);
    ASSERT_EQ(pa.size(), pb.size());
  }
  ASSERT_GT(a.cmds.back().apply_at_us, 0);
  const LoopSim::Sample next = a.sim.Next();
  ASSERT_EQ(twin.sim.Next().payload, next.payload);

  const auto before = CounterMap(a.session());
  const Bad bad = bc.make(prev, next, a);
  const auto out = a.Inject(bad.topic, bad.payload, next.recv_us - 500, bad.retained);
  EXPECT_TRUE(out.empty()) << "a rejected input published something";

  // Exactly one counter moved (plus received / targets_received for the topic it came on).
  auto after = CounterMap(a.session());
  const std::string c = bc.counter;
  if (c == "unknown_plant") {
    EXPECT_EQ(a.engine->unknown_plant(), 1u);
  } else if (c == "unknown_topic") {
    EXPECT_EQ(a.engine->unknown_topic(), 1u);
  } else {
    ASSERT_TRUE(after.count(c)) << c;
    EXPECT_EQ(after[c], before.at(c) + 1) << c;
    after[c] = before.at(c);
    if (bad.topic == kMeasTopic) --after["received"];
    if (bad.topic == kTargetTopic) --after["targets_received"];
  }
  EXPECT_EQ(after, before) << "other counters moved";

  // Then the twins see the same good measurements and must do exactly the same.
  a.Deliver(next);
  twin.Deliver(next);
  for (int k = 0; k < 30; ++k) {
    const LoopSim::Sample s = a.sim.Next();
    ASSERT_EQ(twin.sim.Next().payload, s.payload) << "the plants diverged at step " << k;
    a.Deliver(s);
    twin.Deliver(s);
  }
  ASSERT_EQ(a.cmds.size(), twin.cmds.size());
  for (std::size_t i = 0; i < a.cmds.size(); ++i) {
    ASSERT_EQ(proto::encode(a.cmds[i]), proto::encode(twin.cmds[i])) << "command " << i;
  }
  proto::State sa = a.session().MakeState(123), sb = twin.session().MakeState(123);
  sa.counters.clear();
  sb.counters.clear();
  EXPECT_EQ(proto::encode(sa), proto::encode(sb));
}

INSTANTIATE_TEST_SUITE_P(EveryClass, ServerBadInput, ::testing::ValuesIn(kBadCases),
                         [](const ::testing::TestParamInfo<BadCase>& i) { return i.param.name; });

// Random mutations of real measurements: whatever the codec or the controller rejects must be
// a no-op, checked against a twin that never saw it; what is accepted goes to both.
TEST(ServerSession, RejectedMutationsAreNoOps) {
  nlohmann::json j = ConfigJson();
  j["plants"][0]["controller"]["resync_after_rejects"] = 0;  // no restart detection here
  j["plants"][0]["command"]["horizon_steps"] = 2;
  const ServerConfig cfg = Config(j);
  Loop a(cfg), twin(cfg);
  std::mt19937 rng(20261213);
  int rejected = 0, accepted = 0;
  for (int k = 0; k < 600; ++k) {
    const LoopSim::Sample s = a.sim.Next();
    ASSERT_EQ(twin.sim.Next().payload, s.payload);
    std::string m = s.payload;
    const int edits = 1 + static_cast<int>(rng() % 2);
    for (int e = 0; e < edits && !m.empty(); ++e) {
      const std::size_t at = rng() % m.size();
      switch (rng() % 6) {
        case 0:
          m[at] = static_cast<char>(rng() % 256);
          break;
        case 1:
          m.erase(at, 1);
          break;
        case 2:
          m.insert(at, 1, "0123456789-.e,:{}[]\""[rng() % 20]);
          break;
        case 3:
          m.resize(at);
          break;
        default: {  // a digit for a digit: mostly still valid, different values and times
          const std::size_t d = m.find_first_of("0123456789", at);
          if (d != std::string::npos) m[d] = static_cast<char>('0' + rng() % 10);
        }
      }
    }
    const std::uint64_t processed = a.session().counters().Get(Counter::kProcessed);
    const auto out = a.Inject(kMeasTopic, m, s.recv_us - 300);
    if (a.session().counters().Get(Counter::kProcessed) != processed) {
      ++accepted;
      const auto out_b = twin.Inject(kMeasTopic, m, s.recv_us - 300);
      ASSERT_EQ(out.size(), out_b.size());
    } else {
      ++rejected;
      ASSERT_TRUE(out.empty()) << m;
    }
    a.Deliver(s);
    twin.Deliver(s);
    ASSERT_EQ(a.cmds.size(), twin.cmds.size()) << "after mutation " << k << ": " << m;
    ASSERT_EQ(proto::encode(a.cmds.back()), proto::encode(twin.cmds.back()))
        << "after mutation " << k << ": " << m;
  }
  std::printf("mutations: %d rejected, %d accepted\n", rejected, accepted);
  EXPECT_GT(rejected, 300);  // the test exercises mostly rejections, and some acceptances
  EXPECT_GT(accepted, 5);
}

TEST(ServerOutbox, ReusedSlotsStartFromDefaults) {
  Outbox out;
  Publication& c = out.Add();
  c.kind = Publication::Kind::kCommand;
  c.plant = 3;
  c.message.topic = "aemc/v1/plant/a-long-plant-identifier/cmd";
  c.message.payload = std::string(200, 'x');
  c.message.qos = 1;
  c.message.retained = true;
  c.message.message_expiry_s = 7;
  const std::size_t capacity = c.message.payload.capacity();
  ASSERT_EQ(out.size(), 1u);
  out.Clear();
  EXPECT_TRUE(out.empty());
  const Publication& s = out.Add();
  EXPECT_EQ(s.kind, Publication::Kind::kCommand);
  EXPECT_EQ(s.plant, 0u);
  EXPECT_TRUE(s.message.topic.empty());
  EXPECT_TRUE(s.message.payload.empty());
  EXPECT_EQ(s.message.payload.capacity(), capacity);  // the storage is kept
  EXPECT_EQ(s.message.qos, 0);
  EXPECT_FALSE(s.message.retained);
  EXPECT_EQ(s.message.message_expiry_s, 0u);
  out.Add();
  EXPECT_EQ(out.size(), 2u);
}

TEST(ServerSession, CommandsOfALongPlantIdAreRouted) {
  // Routed by the whole topic: an id longer than std::string's inline buffer is no different.
  const std::string id = "a-plant-id-longer-than-the-inline-buffer";
  Engine e(Config(ConfigJson({"p1", id})), 0);
  LoopSim sim;
  const LoopSim::Sample s = sim.Next();
  const std::vector<Publication> out = e.Handle(e.topics().meas(id), s.payload, s.recv_us);
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(out[0].message.topic, e.topics().cmd(id));
  EXPECT_EQ(out[0].plant, 1u);
  EXPECT_EQ(e.Find(id)->counters().Get(Counter::kProcessed), 1u);
  EXPECT_EQ(e.Find("p1")->counters().Get(Counter::kReceived), 0u);
  e.Handle("aemc/v1/plant/" + id + "/cmd", s.payload, s.recv_us);  // not a topic it takes
  e.Handle("aemc/v1/plant/" + id + "x/meas", s.payload, s.recv_us);
  EXPECT_EQ(e.unknown_topic(), 1u);
  EXPECT_EQ(e.unknown_plant(), 1u);
}

TEST(ServerSession, ArbitraryBytesNeverThrow) {
  Engine e(Config(), 0);
  std::mt19937 rng(7);
  for (int k = 0; k < 2000; ++k) {
    std::string payload(rng() % 64, '\0');
    for (auto& ch : payload) ch = static_cast<char>(rng() % 256);
    std::string topic =
        k % 3 == 0 ? "aemc/v1/plant/p1/meas" : (k % 3 == 1 ? "aemc/v1/plant/p1/target" : payload);
    EXPECT_NO_THROW(e.Handle(topic, payload, k * 1000));
  }
  EXPECT_EQ(e.session(0).counters().Get(Counter::kProcessed), 0u);
}

// ---- execution and timing modes ---------------------------------------------------------

TEST(ServerSession, PeriodicModeCommandsFromTheNewestEstimate) {
  nlohmann::json j = ConfigJson();
  j["plants"][0]["execution"] = {{"mode", "periodic"}, {"period_s", 0.04}};
  Loop loop(Config(j));
  const LoopSim::Sample s = loop.sim.Next();
  EXPECT_TRUE(loop.Deliver(s).empty());  // no command per measurement in periodic mode
  Outbox out;
  const std::int64_t t1 = s.recv_us + 5;
  EXPECT_LE(loop.engine->next_deadline_us(), t1);
  loop.engine->Tick(t1, &out);
  loop.Take(out);
  ASSERT_EQ(loop.cmds.size(), 1u);
  EXPECT_EQ(loop.cmds[0].in_reply_to, s.seq);
  EXPECT_EQ(loop.cmds[0].t_us, t1);
  EXPECT_EQ(loop.engine->next_deadline_us(), t1 + 40000);
  out.Clear();
  loop.engine->Tick(t1 + 39999, &out);
  EXPECT_TRUE(out.empty());
  loop.engine->Tick(t1 + 40000, &out);
  loop.Take(out);
  ASSERT_EQ(loop.cmds.size(), 2u);
  EXPECT_EQ(loop.cmds[1].seq, 2u);
  EXPECT_EQ(loop.cmds[1].in_reply_to, s.seq);  // still the newest measurement
  // Silent for longer than the longest accepted interval (2 s): no more commands.
  out.Clear();
  loop.engine->Tick(s.recv_us + 2100000, &out);
  EXPECT_TRUE(out.empty());
}

TEST(ServerSession, CounterModeUnwrapsTicks) {
  nlohmann::json j = ConfigJson();
  j["plants"][0]["timing"] = {{"mode", "counter"}, {"counter_bits", 16}, {"tick_s", 1e-4}};
  Loop loop(Config(j));
  // 40 ms per sample = 400 ticks; 16 bits wrap every 6.5536 s (164 samples).
  for (std::uint64_t k = 1; k <= 400; ++k) {
    proto::Meas m;
    m.seq = k;
    m.ticks = static_cast<std::uint32_t>((k * 400) % 65536);
    m.y = {0.0};
    loop.Inject(kMeasTopic, proto::encode(m), static_cast<std::int64_t>(k) * 40000);
    ASSERT_EQ(loop.session().unit().last_stamp_us(), static_cast<std::int64_t>(k) * 40000) << k;
  }
  EXPECT_EQ(loop.session().counters().Get(Counter::kProcessed), 400u);
  EXPECT_EQ(loop.cmds.size(), 400u);
  proto::Meas stamped;
  stamped.seq = 401;
  stamped.t_us = 1;
  stamped.y = {0.0};
  EXPECT_TRUE(loop.Inject(kMeasTopic, proto::encode(stamped), 401 * 40000).empty());
  EXPECT_EQ(loop.session().counters().Get(Counter::kRejectedTimingMode), 1u);
  proto::Meas wide;
  wide.seq = 401;
  wide.ticks = 70000;  // does not fit 16 bits
  wide.y = {0.0};
  EXPECT_TRUE(loop.Inject(kMeasTopic, proto::encode(wide), 401 * 40000).empty());
  EXPECT_EQ(loop.session().counters().Get(Counter::kRejectedOutOfRange), 1u);
}

TEST(ServerSession, HorizonPlansTheFollowingSteps) {
  nlohmann::json j = ConfigJson();
  j["plants"][0]["command"]["horizon_steps"] = 5;
  Loop loop(Config(j));
  proto::Target t;
  t.r = 1.0;
  loop.Inject(kTargetTopic, proto::encode(t), 0);
  for (int k = 0; k < 3; ++k) loop.Step();
  const proto::Cmd& c = loop.cmds.back();
  ASSERT_TRUE(c.horizon.has_value());
  EXPECT_EQ(c.horizon->dt_us, 40000);  // the last T_i
  ASSERT_EQ(c.horizon->u.size(), 5u);
  // Accelerating towards the target: the plan is not a copy of u.
  EXPECT_NE(c.horizon->u[4][0], c.u[0]);
  // Planning did not touch the real unit: the command history only has the real commands.
  EXPECT_EQ(loop.session().unit().counters().commands, 3u);
}

TEST(ServerSession, LongestHorizonIsPlanned) {
  nlohmann::json j = ConfigJson();
  j["plants"][0]["command"]["horizon_steps"] = control::kMaxHorizon;
  Loop loop(Config(j));
  loop.Step();
  loop.Step();
  ASSERT_EQ(loop.cmds.size(), 2u);
  ASSERT_TRUE(loop.cmds.back().horizon.has_value());
  EXPECT_EQ(loop.cmds.back().horizon->u.size(), static_cast<std::size_t>(control::kMaxHorizon));
}

// Every command is one ControllerUnit::CommandAt(CommandRequest): replayed on a copy of the unit
// taken before the measurement, the request the daemon is documented to make (apply time:
// the stamp answered before anything is learned, apply_at_us when scheduled, the expected
// arrival for an on-arrival probe; K and the horizon spacing for the newest T_i; validity and
// horizon recorded) gives the same u, the same horizon and the same command history (the
// prediction past the horizon and the validity, where the plant falls back to the safe
// command, agrees).
TEST(ServerSession, EachCommandIsOneCommandAtWithItsValidityAndHorizon) {
  nlohmann::json j = ConfigJson();
  j["plants"][0]["command"]["horizon_steps"] = 4;
  j["plants"][0]["command"]["safe_u"] = {-7.0};  // distinct from u and from zero
  // Never saturated (y stays 0 while u pushes): u depends on the apply time throughout.
  j["plants"][0]["controller"]["control"]["u_min"] = {-1e9};
  j["plants"][0]["controller"]["control"]["u_max"] = {1e9};
  const ServerConfig cfg = Config(j);
  Loop loop(cfg);
  proto::Target target;
  target.r = 2.0;  // a moving reference: u depends on the apply time
  loop.Inject(kTargetTopic, proto::encode(target), 0);
  loop.Step();
  int unlearned = 0, scheduled = 0, probes = 0;
  for (int k = 0; k < 400; ++k) {
    control::ControllerUnit twin = loop.session().unit();
    const LoopSim::Sample s = loop.sim.Next();
    const auto sent = proto::decode_meas(s.payload, proto::Limits{});
    ASSERT_TRUE(sent.ok());
    const std::optional<proto::Applied>& echo = sent.value().applied;
    const std::size_t n = loop.cmds.size();
    loop.Deliver(s);
    ASSERT_EQ(loop.cmds.size(), n + 1);
    const proto::Cmd& c = loop.cmds.back();

    // The echo as the loop core passes it: a sample echoing nothing says no command was in
    // force at it.
    control::ControllerUnit::EchoIn e{0, 0, false};
    if (echo) e = control::ControllerUnit::EchoIn{echo->seq, echo->t_us, true};
    control::MeasurementIn in;
    in.t_us = s.t_us;
    in.y = control::VecY::Constant(1, loop.sim.y);
    ASSERT_EQ(twin.Feed(in, &e).status, control::Status::kOk);
    const control::DelayEstimator& d = loop.session().delay();
    control::CommandRequest req;
    if (c.apply_at_us > 0) {
      req.t_apply_us = c.apply_at_us;
      ++scheduled;
    } else if (d.learned()) {
      req.t_apply_us = d.ExpectedArrival(c.t_us);
      ++probes;
    } else {
      req.t_apply_us = s.t_us;
      ++unlearned;
    }
    req.hold_s = twin.last_interval_s();
    req.seq = c.seq;
    req.valid_us = 300000;
    req.horizon_steps = 4;
    req.horizon_dt_us = 40000;
    req.on_arrival = c.apply_at_us == 0;  // timed from its arrival, which the echo tells
    control::ControllerUnit other = twin;  // the same command for another apply time
    const control::CommandOut want = twin.CommandAt(req);
    ASSERT_EQ(want.status, control::Status::kOk);
    ASSERT_EQ(c.u.size(), 1u);
    ASSERT_EQ(c.u[0], want.u(0)) << "command " << k;
    ASSERT_TRUE(c.horizon.has_value());
    ASSERT_EQ(c.horizon->dt_us, 40000);
    ASSERT_EQ(c.horizon->u.size(), 4u);
    for (int h = 0; h < 4; ++h) {
      ASSERT_EQ(c.horizon->u[static_cast<std::size_t>(h)][0], want.horizon(0, h)) << k << " " << h;
    }
    for (const std::int64_t dt : {60000, 170000, 290000, 450000, 900000}) {
      const control::VecX a = loop.session().unit().PredictTo(req.t_apply_us + dt);
      const control::VecX b = twin.PredictTo(req.t_apply_us + dt);
      ASSERT_EQ(a, b) << "command " << k << ", " << dt << " us after its apply time";
    }
    if (c.apply_at_us == 0 && d.learned()) {
      // A probe predicted to the scheduled time instead would be a different command.
      control::CommandRequest sched = req;
      sched.t_apply_us = c.t_us + d.offset_down_us() + 20000;
      EXPECT_NE(other.CommandAt(sched).u(0), c.u[0]);
    }
  }
  EXPECT_GT(unlearned, 10);
  EXPECT_GT(scheduled, 100);
  // Probes exercise the on-arrival path: one per window of 64 commands without an exact
  // sample (DelayEstimator), so a handful in 400 commands.
  EXPECT_GE(probes, 3);
}

TEST(ServerSession, StateCarriesEstimateEigenvaluesAndCounters) {
  nlohmann::json j = ConfigJson();
  j["state_rate_hz"] = 10;
  Loop loop(Config(j));
  Outbox out;
  loop.engine->Tick(100000, &out);
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(out[0].kind, Publication::Kind::kState);
  EXPECT_EQ(out[0].message.topic, "aemc/v1/plant/p1/state");
  auto st = proto::decode_state(out[0].message.payload, proto::Limits{});
  ASSERT_TRUE(st.ok()) << proto::to_string(st.error());
  EXPECT_FALSE(st.value().delay_s.has_value());
  EXPECT_EQ(st.value().x_hat.size(), 2u);  // position, velocity
  EXPECT_EQ(st.value().d_hat.size(), 1u);  // force disturbance
  loop.sim.y = 0.25;
  for (int k = 0; k < 40; ++k) loop.Step();
  loop.Inject(kMeasTopic, "{\"v\":2}", 1);
  out.Clear();
  loop.engine->Tick(200000, &out);
  ASSERT_EQ(out.size(), 1u);
  st = proto::decode_state(out[0].message.payload, proto::Limits{});
  ASSERT_TRUE(st.ok()) << proto::to_string(st.error());
  const proto::State& s = st.value();
  EXPECT_NEAR(s.x_hat[0], 0.25, 0.05);
  EXPECT_DOUBLE_EQ(s.T_s, 0.04);
  EXPECT_EQ(s.eig_obs.size(), 3u);
  EXPECT_EQ(s.eig_ctl.size(), 2u);
  // Exact mapping: lambda = exp(s T) for s = -0.8 rad/s at T = 40 ms (some order).
  const double want = std::exp(-0.8 * 0.04);
  EXPECT_TRUE(std::abs(s.eig_ctl[0].real() - want) < 1e-9 ||
              std::abs(s.eig_ctl[1].real() - want) < 1e-9);
  EXPECT_TRUE(s.delay_s.has_value());
  EXPECT_EQ(s.counters.at("received"), 41u);
  EXPECT_EQ(s.counters.at("processed"), 40u);
  EXPECT_EQ(s.counters.at("rejected_wrong_version"), 1u);
  EXPECT_EQ(s.counters.at("commands_sent"), 40u);
  EXPECT_EQ(s.counters.at("ctl_accepted"), 40u);
  EXPECT_EQ(s.plant_t_us, loop.session().unit().last_stamp_us());
  // The reference at the estimate's stamp: held at the first estimate (y = 0) without a target.
  ASSERT_TRUE(s.r_ref.has_value());
  EXPECT_EQ(s.r_ref->size(), 1u);
}

// Position of a bang-coast-bang profile from rest over a distance d >= v_max^2 / a_max (so it
// reaches v_max), tau s after it starts: accelerate at a_max for v_max / a_max, coast at v_max,
// brake at a_max, then hold at d. Written from the limits, not from the generator's code.
double TrapezoidProfile(double d, double v_max, double a_max, double tau) {
  const double ta = v_max / a_max;
  const double d_acc = 0.5 * a_max * ta * ta;
  const double total = 2.0 * ta + (d - 2.0 * d_acc) / v_max;
  if (tau <= 0.0) return 0.0;
  if (tau < ta) return 0.5 * a_max * tau * tau;
  if (tau < total - ta) return d_acc + v_max * (tau - ta);
  if (tau < total) return d - 0.5 * a_max * (total - tau) * (total - tau);
  return d;
}

TEST(ServerSession, StateReferenceFollowsTheProfileAfterATarget) {
  nlohmann::json j = ConfigJson();
  j["state_rate_hz"] = 25;
  Loop loop(Config(j));
  // No measurement yet: no reference.
  EXPECT_FALSE(loop.session().MakeState(1).r_ref.has_value());
  for (int k = 0; k < 30; ++k) loop.Step();
  const proto::State held = loop.session().MakeState(2);
  ASSERT_TRUE(held.r_ref.has_value());
  const double r0 = held.r_ref->at(0);
  EXPECT_NEAR(r0, 0.0, 1e-9);  // the reference starts at the first estimate of y = 0
  // The target arrives when the newest sample does, so it starts at that sample's stamp.
  const LoopSim::Sample at = loop.sim.Next();
  loop.Deliver(at);
  const double step = 2.0;
  proto::Target t;
  t.r = r0 + step;
  loop.Inject(kTargetTopic, proto::encode(t), at.recv_us);
  ASSERT_EQ(loop.session().counters().Get(Counter::kTargetsApplied), 1u);
  // PlantJson reference: v_max 0.5 m/s, a_max 0.2 m/s^2; 2 m >= 0.5^2 / 0.2 = 1.25 m, so the
  // profile coasts: 2.5 s accelerating, 1.5 s at 0.5 m/s, 2.5 s braking: 6.5 s.
  const double v_max = 0.5, a_max = 0.2, ramp_s = 2 * v_max / a_max + (step - 1.25) / v_max;
  int between = 0, at_target = 0;
  double previous = r0;
  for (int k = 0; k < 200; ++k) {  // 8 s at 25 Hz
    const LoopSim::Sample smp = loop.sim.Next();
    loop.Deliver(smp);
    Outbox out;
    loop.engine->Tick(smp.recv_us, &out);
    ASSERT_EQ(out.size(), 1u);
    loop.Take(out);
    auto st = proto::decode_state(out[0].message.payload, proto::Limits{});
    ASSERT_TRUE(st.ok()) << proto::to_string(st.error());
    const proto::State& s = st.value();
    ASSERT_EQ(s.plant_t_us, smp.t_us);
    ASSERT_TRUE(s.r_ref.has_value());
    ASSERT_EQ(s.r_ref->size(), 1u);
    const double r = s.r_ref->at(0);
    const double tau = static_cast<double>(smp.t_us - at.t_us) * 1e-6;
    SCOPED_TRACE(tau);
    EXPECT_NEAR(r - r0, TrapezoidProfile(step, v_max, a_max, tau), 1e-9);
    EXPECT_GE(r, previous);  // a step up from rest never moves the reference back
    previous = r;
    if (tau < ramp_s) {
      EXPECT_GT(r, r0);
      EXPECT_LT(r, t.r);
      ++between;
    } else {
      EXPECT_EQ(r, t.r);  // held exactly at the target
      ++at_target;
    }
    // The estimate-error gauge is the same reference at the same stamp.
    EXPECT_DOUBLE_EQ(loop.session().Gauges(smp.recv_us).estimate_error, s.x_hat[0] - r);
  }
  EXPECT_GE(between, 150);  // 6.5 s of 8 s at 25 Hz: 162 samples
  EXPECT_GE(at_target, 30);
}

TEST(ServerSession, PlantRestartIsDetectedAndServed) {
  Loop loop(Config());
  for (int k = 0; k < 60; ++k) loop.Step();
  ASSERT_GT(loop.cmds.back().apply_at_us, 0);
  // The plant restarts: seq from 1 again, its clock from a new epoch (earlier stamps).
  LoopSim fresh;
  fresh.t0_plant_us = 1000000;
  fresh.clock_offset_us = -15000000;  // server time keeps going forward
  loop.sim = fresh;
  const std::size_t before = loop.cmds.size();
  for (int k = 0; k < 80; ++k) loop.Step();
  EXPECT_GT(loop.cmds.size(), before);
  EXPECT_GE(loop.session().counters().Get(Counter::kResyncs), 1u);
  // Served again on the new clock: apply times re-learned for the new offset.
  const std::int64_t offset = loop.sim.downlink_us + loop.sim.clock_offset_us;
  const proto::Cmd& last = loop.cmds.back();
  EXPECT_EQ(last.apply_at_us - last.t_us, offset + 20000);
}

TEST(ServerSession, PublishFailuresAreCounted) {
  Engine e(Config(), 0);
  LoopSim sim;
  const LoopSim::Sample s = sim.Next();
  Outbox out;
  e.Handle(kMeasTopic, s.payload, s.recv_us, s.recv_us, false, &out);
  ASSERT_EQ(out.size(), 1u);
  e.OnPublished(out[0], false);
  EXPECT_EQ(e.session(0).counters().Get(Counter::kPublishFailed), 1u);
  EXPECT_EQ(e.session(0).counters().Get(Counter::kCommandsSent), 0u);
  // ... and the loop forgets the command: the plant never gets it.
  EXPECT_EQ(e.session(0).loop().counters().not_sent, 1u);
}

}  // namespace
}  // namespace aemc::server

namespace aemc::server {
namespace {

// A measurement of sensor channel `ch` stamped t_us.
proto::Meas ChannelMeas(std::uint64_t seq, std::uint32_t ch, std::int64_t t_us,
                        std::vector<double> y) {
  proto::Meas m;
  m.seq = seq;
  m.ch = ch;
  m.t_us = t_us;
  m.y = std::move(y);
  return m;
}

// Two sensors (position ch 0, velocity ch 1): the state's counters carry every channel's
// (ch<i>_*) and a bad measurement of a channel counts under it, the plant's reason counter
// too, with the estimate untouched; an undeclared ch has no channel and counts in the plant's.
TEST(ServerSession, CountsPerSensorChannelInTheState) {
  nlohmann::json j = testing::ConfigJson();
  j["plants"][0]["sensors"] = {{{"c", {1.0, 0.0, 0.0}}, {"rate_hz", 5.0}, {"noise", 0.5}},
                               {{"c", {0.0, 1.0, 0.0}}, {"rate_hz", 50.0}, {"noise", 0.05}}};
  Loop loop(Config(j));
  const auto meas = [](std::uint64_t seq, std::uint32_t ch, std::int64_t t_us, double y) {
    return ChannelMeas(seq, ch, t_us, {y});
  };
  loop.Inject(kMeasTopic, proto::encode(meas(1, 0, 1000000, 0.5)), 1000000);
  loop.Inject(kMeasTopic, proto::encode(meas(2, 1, 1020000, 0.1)), 1020000);
  const control::VecX before = loop.session().loop().unit().estimate();
  proto::Meas ticks = meas(3, 1, 0, 0.1);
  ticks.t_us.reset();
  ticks.ticks = 77;
  loop.Inject(kMeasTopic, proto::encode(ticks), 1040000);
  loop.Inject(kMeasTopic, proto::encode(meas(4, 5, 1060000, 0.1)), 1060000);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(loop.session().loop().unit().estimate()(i), before(i));
  const proto::State st = loop.session().MakeState(2000000);
  EXPECT_EQ(st.counters.at("ch0_received"), 1u);
  EXPECT_EQ(st.counters.at("ch0_processed"), 1u);
  EXPECT_EQ(st.counters.at("ch1_received"), 2u);
  EXPECT_EQ(st.counters.at("ch1_processed"), 1u);
  EXPECT_EQ(st.counters.at("ch1_rejected_timing_mode"), 1u);
  EXPECT_EQ(st.counters.at("ch1_rejected_wrong_size"), 0u);
  EXPECT_EQ(st.counters.at("rejected_timing_mode"), 1u);
  EXPECT_EQ(st.counters.at("rejected_unknown_channel"), 1u);
  EXPECT_EQ(st.counters.at("received"), 4u);
  EXPECT_EQ(st.counters.count("ch2_received"), 0u);
  // The state with the new names still decodes (they are counter names, not new fields).
  EXPECT_TRUE(proto::decode_state(proto::encode(st), proto::Limits{}).ok());
}

// A multi-row sensor: ch 1 reads position and velocity (c an array of two rows, y of size 2 on
// the wire, 5 Hz) beside a one-row velocity sensor (ch 0, 50 Hz). A y of the wrong size for its
// channel (1 on ch 1, 2 on ch 0) passes the decoder (the plant's channels take 1 or 2) and is
// refused by the controller: counted under that channel and the plant's rejected_wrong_size, the
// estimate untouched; a y larger than any channel's is the decoder's refusal (no channel).
TEST(ServerSession, MultiRowSensorChecksTheSizeOfYPerChannel) {
  nlohmann::json j = testing::ConfigJson();
  j["plants"][0]["sensors"] = {
      {{"c", {0.0, 1.0, 0.0}}, {"rate_hz", 50.0}, {"noise", 0.05}},
      {{"c", {{1.0, 0.0, 0.0}, {0.0, 1.0, 0.0}}}, {"rate_hz", 5.0}, {"noise", 0.5}}};
  const ServerConfig cfg = Config(j);
  EXPECT_EQ(cfg.plants[0].controller.channel_sizes, (std::vector<int>{1, 2}));
  EXPECT_EQ(cfg.plants[0].controller.model.ny, 3);
  Loop loop(cfg);
  loop.Inject(kMeasTopic, proto::encode(ChannelMeas(1, 1, 1000000, {0.5, 0.1})), 1000000);
  loop.Inject(kMeasTopic, proto::encode(ChannelMeas(2, 0, 1020000, {0.1})), 1020000);
  const control::VecX before = loop.session().loop().unit().estimate();
  loop.Inject(kMeasTopic, proto::encode(ChannelMeas(3, 1, 1040000, {0.5})), 1040000);
  loop.Inject(kMeasTopic, proto::encode(ChannelMeas(4, 0, 1060000, {0.5, 0.1})), 1060000);
  loop.Inject(kMeasTopic, proto::encode(ChannelMeas(5, 1, 1080000, {0.5, 0.1, 0.0})), 1080000);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(loop.session().loop().unit().estimate()(i), before(i));
  EXPECT_EQ(loop.session().loop().unit().last_stamp_us(), 1020000);
  const proto::State st = loop.session().MakeState(2000000);
  EXPECT_EQ(st.counters.at("ch0_received"), 2u);
  EXPECT_EQ(st.counters.at("ch0_processed"), 1u);
  EXPECT_EQ(st.counters.at("ch0_rejected_wrong_size"), 1u);
  EXPECT_EQ(st.counters.at("ch1_received"), 2u);
  EXPECT_EQ(st.counters.at("ch1_processed"), 1u);
  EXPECT_EQ(st.counters.at("ch1_rejected_wrong_size"), 1u);
  // Two from the controller (per channel) and the decoder's size-3 y.
  EXPECT_EQ(st.counters.at("rejected_wrong_size"), 3u);
  // The next good two-row measurement goes on as if nothing had happened.
  loop.Inject(kMeasTopic, proto::encode(ChannelMeas(6, 1, 1100000, {0.53, 0.1})), 1100000);
  EXPECT_EQ(loop.session().loop().unit().last_stamp_us(), 1100000);
}

}  // namespace
}  // namespace aemc::server
