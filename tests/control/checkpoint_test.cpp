// ControllerUnit::Snapshot() and Restore(): a restored unit continues exactly as the
// uninterrupted one, and a refused checkpoint changes nothing.
#include "aemc/control/checkpoint.h"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <string>

#include "aemc/control/controller_unit.h"
#include "test_util.h"

namespace aemc::control {
namespace {

using testing::Meas;

ControllerConfig Config(EsoKind kind) {
  ControllerConfig c;
  c.model = MakeMassModel(50.0);
  c.eso.kind = kind;
  c.eso.eigenvalues_rad_s = kind == EsoKind::kStatic
                                ? ContinuousEigenvalues{-4.0, -5.0, -6.0}
                                : ContinuousEigenvalues{-3.0, -4.0, -5.0, -6.0};
  c.law.eigenvalues_rad_s = {-1.0, -1.5};
  c.reference = ReferenceLimits{0.5, 0.5};
  c.interval.max_interval_s = 2.0;
  return c;
}

// A closed loop with a 120 ms loop delay: each command is scheduled 120 ms after the sample
// it answers, with a 4-step horizon and a 1 s validity, so several planned commands are out
// at any time; the plant (exact mass, constant disturbance) applies each at its time and
// echoes the one in force. Deterministic: two runs fed the same way are bit-identical.
struct Loop {
  explicit Loop(const ControllerConfig& c) : unit(c) {}
  ControllerUnit unit;
  double p = 0.0, v = 0.0, d = 3.0;
  std::int64_t t = 1'000'000;
  std::uint64_t seq = 0;
  int horizon = 4;  // the plant here holds u: only with H = 0 is that the buffer over a gap
  std::vector<std::pair<std::int64_t, std::pair<std::uint64_t, double>>> applied;  // (t, (seq, u))

  static constexpr std::int64_t kPeriod = 40'000, kDelay = 120'000;

