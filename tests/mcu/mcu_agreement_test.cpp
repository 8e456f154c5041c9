// The C99 microcontroller core (examples/mcu/aemc_mcu.c) against the C++ station it ports
// (loop::PlantStation over plant::CommandBuffer) on the random command streams of the C API's
// agreement test (tests/plant_c/command_stream.h: stale, duplicated, reordered, late, expired,
// on-arrival commands, horizons up to one entry longer than kept, clock steps, times that go
// back), with bad commands mixed in (non-finite values, bad times, the wrong nu). Every event
// must give the same result, value in force, applied command (seq, effect time, horizon index,
// end step, fallback flag and instant), next change, pending count, measurement seq, stamp and
// echo, and the same counters at the end.
//
// This file is compiled once per core build (tests/mcu/CMakeLists.txt): capacities and the
// number type come from the AEMC_MCU_* macros. With AEMC_MCU_REAL = double the core does the
// same IEEE operations in the same order as the C++ (the core is built with -ffp-contract=off;
// the C++ is built for plain x86-64, which has no FMA to contract to), so values are compared
// exactly; with float, u is rounded to float on arrival and the ramp is
// computed in float, so values are compared to kTolerance (times, seqs, counters stay exact:
// they are integers on both sides).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "aemc/loop/plant_station.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/loop_messages.h"
#include "aemc_mcu.h"
#include "aemc_mcu_codec.h"
#include "command_stream.h"

namespace aemc {
namespace {

constexpr bool kExact = sizeof(aemc_mcu_real) == sizeof(double);
// Float build: the stream's values are N(0, 2) (|u| < 20 in practice), float keeps 24 bits
// (relative 6e-8), the ramp adds a few roundings: errors of a few 1e-6 at most; 1e-4 leaves a
// margin of 10x and still tells apart any two different entries of a stream (they differ by
// O(1)).
constexpr double kTolerance = kExact ? 0.0 : 1e-4;

struct Case {
  std::size_t nu = 1, ny = 1, max_horizon = 4, max_pending = 4;
  plant::EndOfHorizon rule = plant::EndOfHorizon::kRamp;
  std::int64_t ramp_us = 2000;
  std::int64_t offset_us = 1'000'000;
};

double SafeU(std::size_t i) { return 0.25 * double(i) - 0.5; }

loop::StationConfig StationFor(const Case& c) {
  loop::StationConfig sc;
  sc.buffer.nu = c.nu;
  sc.buffer.max_horizon = c.max_horizon;
  sc.buffer.max_pending = c.max_pending;
  for (std::size_t i = 0; i < c.nu; ++i) sc.buffer.safe_u.push_back(SafeU(i));
  sc.buffer.end_of_horizon = c.rule;
  sc.buffer.ramp_us = c.ramp_us;
  sc.clock_offset_us = c.offset_us;
  return sc;
}

aemc_mcu_config McuFor(const Case& c) {
  aemc_mcu_config mc;
  aemc_mcu_config_defaults(&mc, c.nu);
  mc.max_horizon = c.max_horizon;
  mc.max_pending = c.max_pending;
  for (std::size_t i = 0; i < c.nu; ++i) mc.safe_u[i] = static_cast<aemc_mcu_real>(SafeU(i));
  mc.end_of_horizon = static_cast<aemc_mcu_end_of_horizon>(static_cast<int>(c.rule));
  mc.ramp_us = c.ramp_us;
  return mc;
}

// The loop command as the MCU command: what fits the compiled arrays is copied, the sizes are
// kept as they are (the core rejects a wrong nu or a too long horizon before reading values).
aemc_mcu_cmd ToMcu(const loop::Command& c) {
  aemc_mcu_cmd m;
  std::memset(&m, 0, sizeof m);
  m.seq = c.seq;
  m.apply_at_us = c.apply_at_us;
  m.nu = static_cast<std::size_t>(c.u.size());
  for (std::size_t j = 0; j < m.nu && j < AEMC_MCU_MAX_NU; ++j) {
    m.u[j] = static_cast<aemc_mcu_real>(c.u[static_cast<Eigen::Index>(j)]);
  }
  m.horizon_dt_us = c.horizon_dt_us;
  m.horizon_len = static_cast<std::size_t>(c.horizon.cols());
  const std::size_t cap = sizeof m.horizon / sizeof m.horizon[0];
  for (std::size_t k = 0; k < m.horizon_len; ++k) {
    for (std::size_t j = 0; j < m.nu; ++j) {
      if (k * m.nu + j < cap) {
        m.horizon[k * m.nu + j] = static_cast<aemc_mcu_real>(
            c.horizon(static_cast<Eigen::Index>(j), static_cast<Eigen::Index>(k)));
      }
    }
  }
  m.valid_us = c.valid_us;
  return m;
}

plant::SubmitResult AsSubmitResult(aemc_mcu_status s) {
  if (s == AEMC_MCU_ACCEPTED) return plant::SubmitResult::kAccepted;
  if (s == AEMC_MCU_STALE) return plant::SubmitResult::kStale;
  if (s == AEMC_MCU_EXPIRED) return plant::SubmitResult::kExpired;
  EXPECT_TRUE(aemc_mcu_status_is_invalid(s)) << aemc_mcu_status_name(s);
  return plant::SubmitResult::kInvalid;
}

// A decoded stream command, or none for a payload no size makes valid (truncated ones, a zero
// validity): tried with the plant's nu, then with nu + 1 (the stream's wrong size), with one
// horizon entry more than kept so that too long horizons reach both buffers.
std::optional<loop::Command> Decode(const Case& c, const drive_event& e) {
  proto::Limits limits;
  limits.ny = c.ny;
  limits.max_horizon = std::min(c.max_horizon + 1, static_cast<std::size_t>(control::kMaxHorizon));
  for (std::size_t nu : {c.nu, c.nu + 1}) {
    if (nu > static_cast<std::size_t>(control::kMaxInputs)) break;
    limits.nu = nu;
    auto r = proto::decode_cmd(std::string_view(e.payload, e.len), limits);
    if (r.ok()) return proto::ToLoop(r.value());
  }
  return std::nullopt;
}

// Now and then a bad command the wire cannot carry (the decoder refuses these): a NaN or an
// infinity, a negative apply time, a validity <= 0, a horizon spacing of 0 or < 0.
void Spoil(std::mt19937_64& rng, loop::Command* cmd) {
  const double inf = std::numeric_limits<double>::infinity();
  switch (rng() % 40) {
    case 0:
      cmd->u[0] = std::numeric_limits<double>::quiet_NaN();
      break;
    case 1:
      if (cmd->horizon.cols() > 0) cmd->horizon(0, cmd->horizon.cols() - 1) = -inf;
      break;
    case 2:
      cmd->apply_at_us = -1;
      break;
    case 3:
      cmd->valid_us = (rng() % 2 == 0) ? 0 : -5;
      break;
    case 4:
      if (cmd->horizon.cols() > 0) cmd->horizon_dt_us = (rng() % 2 == 0) ? 0 : -7;
      break;
    default:
      break;
  }
}

void ExpectAppliedEqual(const plant::AppliedCommand& w, const aemc_mcu_applied& g) {
  ASSERT_EQ(g.has_command != 0, w.has_command);
  ASSERT_EQ(g.fallback != 0, w.fallback);
  ASSERT_EQ(g.seq, w.seq);
  ASSERT_EQ(g.t_us, w.t_us);
  ASSERT_EQ(g.horizon_index, w.horizon_index);
  ASSERT_EQ(g.end_step, w.end_step);
  ASSERT_EQ(g.since_us, w.since_us);  // the fallback instant, once in fallback
}

void ExpectValuesEqual(const std::vector<double>& w, const aemc_mcu_real* g) {
  for (std::size_t k = 0; k < w.size(); ++k) {
    if (kExact) {
      ASSERT_EQ(static_cast<double>(g[k]), w[k]) << "u[" << k << "]";
    } else {
      ASSERT_NEAR(static_cast<double>(g[k]), w[k], kTolerance) << "u[" << k << "]";
    }
  }
}

struct Totals {
  std::uint64_t accepted = 0, stale = 0, expired = 0, invalid = 0, fallbacks = 0, horizon = 0,
                horizon_ends = 0, overflow = 0, superseded = 0, late = 0, too_long = 0,
                samples_echoed = 0;
};

void RunCase(const Case& c, std::uint64_t seed, Totals* totals) {
  SCOPED_TRACE("seed " + std::to_string(seed) + " nu " + std::to_string(c.nu) + " H " +
               std::to_string(c.max_horizon) + " pending " + std::to_string(c.max_pending) +
               " rule " + plant::to_string(c.rule) + " ramp " + std::to_string(c.ramp_us));
  const Stream s = MakeStream({c.nu, c.ny, c.max_horizon, c.offset_us}, seed, 400);
  std::mt19937_64 spoil(seed * 7919);
  loop::PlantStation st(StationFor(c), nullptr);
  aemc_mcu_core core;
  const aemc_mcu_config mc = McuFor(c);
  ASSERT_EQ(aemc_mcu_init(&core, &mc), AEMC_MCU_ACCEPTED);
  std::int64_t offset = c.offset_us;  // plant clock - host time: the MCU is given plant time
  for (std::size_t i = 0; i < s.events.size(); ++i) {
    SCOPED_TRACE("event " + std::to_string(i));
    const drive_event& e = s.events[i];
    if (e.kind == DRIVE_COMMAND_PAYLOAD) {
      std::optional<loop::Command> cmd = Decode(c, e);
      if (!cmd) continue;  // neither side sees it (the C API counts it as a decode error)
      Spoil(spoil, &*cmd);
      const aemc_mcu_cmd m = ToMcu(*cmd);
      if (m.horizon_len > c.max_horizon) ++totals->too_long;
      // Advance first, so that the snapshot is the state the command meets.
      aemc_mcu_tick(&core, e.t_us + offset);
      aemc_mcu_core before;
      std::memcpy(&before, &core, sizeof core);
      const plant::SubmitResult want = st.OnCommand(*cmd, e.t_us);
      const aemc_mcu_status got = aemc_mcu_submit(&core, &m, e.t_us + offset);
      ASSERT_EQ(to_string(AsSubmitResult(got)), to_string(want)) << aemc_mcu_status_name(got);
      if (got != AEMC_MCU_ACCEPTED) {  // untouched but for its counter
        std::uint64_t* counter = got == AEMC_MCU_STALE     ? &before.counters.stale
                                 : got == AEMC_MCU_EXPIRED ? &before.counters.expired
                                                           : &before.counters.invalid;
        ++*counter;
        ASSERT_EQ(std::memcmp(&before, &core, sizeof core), 0) << aemc_mcu_status_name(got);
      }
    } else if (e.kind == DRIVE_U_NOW) {
      st.Advance(e.t_us);
      const aemc_mcu_real* u = aemc_mcu_tick(&core, e.t_us + offset);
      ExpectValuesEqual(st.input(), u);
    } else if (e.kind == DRIVE_SAMPLE) {
      control::VecY y(static_cast<Eigen::Index>(c.ny));
      for (std::size_t k = 0; k < c.ny; ++k) y[static_cast<Eigen::Index>(k)] = e.y[k];
      const loop::Measurement w = st.Sample(e.t_us, y);
      aemc_mcu_meas_header g;
      aemc_mcu_sample(&core, e.t_us + offset, &g);
      ASSERT_EQ(g.seq, w.seq);
      ASSERT_EQ(g.t_us, w.t_us);
      ASSERT_EQ(g.has_applied != 0, w.has_applied);
      if (w.has_applied) {
        ASSERT_EQ(g.applied_seq, w.applied.seq);
        ASSERT_EQ(g.applied_t_us, w.applied.t_us);
        ++totals->samples_echoed;
      }
    } else {
      st.StepClock(e.t_us);
      aemc_mcu_shift_clock(&core, e.t_us);
      offset += e.t_us;
    }
    ExpectAppliedEqual(st.applied(), *aemc_mcu_get_applied(&core));
    ExpectValuesEqual(st.input(), aemc_mcu_current(&core));
    ASSERT_EQ(aemc_mcu_next_change_us(&core), st.buffer().next_change_us());
    ASSERT_EQ(aemc_mcu_pending(&core), st.buffer().pending());
    ASSERT_EQ(aemc_mcu_now_us(&core), st.buffer().now_us());
    if (::testing::Test::HasFatalFailure()) return;  // the first difference is enough
  }
  const plant::CommandBufferCounters& w = st.counters();
  const aemc_mcu_counters& g = *aemc_mcu_get_counters(&core);
  EXPECT_EQ(g.accepted, w.accepted);
  EXPECT_EQ(g.stale, w.stale);
  EXPECT_EQ(g.invalid, w.invalid);
  EXPECT_EQ(g.expired, w.expired);
  EXPECT_EQ(g.superseded, w.superseded);
  EXPECT_EQ(g.overflow, w.overflow);
  EXPECT_EQ(g.late_applied, w.late_applied);
  EXPECT_EQ(g.fallbacks, w.fallbacks);
  EXPECT_EQ(g.horizon_steps_used, w.horizon_steps_used);
  EXPECT_EQ(g.horizon_ends, w.horizon_ends);
  totals->accepted += w.accepted;
  totals->stale += w.stale;
  totals->expired += w.expired;
  totals->invalid += w.invalid;
  totals->fallbacks += w.fallbacks;
  totals->horizon += w.horizon_steps_used;
  totals->horizon_ends += w.horizon_ends;
  totals->overflow += w.overflow;
  totals->superseded += w.superseded;
  totals->late += w.late_applied;
}

std::size_t Pick(std::mt19937_64& rng, std::size_t lo, std::size_t hi) {
  return lo + static_cast<std::size_t>(rng() % (hi - lo + 1));
}

TEST(McuAgreement, RandomStreamsGiveWhatTheCppStationGives) {
  std::mt19937_64 pick(11);
  const plant::EndOfHorizon rules[] = {plant::EndOfHorizon::kHold, plant::EndOfHorizon::kRamp,
                                       plant::EndOfHorizon::kSafe};
  const std::size_t max_nu =
      std::min<std::size_t>(AEMC_MCU_MAX_NU, static_cast<std::size_t>(control::kMaxInputs));
  // The stream makes horizons up to max_horizon + 1 entries; the loop core holds 32.
  const std::size_t max_h = std::min<std::size_t>(
      AEMC_MCU_MAX_HORIZON, static_cast<std::size_t>(control::kMaxHorizon) - 1);
  Totals t;
  for (std::uint64_t seed = 1; seed <= 30; ++seed) {
    Case c;
    c.nu = Pick(pick, 1, max_nu);
    c.ny = Pick(pick, 1, 4);
    // Every third case keeps the compiled capacities: the too long horizons then do not fit
    // the compiled buffer (AEMC_MCU_ERR_HORIZON_TOO_LONG, as the C++ kInvalid).
    const bool full = seed % 3 == 0;
    c.max_horizon = full ? max_h : Pick(pick, 0, max_h);
    c.max_pending = full ? AEMC_MCU_MAX_PENDING : Pick(pick, 1, AEMC_MCU_MAX_PENDING);
    c.rule = rules[seed % 3 == 1 ? 1 : pick() % 3];
    c.ramp_us = static_cast<std::int64_t>(pick() % 6000);
    RunCase(c, seed, &t);
    if (HasFatalFailure()) return;
  }
  // The streams reach every outcome the comparison is about.
  EXPECT_GT(t.accepted, 100u);
  EXPECT_GT(t.stale, 10u);
  EXPECT_GT(t.expired, 10u);
  EXPECT_GT(t.invalid, 10u);
  EXPECT_GT(t.fallbacks, 10u);
  EXPECT_GT(t.horizon, 10u);
  EXPECT_GT(t.horizon_ends, 5u);
  EXPECT_GT(t.overflow + t.superseded, 5u);
  EXPECT_GT(t.late, 10u);
  EXPECT_GT(t.too_long, 10u);
  EXPECT_GT(t.samples_echoed, 100u);
}

// ---- bad input: a code each, the core untouched (but for the invalid counter)

class McuBadInput : public ::testing::Test {
 protected:
  void SetUp() override {
    aemc_mcu_config_defaults(&config_, 1);
    config_.max_horizon = AEMC_MCU_MAX_HORIZON > 1 ? AEMC_MCU_MAX_HORIZON - 1 : 0;
    ASSERT_EQ(aemc_mcu_init(&core_, &config_), AEMC_MCU_ACCEPTED);
    // One command in force, one waiting.
    aemc_mcu_cmd a = Good(1, 0);
    ASSERT_EQ(aemc_mcu_submit(&core_, &a, 1000), AEMC_MCU_ACCEPTED);
    aemc_mcu_cmd b = Good(2, 50000);
    ASSERT_EQ(aemc_mcu_submit(&core_, &b, 2000), AEMC_MCU_ACCEPTED);
    ASSERT_EQ(aemc_mcu_pending(&core_), 1u);
  }
  static aemc_mcu_cmd Good(std::uint64_t seq, std::int64_t apply_at_us) {
    aemc_mcu_cmd m;
    std::memset(&m, 0, sizeof m);
    m.seq = seq;
    m.apply_at_us = apply_at_us;
    m.nu = 1;
    m.u[0] = 0.5;
    m.valid_us = 100000;
    return m;
  }
  // Submits at the core's own time and checks the code and that only `invalid` moved.
  void ExpectRejected(const aemc_mcu_cmd& m, aemc_mcu_status want) {
    aemc_mcu_core before;
    std::memcpy(&before, &core_, sizeof core_);
    EXPECT_EQ(aemc_mcu_submit(&core_, &m, 2000), want) << aemc_mcu_status_name(want);
    ++before.counters.invalid;
    EXPECT_EQ(std::memcmp(&before, &core_, sizeof core_), 0) << aemc_mcu_status_name(want);
    // The C++ buffer refuses the same command.
    plant::CommandBufferConfig bc;
    bc.nu = 1;
    bc.max_horizon = config_.max_horizon;
    plant::CommandBuffer buffer(bc);
    plant::CommandView v;
    v.seq = m.seq;
    v.apply_at_us = m.apply_at_us;
    std::vector<double> values(1 + sizeof m.horizon / sizeof m.horizon[0]);
    for (std::size_t j = 0; j < m.nu && j < AEMC_MCU_MAX_NU; ++j) values[j] = double(m.u[j]);
    for (std::size_t k = 0; k + 1 < values.size(); ++k) values[k + 1] = double(m.horizon[k]);
    v.u = values.data();
    v.nu = m.nu;
    v.horizon_dt_us = m.horizon_dt_us;
    v.horizon = values.data() + 1;
    v.horizon_len = m.horizon_len;
    v.valid_us = m.valid_us;
    EXPECT_EQ(buffer.submit(v, 2000), plant::SubmitResult::kInvalid) << aemc_mcu_status_name(want);
  }
  aemc_mcu_config config_;
  aemc_mcu_core core_;
};

TEST_F(McuBadInput, EachBadCommandHasItsCodeAndChangesNothing) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  aemc_mcu_cmd m = Good(3, 0);
  m.nu = 2;
  ExpectRejected(m, AEMC_MCU_ERR_NU);
  m.nu = 0;
  ExpectRejected(m, AEMC_MCU_ERR_NU);
  m = Good(3, 0);
  m.u[0] = static_cast<aemc_mcu_real>(nan);
  ExpectRejected(m, AEMC_MCU_ERR_NON_FINITE);
  m.u[0] = static_cast<aemc_mcu_real>(inf);
  ExpectRejected(m, AEMC_MCU_ERR_NON_FINITE);
  m = Good(3, 0);
  m.apply_at_us = -1;
  ExpectRejected(m, AEMC_MCU_ERR_APPLY_AT);
  m = Good(3, 0);
  m.valid_us = 0;
  ExpectRejected(m, AEMC_MCU_ERR_VALID);
  m.valid_us = INT64_MIN;
  ExpectRejected(m, AEMC_MCU_ERR_VALID);
  // Longer than configured, and longer than the compiled buffer: refused before the values
  // are read (the array has AEMC_MCU_MAX_HORIZON entries).
  m = Good(3, 0);
  m.horizon_dt_us = 1000;
  m.horizon_len = config_.max_horizon + 1;
  ExpectRejected(m, AEMC_MCU_ERR_HORIZON_TOO_LONG);
  m.horizon_len = AEMC_MCU_MAX_HORIZON + 1;
  ExpectRejected(m, AEMC_MCU_ERR_HORIZON_TOO_LONG);
  m.horizon_len = SIZE_MAX;
  ExpectRejected(m, AEMC_MCU_ERR_HORIZON_TOO_LONG);
  if (config_.max_horizon >= 1) {
    m = Good(3, 0);
    m.horizon_len = 1;
    m.horizon_dt_us = 0;
    ExpectRejected(m, AEMC_MCU_ERR_HORIZON_DT);
    m.horizon_dt_us = -1;
    ExpectRejected(m, AEMC_MCU_ERR_HORIZON_DT);
    m.horizon_dt_us = 1000;
    m.horizon[0] = static_cast<aemc_mcu_real>(-inf);
    ExpectRejected(m, AEMC_MCU_ERR_NON_FINITE);
  }
  EXPECT_EQ(aemc_mcu_get_counters(&core_)->invalid, config_.max_horizon >= 1 ? 13u : 10u);
  // A NULL command: refused, nothing counted.
  EXPECT_EQ(aemc_mcu_submit(&core_, nullptr, 2000), AEMC_MCU_ERR_NULL);
  EXPECT_EQ(aemc_mcu_submit(nullptr, &m, 2000), AEMC_MCU_ERR_NULL);
  // The good commands are still there: the waiting one takes effect at its apply time.
  EXPECT_EQ(aemc_mcu_get_applied(&core_)->seq, 1u);
  aemc_mcu_tick(&core_, 50000);
  EXPECT_EQ(aemc_mcu_get_applied(&core_)->seq, 2u);
  EXPECT_EQ(aemc_mcu_get_counters(&core_)->accepted, 2u);
}

TEST_F(McuBadInput, EachBadConfigHasItsCodeAndLeavesTheCoreAsItWas) {
  struct Bad {
    void (*spoil)(aemc_mcu_config*);
    aemc_mcu_status want;
  };
  const Bad bad[] = {
      {[](aemc_mcu_config* c) { c->nu = 0; }, AEMC_MCU_ERR_CONFIG_NU},
      {[](aemc_mcu_config* c) { c->nu = AEMC_MCU_MAX_NU + 1; }, AEMC_MCU_ERR_CONFIG_NU},
      {[](aemc_mcu_config* c) { c->max_horizon = AEMC_MCU_MAX_HORIZON + 1; },
       AEMC_MCU_ERR_CONFIG_HORIZON},
      {[](aemc_mcu_config* c) { c->max_pending = 0; }, AEMC_MCU_ERR_CONFIG_PENDING},
      {[](aemc_mcu_config* c) { c->max_pending = AEMC_MCU_MAX_PENDING + 1; },
       AEMC_MCU_ERR_CONFIG_PENDING},
      {[](aemc_mcu_config* c) {
         c->safe_u[0] = static_cast<aemc_mcu_real>(std::numeric_limits<double>::quiet_NaN());
       },
       AEMC_MCU_ERR_CONFIG_SAFE_U},
      {[](aemc_mcu_config* c) { c->end_of_horizon = static_cast<aemc_mcu_end_of_horizon>(3); },
       AEMC_MCU_ERR_CONFIG_RULE},
      {[](aemc_mcu_config* c) { c->ramp_us = -1; }, AEMC_MCU_ERR_CONFIG_RAMP},
      {[](aemc_mcu_config* c) { c->ramp_us = 3600LL * 1000000 + 1; }, AEMC_MCU_ERR_CONFIG_RAMP},
  };
  for (const Bad& b : bad) {
    aemc_mcu_config c = config_;
    b.spoil(&c);
    aemc_mcu_core before;
    std::memcpy(&before, &core_, sizeof core_);
    EXPECT_EQ(aemc_mcu_init(&core_, &c), b.want) << aemc_mcu_status_name(b.want);
    EXPECT_EQ(std::memcmp(&before, &core_, sizeof core_), 0) << aemc_mcu_status_name(b.want);
    EXPECT_STRNE(aemc_mcu_status_name(b.want), "unknown");
  }
  EXPECT_EQ(aemc_mcu_init(nullptr, &config_), AEMC_MCU_ERR_NULL);
  EXPECT_EQ(aemc_mcu_init(&core_, nullptr), AEMC_MCU_ERR_NULL);
}

// ---- the protocol's formulas on one scripted command (numbers from docs/protocol.md)

TEST(McuScripted, RampAfterTheHorizonThenSafeAtTheValidityEnd) {
  if (AEMC_MCU_MAX_HORIZON < 2) GTEST_SKIP() << "needs a horizon of 2";
  aemc_mcu_config config;
  aemc_mcu_config_defaults(&config, 1);
  config.end_of_horizon = AEMC_MCU_RAMP;
  config.ramp_us = 3000;
  config.safe_u[0] = 0;
  aemc_mcu_core core;
  ASSERT_EQ(aemc_mcu_init(&core, &config), AEMC_MCU_ACCEPTED);
  aemc_mcu_meas_header h;
  aemc_mcu_sample(&core, 0, &h);  // before any command: seq 1, no echo
  EXPECT_EQ(h.seq, 1u);
  EXPECT_EQ(h.has_applied, 0);
  // r = 10000, H = 2 entries of 1000 us: u 3 until 11000, 1 until 12000, 2 until E = 13000,
  // then ramp step m (from E + (m - 1) dt) = 2 + (0 - 2) min(1, m 1000 / 3000), expiry at
  // r + valid = 30000.
  aemc_mcu_cmd m;
  std::memset(&m, 0, sizeof m);
  m.seq = 7;
  m.apply_at_us = 10000;
  m.nu = 1;
  m.u[0] = 3;
  m.horizon_dt_us = 1000;
  m.horizon_len = 2;
  m.horizon[0] = 1;
  m.horizon[1] = 2;
  m.valid_us = 20000;
  ASSERT_EQ(aemc_mcu_submit(&core, &m, 9000), AEMC_MCU_ACCEPTED);
  EXPECT_EQ(aemc_mcu_next_change_us(&core), 10000);
  EXPECT_EQ(aemc_mcu_tick(&core, 9999)[0], 0);  // safe until it takes effect
  EXPECT_EQ(aemc_mcu_tick(&core, 10000)[0], 3);
  EXPECT_EQ(aemc_mcu_tick(&core, 11000)[0], 1);
  EXPECT_EQ(aemc_mcu_tick(&core, 12999)[0], 2);
  const double tol = kExact ? 1e-15 : 1e-6;
  EXPECT_NEAR(double(aemc_mcu_tick(&core, 13000)[0]), 2 - 2.0 / 3, tol);
  EXPECT_EQ(aemc_mcu_get_applied(&core)->end_step, 1u);
  EXPECT_NEAR(double(aemc_mcu_tick(&core, 14000)[0]), 2 - 4.0 / 3, tol);
  EXPECT_EQ(aemc_mcu_tick(&core, 15000)[0], 0);  // m = 3: the safe command, still echoed
  aemc_mcu_sample(&core, 20000, &h);
  EXPECT_EQ(h.seq, 2u);
  EXPECT_EQ(h.has_applied, 1);
  EXPECT_EQ(h.applied_seq, 7u);
  EXPECT_EQ(h.applied_t_us, 10000);
  EXPECT_EQ(aemc_mcu_next_change_us(&core), 30000);
  aemc_mcu_sample(&core, 30000, &h);  // the validity ran out: fallback, no echo
  EXPECT_EQ(h.has_applied, 0);
  EXPECT_EQ(aemc_mcu_get_applied(&core)->fallback, 1);
  EXPECT_EQ(aemc_mcu_get_applied(&core)->since_us, 30000);
  EXPECT_EQ(aemc_mcu_get_counters(&core)->fallbacks, 1u);
  EXPECT_EQ(aemc_mcu_get_counters(&core)->horizon_ends, 1u);
  EXPECT_EQ(aemc_mcu_get_counters(&core)->horizon_steps_used, 2u);
  EXPECT_EQ(aemc_mcu_next_change_us(&core), AEMC_MCU_NEVER);
  // The same seq again is stale; a time before the latest acts at the latest.
  EXPECT_EQ(aemc_mcu_submit(&core, &m, 100), AEMC_MCU_STALE);
  EXPECT_EQ(aemc_mcu_now_us(&core), 30000);
}

// docs/protocol.md, "Command seqs in a cluster": seq = (epoch + 4096) * 2^40 + n. The core's
// rule is unchanged (above every seq accepted); decoded from payloads, so seqs beyond 2^53
// (epoch 8000000: n = 1 and n = 2 differ by 1) must be read exactly as integers.
TEST(McuScripted, ClusterSeqsFenceAnOlderClaim) {
  aemc_mcu_config config;
  aemc_mcu_config_defaults(&config, 1);
  aemc_mcu_core core;
  ASSERT_EQ(aemc_mcu_init(&core, &config), AEMC_MCU_ACCEPTED);
  const auto seq = [](std::uint64_t epoch, std::uint64_t n) { return ((epoch + 4096) << 40) + n; };
  const auto offer = [&](std::uint64_t q, std::int64_t at) {
    const std::string payload = "{\"v\":1,\"seq\":" + std::to_string(q) +
                                ",\"in_reply_to\":1,\"t_us\":0,\"apply_at_us\":0,\"u\":[1.0],"
                                "\"valid_us\":100000}";
    aemc_mcu_cmd c;
    EXPECT_EQ(aemc_mcu_decode_cmd(payload.data(), payload.size(), &config, &c, nullptr),
              AEMC_MCU_DECODED)
        << payload;
    EXPECT_EQ(c.seq, q);
    return aemc_mcu_submit(&core, &c, at);
  };
  EXPECT_EQ(offer(seq(7, 1), 1000), AEMC_MCU_ACCEPTED);
  EXPECT_EQ(offer(seq(7, 2), 1100), AEMC_MCU_ACCEPTED);
  EXPECT_EQ(offer(seq(9, 1), 1200), AEMC_MCU_ACCEPTED);  // the next owner's claim
  EXPECT_EQ(offer(seq(7, 3), 1300), AEMC_MCU_STALE);     // the old owner, too late
  EXPECT_EQ(offer(seq(8000000, 1), 1400), AEMC_MCU_ACCEPTED);
  EXPECT_EQ(offer(seq(8000000, 2), 1500), AEMC_MCU_ACCEPTED);
  EXPECT_GT(seq(8000000, 2), std::uint64_t{1} << 53);
}

}  // namespace
}  // namespace aemc