  // The command in force at time s (the newest applied at or before it), or none.
  const std::pair<std::int64_t, std::pair<std::uint64_t, double>>* InForce(std::int64_t s) const {
    const std::pair<std::int64_t, std::pair<std::uint64_t, double>>* in = nullptr;
    for (const auto& a : applied) {
      if (a.first <= s) in = &a;
    }
    return in;
  }
  // The plant over [t, t + kPeriod) under the commands in force (pieces at their apply times).
  void Advance() {
    std::int64_t a = t;
    const std::int64_t b = t + kPeriod;
    while (a < b) {
      std::int64_t next = b;
      for (const auto& c : applied) {
        if (c.first > a && c.first < next) next = c.first;
      }
      const auto* in = InForce(a);
      const double u = in ? in->second.second : 0.0;
      const double h = static_cast<double>(next - a) * 1e-6;
      const double acc = (u + d) / 50.0;
      p += v * h + 0.5 * acc * h * h;
      v += acc * h;
      a = next;
    }
    t = b;
  }
  // One period: measure (with the echo), command, advance. Returns the command.
  CommandOut Step() {
    MeasurementIn m = Meas(t, p);
    ControllerUnit::EchoIn echo;
    const auto* in = InForce(t);
    echo.in_force = in != nullptr;
    if (in) {
      echo.seq = in->second.first;
      echo.t_us = in->first;
    }
    EXPECT_EQ(unit.Feed(m, &echo).status, Status::kOk);
    CommandRequest req;
    req.t_apply_us = t + kDelay;
    req.hold_s = 0.04;
    req.seq = ++seq;
    req.valid_us = 1'000'000;
    req.horizon_steps = horizon;
    req.horizon_dt_us = horizon > 0 ? kPeriod : 0;
    const CommandOut out = unit.CommandAt(req);
    EXPECT_EQ(out.status, Status::kOk);
    applied.push_back({req.t_apply_us, {req.seq, out.u(0)}});
    Advance();
    return out;
  }
};

class RoundTrip : public ::testing::TestWithParam<EsoKind> {};

// The uninterrupted unit and a fresh one restored from its snapshot give bit-identical
// commands, horizons and estimates for the next 50 periods: the snapshot holds every state
// the next steps read (the newest history entries, the pending innovation, the reference
// plan, the planned and confirmed commands), and the gains are deterministic functions of the
// interval, so exact equality is the expectation, not a tolerance.
TEST_P(RoundTrip, RestoredUnitGivesTheSameNextCommands) {
  const ControllerConfig cfg = Config(GetParam());
  Loop a(cfg);
  for (int k = 0; k < 60; ++k) {
    a.Step();
    if (k == 5) a.unit.SetTarget(a.t, 2.0, TargetMode::kPosition);
  }
  const UnitCheckpoint cp = a.unit.Snapshot();
  ASSERT_EQ(cp.history.size(), kCheckpointHistory);
  ASSERT_GE(cp.commands.size(), 3u);  // the delay keeps planned commands out
  Loop b = a;                         // the plant and its applied commands
  b.unit = ControllerUnit(cfg);       // a new unit: nothing but the checkpoint
  const RestoreResult r = b.unit.Restore(cp, a.t);
  ASSERT_TRUE(r.ok()) << r.field << ": " << r.detail;
  EXPECT_EQ(b.unit.last_stamp_us(), a.unit.last_stamp_us());
  for (int k = 0; k < 50; ++k) {
    const CommandOut ua = a.Step();
    const CommandOut ub = b.Step();
    ASSERT_EQ(ua.u(0), ub.u(0)) << "period " << k;
    ASSERT_EQ(ua.horizon, ub.horizon) << "period " << k;
    ASSERT_EQ(a.unit.estimate(), b.unit.estimate()) << "period " << k;
  }
  EXPECT_EQ(a.p, b.p);
  EXPECT_GT(a.p, 1.0);  // well on its way to the target: the comparison is not at rest
}

INSTANTIATE_TEST_SUITE_P(Kinds, RoundTrip, ::testing::Values(EsoKind::kStatic, EsoKind::kDynamic));

// A restore across a gap (the old owner died, the plant ran on): the unit continues from the
// checkpoint through the commands it knows the plant applies (the history tail models the
// buffer; here the last command held within its 1 s validity), so its first estimate after
// the gap is as good as the uninterrupted unit's, far better than a cold one.
TEST(RoundTrip, AcrossAGapTheEstimateStaysOnThePlant) {
  const ControllerConfig cfg = Config(EsoKind::kStatic);
  Loop a(cfg);
  a.horizon = 0;
  for (int k = 0; k < 60; ++k) {
    a.Step();
    if (k == 5) a.unit.SetTarget(a.t, 2.0, TargetMode::kPosition);
  }
  const UnitCheckpoint cp = a.unit.Snapshot();
  for (int k = 0; k < 10; ++k) a.Advance();  // 400 ms: no measurement reaches anyone
  ControllerUnit warm(cfg), cold(cfg);
  ASSERT_TRUE(warm.Restore(cp, a.t).ok());
  ASSERT_EQ(warm.Feed(Meas(a.t, a.p)).status, Status::kOk);
  ASSERT_EQ(cold.Feed(Meas(a.t, a.p)).status, Status::kOk);
  // Velocity and disturbance: the warm unit knows them (to the observer's accuracy after one
  // deadbeat-like long step), the cold one starts them at 0.
  const double warm_err = std::abs(warm.filtered_estimate()(1) - a.v);
  const double cold_err = std::abs(cold.filtered_estimate()(1) - a.v);
  EXPECT_LT(warm_err, 0.02);
  EXPECT_GT(cold_err, 5 * warm_err);
  EXPECT_NEAR(warm.estimate()(2), a.d, 0.2);
}

// Bad checkpoints: each is refused with its reason and the field, and the unit that refused
// it stays bit-identical to a twin that never saw it.
TEST(Refused, EveryBadFieldIsNamedAndTheUnitIsUntouched) {
  const ControllerConfig cfg = Config(EsoKind::kStatic);
  Loop base(cfg);
  for (int k = 0; k < 30; ++k) base.Step();
  const UnitCheckpoint good = base.unit.Snapshot();
  const std::int64_t now = base.t;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  struct Case {
    const char* name;
    std::function<void(UnitCheckpoint*)> spoil;
    std::int64_t now;
    RestoreError error;
    std::string field;
  };
  const std::vector<Case> cases = {
      {"no_history", [](UnitCheckpoint* c) { c->history.clear(); }, now, RestoreError::kWrongSize,
       "history"},
      {"three_entries", [](UnitCheckpoint* c) { c->history.push_back(c->history.back()); }, now,
       RestoreError::kWrongSize, "history"},
      {"x_size", [](UnitCheckpoint* c) { c->history[1].state.x.resize(2); }, now,
       RestoreError::kWrongSize, "history[1].x"},
      {"x_nan", [&](UnitCheckpoint* c) { c->history[0].state.x(1) = nan; }, now,
       RestoreError::kNonFinite, "history[0].x"},
      {"e_inf",
       [](UnitCheckpoint* c) { c->history[1].state.e = std::numeric_limits<double>::infinity(); },
       now, RestoreError::kNonFinite, "history[1].e"},
      {"channel", [](UnitCheckpoint* c) { c->history[1].channel = 1; }, now,
       RestoreError::kOutOfRange, "history[1].ch"},
      {"order", [](UnitCheckpoint* c) { c->history[1].t_us = c->history[0].t_us; }, now,
       RestoreError::kOrder, "history[1].t_us"},
      {"T_s_negative", [](UnitCheckpoint* c) { c->last_T_s = -0.04; }, now,
       RestoreError::kOutOfRange, "T_s"},
      {"ref_v_max", [](UnitCheckpoint* c) { c->reference.limits.v_max = 0.0; }, now,
       RestoreError::kOutOfRange, "ref.v_max"},
      {"ref_dt", [](UnitCheckpoint* c) { c->reference.seg_dt[2] = -1.0; }, now,
       RestoreError::kOutOfRange, "ref.dt[2]"},
      {"ref_nan", [&](UnitCheckpoint* c) { c->reference.start.v = nan; }, now,
       RestoreError::kNonFinite, "ref.v"},
      {"cmd_u_size", [](UnitCheckpoint* c) { c->commands[0].u.resize(2); }, now,
       RestoreError::kWrongSize, "cmds[0].u"},
      {"cmd_u_nan", [&](UnitCheckpoint* c) { c->commands.back().u(0) = nan; }, now,
       RestoreError::kNonFinite, "cmds[" + std::to_string(good.commands.size() - 1) + "].u"},
      {"cmd_horizon_dt", [](UnitCheckpoint* c) { c->commands[0].horizon_dt_us = 0; }, now,
       RestoreError::kWrongSize, "cmds[0].h"},
      {"too_many_cmds",
       [&](UnitCheckpoint* c) { c->commands.resize(cfg.command_capacity + 1, c->commands[0]); },
       now, RestoreError::kWrongSize, "cmds"},
      {"stale", [](UnitCheckpoint*) {}, now + 2'100'000, RestoreError::kStale, "history[1].t_us"},
      {"future", [](UnitCheckpoint*) {}, good.history.back().t_us - 1, RestoreError::kFuture,
       "history[1].t_us"},
  };
  for (const Case& c : cases) {
    Loop a = base, twin = base;
    UnitCheckpoint bad = good;
    c.spoil(&bad);
    const RestoreResult r = a.unit.Restore(bad, c.now);
    EXPECT_EQ(r.error, c.error) << c.name << ": " << r.field << ": " << r.detail;
    EXPECT_EQ(r.field, c.field) << c.name;
    EXPECT_FALSE(r.detail.empty()) << c.name;
    for (int k = 0; k < 5; ++k) {
      ASSERT_EQ(a.Step().u(0), twin.Step().u(0)) << c.name << " period " << k;
    }
  }
}

TEST(Refused, NamesAreStable) {
  EXPECT_STREQ(to_string(RestoreError::kWrongSize), "wrong_size");
  EXPECT_STREQ(to_string(RestoreError::kStale), "stale");
  EXPECT_STREQ(to_string(RestoreError::kFuture), "future");
}

}  // namespace
}  // namespace aemc::control
