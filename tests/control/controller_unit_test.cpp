// ControllerUnit: observer convergence on a noise-free plant, replay of out-of-order packets,
// prediction through the command history, and every bad-input class.
#include "aemc/control/controller_unit.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "test_util.h"

namespace aemc::control {

using testing::Meas;
namespace {

ControllerConfig MassConfig(EsoKind kind, Discretization disc, EigenMapping map) {
  ControllerConfig c;
  c.model = MakeMassModel(50.0);
  c.eso.kind = kind;
  c.eso.discretization = disc;
  c.eso.mapping.kind = map;
  c.eso.eigenvalues_rad_s = kind == EsoKind::kStatic
                                ? ContinuousEigenvalues{-4.0, -5.0, -6.0}
                                : ContinuousEigenvalues{-3.0, -4.0, -5.0, -6.0};
  c.law.discretization = disc;
  c.law.mapping.kind = map;
  c.law.eigenvalues_rad_s = {-1.0, -1.5};
  c.reference = ReferenceLimits{0.5, 0.5};
  c.interval.max_interval_s = 2.0;
  return c;
}

// Exact noise-free mass plant with a constant force disturbance (ZOH is exact for it).
struct TruePlant {
  double m = 50.0, p = 0.0, v = 0.0, d = 0.0;
  void Advance(double T, double u) {
    const double a = (u + d) / m;
    p += v * T + 0.5 * a * T * T;
    v += a * T;
  }
};

struct ConvCase {
  const char* name;
  EsoKind kind;
  Discretization disc;
  EigenMapping map;
  bool jitter;
};

class Convergence : public ::testing::TestWithParam<ConvCase> {};

// Closed loop, no delay, constant disturbance 5 N, target 1 m: after 40 s the estimate equals
// the true state and the disturbance estimate equals the disturbance (noise-free, so the bound
// is numerical), and the plant sits on the target (disturbance rejected: M = 1).
TEST_P(Convergence, EstimateAndDisturbanceConvergeNoiseFree) {
  const ConvCase c = GetParam();
  ControllerUnit unit(MassConfig(c.kind, c.disc, c.map));
  TruePlant plant;
  plant.d = 5.0;
  std::mt19937_64 rng(7);
  std::uniform_int_distribution<std::int64_t> jit(-15'000, 15'000);
  std::int64_t t = 1'000'000;
  std::uint64_t seq = 0;
  double u = 0.0;
  for (int k = 0; k < 1000; ++k) {
    ASSERT_EQ(unit.Feed(Meas(t, plant.p)).status, Status::kOk);
    if (k == 1) unit.SetTarget(t, 1.0, TargetMode::kPosition);
    const std::int64_t T_us = 40'000 + (c.jitter ? jit(rng) : 0);
    const CommandOut out = unit.CommandAt(t, static_cast<double>(T_us) * 1e-6, ++seq);
    ASSERT_EQ(out.status, Status::kOk);
    u = out.u(0);
    plant.Advance(static_cast<double>(T_us) * 1e-6, u);
    t += T_us;
  }
  const VecX x = unit.estimate();
  EXPECT_NEAR(x(0), plant.p, 1e-6) << c.name;
  EXPECT_NEAR(x(1), plant.v, 1e-6) << c.name;
  EXPECT_NEAR(x(2), plant.d, 1e-4) << c.name;
  EXPECT_NEAR(plant.p, 1.0, 1e-5) << c.name;
  EXPECT_NEAR(u, -5.0, 1e-3) << c.name;  // the command cancels the disturbance
  EXPECT_EQ(unit.counters().accepted, 1000u);
}

INSTANTIATE_TEST_SUITE_P(
    Kinds, Convergence,
    ::testing::Values(
        ConvCase{"static_zoh_fixed", EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact,
                 false},
        ConvCase{"static_zoh_jitter", EsoKind::kStatic, Discretization::kZoh,
                 EigenMapping::kExact, true},
        ConvCase{"static_euler_jitter", EsoKind::kStatic, Discretization::kEuler,
                 EigenMapping::kEulerComplementary, true},
        ConvCase{"dynamic_zoh_fixed", EsoKind::kDynamic, Discretization::kZoh,
                 EigenMapping::kExact, false},
        ConvCase{"dynamic_zoh_jitter", EsoKind::kDynamic, Discretization::kZoh,
                 EigenMapping::kExact, true},
        ConvCase{"dynamic_euler_jitter", EsoKind::kDynamic, Discretization::kEuler,
                 EigenMapping::kEulerComplementary, true}),
    [](const ::testing::TestParamInfo<ConvCase>& i) { return std::string(i.param.name); });

// Open-loop plant under a known command schedule; measurements every ~40 ms.
struct Recorded {
  std::vector<MeasurementIn> meas;
  std::vector<std::pair<std::int64_t, double>> cmds;
};

Recorded OpenLoopRun(int n) {
  Recorded r;
  TruePlant plant;
  plant.d = -2.0;
  std::mt19937_64 rng(3);
  std::uniform_int_distribution<std::int64_t> jit(-10'000, 10'000);
  std::int64_t t = 0;
  for (int k = 0; k < n; ++k) {
    r.meas.push_back(Meas(t, plant.p));
    const double u = 10.0 * std::sin(0.3 * k);
    r.cmds.emplace_back(t, u);
    const std::int64_t T = 40'000 + jit(rng);
    plant.Advance(static_cast<double>(T) * 1e-6, u);
    t += T;
  }
  return r;
}

// The same measurements delivered in order and shuffled within the buffer give the same
// estimate (replay recomputes the identical sequence of steps).
TEST(Replay, ShuffledWithinBufferEqualsInOrder) {
  const Recorded rec = OpenLoopRun(300);
  for (EsoKind kind : {EsoKind::kStatic, EsoKind::kDynamic}) {
    ControllerConfig cfg = MassConfig(kind, Discretization::kZoh, EigenMapping::kExact);
    cfg.history_capacity = 32;
    ControllerUnit in_order(cfg), shuffled(cfg);
    for (std::size_t i = 0; i < rec.cmds.size(); ++i) {
      for (ControllerUnit* u : {&in_order, &shuffled}) {
        u->RecordCommand(i, rec.cmds[i].first, VecU::Constant(1, rec.cmds[i].second));
      }
    }
    for (const auto& m : rec.meas) ASSERT_EQ(in_order.Feed(m).status, Status::kOk);
    // Shuffle blocks of 20 (< capacity 32), keeping the very first measurement first.
    std::vector<MeasurementIn> order(rec.meas.begin() + 1, rec.meas.end());
    std::mt19937_64 rng(11);
    for (std::size_t b = 0; b < order.size(); b += 20) {
      std::shuffle(order.begin() + static_cast<std::ptrdiff_t>(b),
                   order.begin() + static_cast<std::ptrdiff_t>(std::min(b + 20, order.size())),
                   rng);
    }
    ASSERT_EQ(shuffled.Feed(rec.meas[0]).status, Status::kOk);
    for (const auto& m : order) ASSERT_EQ(shuffled.Feed(m).status, Status::kOk);
    EXPECT_GT(shuffled.counters().late_replayed, 100u);
    EXPECT_EQ(in_order.counters().late_replayed, 0u);
    const VecX a = in_order.estimate(), b = shuffled.estimate();
    for (int i = 0; i < 3; ++i) EXPECT_NEAR(a(i), b(i), 1e-12 * (1.0 + std::abs(a(i))));
  }
}

TEST(Replay, OlderThanTheBufferIsReportedNotFolded) {
  const Recorded rec = OpenLoopRun(50);
  ControllerConfig cfg = MassConfig(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact);
  cfg.history_capacity = 8;
  ControllerUnit unit(cfg);
  for (std::size_t i = 1; i < rec.meas.size(); ++i) unit.Feed(rec.meas[i]);
  const VecX before = unit.estimate();
  const FeedResult r = unit.Feed(rec.meas[20]);  // far older than 8 entries back... dup?
  EXPECT_EQ(r.status, Status::kTooOld);
  EXPECT_EQ(unit.counters().too_old, 1u);
  EXPECT_EQ(unit.estimate(), before);
}

// Prediction through commands is exact model propagation: the plant driven by the same
// commands from the same state lands on the prediction.
TEST(Prediction, PredictsThroughTheCommandHistory) {
  ControllerConfig cfg = MassConfig(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact);
  ControllerUnit unit(cfg);
  unit.Feed(Meas(0, 0.0));
  unit.RecordCommand(1, 100'000, VecU::Constant(1, 50.0));
  unit.RecordCommand(2, 300'000, VecU::Constant(1, -25.0));
  // Estimate at 0 is (0, 0, 0). Plant: a = 1 m/s^2 from 0.1 to 0.3 s, then -0.5 to 0.83 s.
  TruePlant p;
  p.Advance(0.1, 0.0);
  p.Advance(0.2, 50.0);
  p.Advance(0.53, -25.0);
  const VecX x = unit.PredictTo(830'000);
  EXPECT_NEAR(x(0), p.p, 1e-12);
  EXPECT_NEAR(x(1), p.v, 1e-12);
}

// A closed-loop history with jittered stamps and commands, for the estimate-choice tests.
void Drive(ControllerUnit* unit, int steps, double last_y) {
  TruePlant plant;
  plant.d = 3.0;
  std::int64_t t = 1'000'000;
  std::uint64_t seq = 0;
  for (int k = 0; k < steps; ++k) {
    const std::int64_t T_us = 40'000 + ((k * 7919) % 21 - 10) * 1'000;
    const double y = k + 1 == steps ? last_y : plant.p + 0.01 * std::sin(3.0 * k);
    ASSERT_EQ(unit->Feed(Meas(t, y)).status, Status::kOk);
    if (k == 1) unit->SetTarget(t, 2.0, TargetMode::kPosition);
    if (k + 1 == steps) return;
    const CommandOut out = unit->CommandAt(t + 20'000, 0.04, ++seq);
    ASSERT_EQ(out.status, Status::kOk);
    plant.Advance(static_cast<double>(T_us) * 1e-6, out.u(0));
    t += T_us;
  }
}

// The filtered estimate predicted over the newest interval T_i through the commands is the
// next a priori estimate when the next sample comes T_i later (whatever it measures).
TEST(FilteredEstimate, PredictedOverTiIsTheNextAPrioriEstimate) {
  for (EsoKind kind : {EsoKind::kStatic, EsoKind::kDynamic}) {
    ControllerConfig cfg = MassConfig(kind, Discretization::kZoh, EigenMapping::kExact);
    ControllerUnit unit(cfg);
    Drive(&unit, 60, 0.5);
    const CommandOut c = unit.CommandAt(unit.last_stamp_us() + 20'000, 0.04, 999);
    ASSERT_EQ(c.status, Status::kOk);
    const VecX xf = unit.filtered_estimate();
    EXPECT_NE(xf, unit.estimate());
    const std::int64_t T_us = std::llround(unit.last_interval_s() * 1e6);
    const std::int64_t t_next = unit.last_stamp_us() + T_us;
    const VecX predicted = unit.PredictTo(t_next);
    ASSERT_EQ(unit.Feed(Meas(t_next, -3.0)).status, Status::kOk);
    const VecX next = unit.estimate();
    EXPECT_LT((predicted - next).cwiseAbs().maxCoeff(), 1e-12 * next.cwiseAbs().maxCoeff())
        << static_cast<int>(kind) << "\n" << predicted.transpose() << "\n" << next.transpose();
    EXPECT_EQ(unit.counters().filter_fallbacks, 0u);
  }
}

// Issue 10 item 5's harness: identical histories but for the newest sample (0 m or 5 m). The
// paper's predictor form gives the same command (the sample counts one step later), the
// filtered estimate does not.
TEST(FilteredEstimate, TheNewestSampleMovesTheCommand) {
  for (EsoKind kind : {EsoKind::kStatic, EsoKind::kDynamic}) {
    for (Discretization disc : {Discretization::kZoh, Discretization::kEuler}) {
      for (CommandEstimate est : {CommandEstimate::kFiltered, CommandEstimate::kPredictor}) {
        ControllerConfig cfg = MassConfig(kind, disc, EigenMapping::kExact);
        cfg.estimate_for_command = est;
        ControllerUnit a(cfg), b(cfg);
        Drive(&a, 40, 0.0);
        Drive(&b, 40, 5.0);
        const std::int64_t t = a.last_stamp_us() + 20'000;
        const CommandOut ca = a.CommandAt(t, 0.04, 1000), cb = b.CommandAt(t, 0.04, 1000);
        ASSERT_EQ(ca.status, Status::kOk);
        ASSERT_EQ(cb.status, Status::kOk);
        EXPECT_EQ(a.estimate(), b.estimate());  // the a priori estimates agree
        if (est == CommandEstimate::kPredictor) {
          EXPECT_EQ(ca.u, cb.u);
        } else {
          // 5 m more measured: the estimate moves towards it and the command pushes back.
          // The dynamic ESO injects e into rate and disturbance only (eqs. 22-25), so its x+
          // carries the sample in the rate (and moves the position at t_i back by T_i times
          // that: the position at t_i + T_i is the predictor's).
          const int i = kind == EsoKind::kStatic ? 0 : 1;
          EXPECT_GT(b.filtered_estimate()(i), a.filtered_estimate()(i) + 0.5);
          EXPECT_LT(cb.u(0), ca.u(0) - 1.0) << ca.u(0) << " " << cb.u(0);
        }
      }
    }
  }
}

// Phi singular for the filtered estimate (Euler I + A T with an eigenvalue -1/T at T = 0.1 s):
// the a priori estimate is used and counted.
TEST(FilteredEstimate, SingularPhiFallsBackToTheAPrioriEstimate) {
  Eigen::MatrixXd A(2, 2), B(2, 1), C(1, 2), G = Eigen::MatrixXd::Identity(2, 2);
  A << -10.0, 1.0, 0.0, 0.0;
  B << 1.0, 0.0;
  C << 1.0, 0.0;
  ControllerConfig cfg;
  cfg.model = EmbeddedModel::FromMatrices(A, B, C, G, C, 1);
  cfg.eso.discretization = Discretization::kEuler;
  cfg.eso.eigenvalues_rad_s = {-2.0, -3.0};
  cfg.law.eigenvalues_rad_s = {-1.0};
  ControllerUnit unit(cfg);
  unit.Feed(Meas(0, 0.0));
  unit.Feed(Meas(100'000, 1.0));
  ASSERT_EQ(unit.Feed(Meas(200'000, 2.0)).status, Status::kOk);
  EXPECT_EQ(unit.filtered_estimate(), unit.estimate());
  ASSERT_EQ(unit.CommandAt(200'000, 0.1, 1).status, Status::kOk);
  EXPECT_EQ(unit.counters().filter_fallbacks, 1u);
}

// Bad inputs: status with the reason, the right counter, state untouched; the next good
// measurement is handled exactly as if the bad one never came (twin comparison).
TEST(BadInput, RejectedWithReasonAndNoStateChange) {
  const ControllerConfig cfg =
      MassConfig(EsoKind::kDynamic, Discretization::kZoh, EigenMapping::kExact);
  ControllerUnit unit(cfg), twin(cfg);
  const Recorded rec = OpenLoopRun(20);
  for (int i = 0; i < 10; ++i) {
    unit.Feed(rec.meas[static_cast<std::size_t>(i)]);
    twin.Feed(rec.meas[static_cast<std::size_t>(i)]);
  }
  const std::int64_t last = rec.meas[9].t_us;
  struct Bad {
    MeasurementIn m;
    Status expect;
  };
  std::vector<Bad> bad;
  bad.push_back({Meas(last + 40'000, std::nan("")), Status::kNonFinite});
  bad.push_back({Meas(last + 40'000, INFINITY), Status::kNonFinite});
  MeasurementIn two = Meas(last + 40'000, 1.0);
  two.y = VecY::Constant(2, 1.0);
  bad.push_back({two, Status::kWrongSize});
  MeasurementIn ch = Meas(last + 40'000, 1.0);
  ch.channel = 3;
  bad.push_back({ch, Status::kUnknownChannel});
  bad.push_back({Meas(last, 1.0), Status::kDuplicate});
  bad.push_back({Meas(last + 1, 1.0), Status::kStampNotIncreasing});
  bad.push_back({Meas(last + 3'000'000, 1.0), Status::kIntervalTooLong});
  bad.push_back({Meas(rec.meas[0].t_us - 40'000, 1.0), Status::kTooOld});
  const VecX x0 = unit.estimate();
  for (const Bad& b : bad) {
    const std::uint64_t accepted = unit.counters().accepted;
    EXPECT_EQ(unit.Feed(b.m).status, b.expect) << to_string(b.expect);
    EXPECT_EQ(unit.estimate(), x0);
    EXPECT_EQ(unit.counters().accepted, accepted);
  }
  const Counters& c = unit.counters();
  EXPECT_EQ(c.rejected_non_finite, 2u);
  EXPECT_EQ(c.rejected_wrong_size, 1u);
  EXPECT_EQ(c.rejected_unknown_channel, 1u);
  EXPECT_EQ(c.duplicates, 1u);
  EXPECT_EQ(c.rejected_stamp, 1u);
  EXPECT_EQ(c.rejected_interval_long, 1u);
  EXPECT_EQ(c.too_old, 1u);
  EXPECT_EQ(c.resyncs, 0u);
  for (int i = 10; i < 20; ++i) {
    unit.Feed(rec.meas[static_cast<std::size_t>(i)]);
    twin.Feed(rec.meas[static_cast<std::size_t>(i)]);
  }
  EXPECT_EQ(unit.estimate(), twin.estimate());
  EXPECT_EQ(unit.CommandAt(rec.meas[19].t_us, 0.04, 1).u, twin.CommandAt(rec.meas[19].t_us, 0.04, 1).u);
}

TEST(BadInput, PlantClockJumpResyncsAfterConsecutiveRejects) {
  ControllerConfig cfg = MassConfig(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact);
  cfg.resync_after_rejects = 3;
  ControllerUnit unit(cfg);
  for (int k = 0; k < 10; ++k) unit.Feed(Meas(10'000'000 + k * 40'000, 0.5));
  // Older than the replay buffer: stale, never a restart, however many (issue 10 item 2).
  for (int k = 0; k < 64; ++k) {
    EXPECT_EQ(unit.Feed(Meas(k * 40'000, 0.7)).status, Status::kTooOld);
  }
  EXPECT_EQ(unit.counters().resyncs, 0u);
  EXPECT_EQ(unit.counters().too_old, 64u);
  // The plant clock jumped ahead by more than the longest accepted interval (5 s): after
  // three consecutive rejections the unit re-initialises from the third.
  const std::int64_t j = 10'360'000 + 60'000'000;
  EXPECT_EQ(unit.Feed(Meas(j, 0.7)).status, Status::kIntervalTooLong);
  EXPECT_EQ(unit.Feed(Meas(j + 40'000, 0.7)).status, Status::kIntervalTooLong);
  EXPECT_EQ(unit.Feed(Meas(j + 80'000, 0.7)).status, Status::kOk);  // third: resync
  EXPECT_EQ(unit.counters().resyncs, 1u);
  EXPECT_EQ(unit.last_stamp_us(), j + 80'000);
  EXPECT_EQ(unit.estimate()(0), 0.7);
  EXPECT_EQ(unit.Feed(Meas(j + 120'000, 0.7)).status, Status::kOk);
}

TEST(BadInput, RestartForgetsHistoryAndInitialisesFromTheNextMeasurement) {
  ControllerUnit unit(MassConfig(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact));
  for (int k = 0; k < 10; ++k) unit.Feed(Meas(10'000'000 + k * 40'000, 0.5));
  unit.CommandAt(10'400'000, 0.04, 1);
  unit.Restart();
  EXPECT_FALSE(unit.initialized());
  EXPECT_EQ(unit.commands().size(), 0u);
  EXPECT_EQ(unit.counters().resyncs, 1u);
  EXPECT_EQ(unit.Feed(Meas(40'000, 0.7)).status, Status::kOk);
  EXPECT_EQ(unit.estimate()(0), 0.7);
}

TEST(Setup, InvalidConfigThrowsNamingTheField) {
  auto msg = [](ControllerConfig c) {
    try {
      ControllerUnit u(c);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  ControllerConfig c = MassConfig(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact);
  ControllerConfig b = c;
  b.interval.max_interval_s = -1.0;
  EXPECT_NE(msg(b).find("interval.max_interval_s = -1"), std::string::npos);
  b = c;
  b.channel_rows = {2};
  EXPECT_NE(msg(b).find("channel_rows[0] = 2"), std::string::npos);
  b = c;
  b.history_capacity = 1;
  EXPECT_NE(msg(b).find("history_capacity = 1"), std::string::npos);
  b = c;
  b.eso.eigenvalues_rad_s = {-1.0, 2.0, -3.0};
  EXPECT_NE(msg(b).find("eso.eigenvalues_rad_s"), std::string::npos);
  b = c;
  b.reference.a_max = 0.0;
  EXPECT_NE(msg(b).find("a_max = 0"), std::string::npos);
  b = c;
  b.end_ramp_us = -1;
  EXPECT_NE(msg(b).find("end_ramp_us = -1: allowed 0..3600000000"), std::string::npos);
  b = c;
  b.end_of_horizon = static_cast<EndOfHorizon>(7);
  EXPECT_NE(msg(b).find("end_of_horizon = 7: must be hold, ramp or safe"), std::string::npos);
  EXPECT_EQ(msg(c), "");
}

TEST(Counters, ForEachNamesEveryCounter) {
  Counters c;
  int n = 0;
  c.ForEach([&](const char* name, std::uint64_t) {
    EXPECT_NE(std::string(name), "");
    ++n;
  });
  EXPECT_EQ(n, 20);
}

}  // namespace
}  // namespace aemc::control

namespace aemc::control {
namespace {

CommandEntry Cmd(std::uint64_t seq, std::int64_t t, double u, std::int64_t valid = 0) {
  CommandEntry e;
  e.seq = seq;
  e.ref_us = t;
  e.effect_us = t;
  e.u = VecU::Constant(1, u);
  e.valid_us = valid;
  e.horizon.resize(1, 0);
  return e;
}

// The plant-side semantics the observer must mirror (issue 3's command buffer): u from the
// apply time, horizon entry i from apply + (i+1) dt, hold, safe command after the validity.
TEST(CommandHistory, HorizonHoldAndExpiry) {
  CommandHistory h(16, 1);
  h.set_safe(VecU::Constant(1, -1.0));
  CommandEntry e = Cmd(1, 1000, 5.0, 10'000);
  e.horizon.resize(1, 2);
  e.horizon << 6.0, 7.0;
  e.horizon_dt_us = 2000;
  h.Record(e);
  EXPECT_EQ(h.At(999)(0), -1.0);  // before any command: safe
  EXPECT_EQ(h.At(1000)(0), 5.0);
  EXPECT_EQ(h.At(2999)(0), 5.0);
  EXPECT_EQ(h.At(3000)(0), 6.0);
  EXPECT_EQ(h.At(5000)(0), 7.0);
  EXPECT_EQ(h.At(10'999)(0), 7.0);  // last entry held
  EXPECT_EQ(h.At(11'000)(0), -1.0);  // expired
  EXPECT_EQ(h.NextChange(1000), 3000);
  EXPECT_EQ(h.NextChange(5000), 11'000);
  // A newer command cuts the horizon.
  h.Record(Cmd(2, 4000, 9.0));
  EXPECT_EQ(h.At(3500)(0), 6.0);
  EXPECT_EQ(h.At(4000)(0), 9.0);
  EXPECT_EQ(h.At(50'000)(0), 9.0);  // valid_us = 0: never expires
}

// The end-of-horizon rules on the command above: apply 1000, dt 2000, horizon {6, 7}: the last
// entry 7 from 5000, the horizon's end r + (H + 1) dt = 1000 + 3 * 2000 = 7000; safe -1,
// expiry 1000 + 20000 = 21000. The same numbers as plant::CommandBuffer's tests of the rules.
CommandHistory WithRule(EndOfHorizon rule, std::int64_t ramp_us) {
  CommandHistory h(16, 1);
  h.set_safe(VecU::Constant(1, -1.0));
  h.set_end_of_horizon(rule, ramp_us);
  CommandEntry e = Cmd(1, 1000, 5.0, 20'000);
  e.horizon.resize(1, 2);
  e.horizon << 6.0, 7.0;
  e.horizon_dt_us = 2000;
  h.Record(e);
  return h;
}

TEST(CommandHistory, EndOfHorizonHoldSafeAndRamp) {
  const CommandHistory hold = WithRule(EndOfHorizon::kHold, 8000);
  EXPECT_EQ(hold.At(7000)(0), 7.0);
  EXPECT_EQ(hold.At(20'999)(0), 7.0);
  EXPECT_EQ(hold.NextChange(5000), 21'000);

  const CommandHistory safe = WithRule(EndOfHorizon::kSafe, 8000);
  EXPECT_EQ(safe.At(6999)(0), 7.0);
  EXPECT_EQ(safe.NextChange(5000), 7000);
  EXPECT_EQ(safe.At(7000)(0), -1.0);
  EXPECT_EQ(safe.NextChange(7000), 21'000);  // the expiry (the value does not change there)

  // Ramp 8000 us in 2000 us steps: fraction m * 2000 / 8000 at step m: 7 - 8 * 0.25 = 5,
  // 7 - 8 * 0.5 = 3 (the mean of 7 and -1), 1, then -1 from step 4 (7000 + 3 * 2000 = 13000).
  const CommandHistory ramp = WithRule(EndOfHorizon::kRamp, 8000);
  EXPECT_EQ(ramp.At(7000)(0), 5.0);
  EXPECT_EQ(ramp.NextChange(7000), 9000);
  EXPECT_EQ(ramp.At(9000)(0), 3.0);
  EXPECT_EQ(ramp.At(11'000)(0), 1.0);
  EXPECT_EQ(ramp.At(12'999)(0), 1.0);
  EXPECT_EQ(ramp.At(13'000)(0), -1.0);
  EXPECT_EQ(ramp.NextChange(13'000), 21'000);
  // The pieces walked forward are the same.
  std::vector<std::pair<std::int64_t, double>> pieces;
  ramp.ForEachPiece(5000, 15'000, [&](std::int64_t t0, std::int64_t, const double* u) {
    pieces.emplace_back(t0, u[0]);
  });
  const std::vector<std::pair<std::int64_t, double>> want = {
      {5000, 7.0}, {7000, 5.0}, {9000, 3.0}, {11'000, 1.0}, {13'000, -1.0}};
  EXPECT_EQ(pieces, want);
}

TEST(CommandHistory, EndOfHorizonCutByTheValidityAndNotForCommandsWithoutHorizon) {
  CommandHistory h(16, 1);
  h.set_safe(VecU::Constant(1, -1.0));
  h.set_end_of_horizon(EndOfHorizon::kRamp, 8000);
  CommandEntry e = Cmd(1, 1000, 5.0, 9000);  // expiry 10000, in ramp step 2 [9000, 11000)
  e.horizon.resize(1, 2);
  e.horizon << 6.0, 7.0;
  e.horizon_dt_us = 2000;
  h.Record(e);
  EXPECT_EQ(h.At(9000)(0), 3.0);
  EXPECT_EQ(h.NextChange(9000), 10'000);
  EXPECT_EQ(h.At(10'000)(0), -1.0);
  // Without a horizon: u for the whole validity (1000 + 9000 = 10000 - 1 here).
  CommandHistory g(16, 1);
  g.set_safe(VecU::Constant(1, -1.0));
  g.set_end_of_horizon(EndOfHorizon::kSafe, 0);
  g.Record(Cmd(1, 1000, 5.0, 9000));
  EXPECT_EQ(g.At(9999)(0), 5.0);
  EXPECT_EQ(g.At(10'000)(0), -1.0);
}

TEST(CommandHistory, EchoMarksMissingCommandsLostAndRevivesLateOnes) {
  CommandHistory h(16, 1);
  h.Record(Cmd(1, 1000, 1.0));
  h.Record(Cmd(2, 2000, 2.0));
  h.Record(Cmd(3, 3000, 3.0));
  // Sample at 2500 still saw command 1: command 2 had not taken effect.
  EXPECT_EQ(h.Confirm(1, 1000, 2500), 2000);
  EXPECT_EQ(h.At(2500)(0), 1.0);
  EXPECT_EQ(h.At(3000)(0), 3.0);
  // Later the plant reports 2 applied late, at 2600: revived at its real time.
  EXPECT_EQ(h.Confirm(2, 2600, 2700), 2000);
  EXPECT_EQ(h.At(2650)(0), 2.0);
  EXPECT_EQ(h.Confirm(99, 0, 0), INT64_MIN);
}

// A late command keeps the plant's timing: horizon and expiry count from its apply time
// (reference), the echo moves only the effect time; a command sent on arrival is timed from
// the echoed arrival. Expected values follow plant::CommandBuffer's stated semantics.
TEST(CommandHistory, LateCommandKeepsReferenceOnArrivalMovesIt) {
  auto with_horizon = [](std::uint64_t seq, std::int64_t t, bool on_arrival) {
    CommandEntry e = Cmd(seq, t, 5.0, 10'000);
    e.horizon.resize(1, 2);
    e.horizon << 6.0, 7.0;
    e.horizon_dt_us = 2000;
    e.on_arrival = on_arrival;
    return e;
  };
  CommandHistory late(16, 1);
  late.set_safe(VecU::Constant(1, -1.0));
  late.Record(with_horizon(1, 1000, false));
  EXPECT_EQ(late.Confirm(1, 4000, 4000), 1000);  // took effect 3 ms late
  EXPECT_EQ(late.At(3999)(0), -1.0);  // not yet in force
  EXPECT_EQ(late.At(4000)(0), 6.0);   // starts at the entry due at 4000 = 1000 + 1.5 dt
  EXPECT_EQ(late.At(5000)(0), 7.0);   // entry 1 from 1000 + 2 dt
  EXPECT_EQ(late.At(10'999)(0), 7.0);
  EXPECT_EQ(late.At(11'000)(0), -1.0);  // expiry from the reference, not from the effect
  EXPECT_EQ(late.NextChange(4000), 5000);
  EXPECT_EQ(late.NextChange(5000), 11'000);

  CommandHistory arrival(16, 1);
  arrival.set_safe(VecU::Constant(1, -1.0));
  arrival.Record(with_horizon(1, 1000, true));
  EXPECT_EQ(arrival.Confirm(1, 4000, 4000), 1000);
  EXPECT_EQ(arrival.At(4000)(0), 5.0);  // timed from the arrival
  EXPECT_EQ(arrival.At(5999)(0), 5.0);
  EXPECT_EQ(arrival.At(6000)(0), 6.0);
  EXPECT_EQ(arrival.At(8000)(0), 7.0);
  EXPECT_EQ(arrival.At(13'999)(0), 7.0);
  EXPECT_EQ(arrival.At(14'000)(0), -1.0);

  // Echoed at or after its expiry: the plant rejected it, it is never in force.
  CommandHistory expired(16, 1);
  expired.set_safe(VecU::Constant(1, -1.0));
  expired.Record(Cmd(1, 0, 2.0));
  expired.Record(with_horizon(2, 1000, false));
  expired.Confirm(2, 11'000, 12'000);
  EXPECT_EQ(expired.At(11'000)(0), 2.0);
}

// Ties at one instant, as on the plant: a command taking effect wins over the expiry of the
// previous one, and among commands in effect the highest seq wins.
TEST(CommandHistory, TiesAtOneInstant) {
  CommandHistory h(16, 1);
  h.set_safe(VecU::Constant(1, -1.0));
  h.Record(Cmd(1, 0, 1.0, 1000));
  h.Record(Cmd(2, 1000, 2.0, 1000));
  EXPECT_EQ(h.At(999)(0), 1.0);
  EXPECT_EQ(h.At(1000)(0), 2.0);  // takes effect exactly at the previous one's expiry
  EXPECT_EQ(h.At(2000)(0), -1.0);
  // Seq 4 confirmed at 3000, seq 3 (lower) late at the same instant: 4 is in force.
  h.Record(Cmd(3, 2500, 3.0));
  h.Record(Cmd(4, 3000, 4.0));
  h.Confirm(3, 3000, 3000);
  h.Confirm(4, 3000, 3000);
  EXPECT_EQ(h.At(2999)(0), -1.0);
  EXPECT_EQ(h.At(3000)(0), 4.0);
  // A lower seq taking effect after a higher one expired stays superseded: safe.
  CommandHistory g(16, 1);
  g.set_safe(VecU::Constant(1, -1.0));
  g.Record(Cmd(2, 0, 2.0, 1000));
  g.Record(Cmd(1, 1500, 1.0));
  EXPECT_EQ(g.At(1500)(0), -1.0);
}

// An echo revealing a lost command makes the observer redo its steps with the inputs the plant
// really had: the estimate equals that of a twin that never believed in the lost command.
TEST(Replay, EchoOfALostCommandReplaysTheObserver) {
  ControllerConfig cfg = MassConfig(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact);
  ControllerUnit a(cfg), twin(cfg);
  TruePlant plant;
  std::int64_t t = 0;
  double u_true = 0.0;
  for (int k = 0; k < 30; ++k) {
    const double y = plant.p;
    const std::uint64_t seq = static_cast<std::uint64_t>(k + 1);
    const std::int64_t apply = t + 20'000;
    // The echo in this sample: the last command the plant applied (seq k, or 10 at the
    // sample after the lost 11), in force at t. Unit `a` learns of the loss only after it has
    // already stepped over the wrong input (the echo came with a later packet): it must replay.
    const std::uint64_t echoed = (k == 11) ? 10 : static_cast<std::uint64_t>(k);
    const std::int64_t echoed_t = static_cast<std::int64_t>(echoed - 1) * 40'000 + 20'000;
    if (k >= 1) twin.ConfirmApplied(echoed, echoed_t, t);
    if (k >= 1 && k != 11) a.ConfirmApplied(echoed, echoed_t, t);
    ASSERT_EQ(a.Feed(Meas(t, y)).status, Status::kOk);
    ASSERT_EQ(twin.Feed(Meas(t, y)).status, Status::kOk);
    if (k == 11) a.ConfirmApplied(echoed, echoed_t, t);
    const double u = 20.0 * std::sin(0.5 * k);
    a.RecordCommand(seq, apply, VecU::Constant(1, u));
    if (k != 10) twin.RecordCommand(seq, apply, VecU::Constant(1, u));  // command 11 is lost
    plant.Advance(0.02, u_true);
    if (k != 10) u_true = u;
    plant.Advance(0.02, u_true);
    t += 40'000;
  }
  EXPECT_GE(a.counters().echo_replays, 1u);
  const VecX xa = a.estimate(), xt = twin.estimate();
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(xa(i), xt(i), 1e-9 * (1 + std::abs(xt(i))));
}

TEST(Replay, EchoOfAnUnknownCommandStillReplaysTheLostOnes) {
  // After a server restart the plant echoes its predecessor's command (a seq this unit never
  // recorded) while the unit's first commands are still on their way. Such an echo proves the
  // unit's planned commands due before the sample had not taken effect: they are lost, and the
  // observer must be replayed without them, as in a twin that never recorded them. The echo
  // here reaches the unit one sample late, after it has stepped over the planned inputs.
  ControllerConfig cfg = MassConfig(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact);
  ControllerUnit a(cfg), twin(cfg);
  TruePlant plant;
  std::int64_t t = 0;
  for (int k = 0; k < 12; ++k) {
    ASSERT_EQ(a.Feed(Meas(t, plant.p)).status, Status::kOk);
    ASSERT_EQ(twin.Feed(Meas(t, plant.p)).status, Status::kOk);
    if (k == 6) a.ConfirmApplied(1000, 5, t);  // the predecessor's seq 1000 (below ours)
    if (k < 5) {
      // Planned 20 ms ahead; the plant never gets them (the predecessor's command stays).
      a.RecordCommand(static_cast<std::uint64_t>(2000 + k), t + 20'000, VecU::Constant(1, 30.0));
    }
    plant.Advance(0.04, 0.0);
    t += 40'000;
  }
  EXPECT_EQ(a.counters().confirms_unknown, 1u);
  EXPECT_GE(a.counters().echo_replays, 1u);
  const VecX xa = a.estimate(), xt = twin.estimate();
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(xa(i), xt(i), 1e-9 * (1 + std::abs(xt(i))));
}

TEST(Horizon, ClosedLoopPredictionOfTheNextCommands) {
  ControllerConfig cfg = MassConfig(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact);
  ControllerUnit unit(cfg);
  unit.Feed(Meas(0, 0.0));
  unit.Feed(Meas(40'000, 0.0));
  unit.SetTarget(40'000, 1.0, TargetMode::kPosition);
  CommandRequest req;
  req.t_apply_us = 40'000;
  req.hold_s = 0.04;
  req.seq = 1;
  req.horizon_steps = 5;
  req.horizon_dt_us = 40'000;
  const CommandOut out = unit.CommandAt(req);
  ASSERT_EQ(out.status, Status::kOk);
  ASSERT_EQ(out.horizon.cols(), 5);
  // Defining property: entry k is eq. 15 with K(dt) evaluated at t_apply + (k+1) dt on the model
  // state reached by applying u, entry 0, ..., entry k-1 over dt each (exact ZOH), against the
  // reference at that time. Recomposed here from the pieces (Discretize, ControlLaw, reference).
  DiscreteModel dm;
  Discretize(cfg.model, 0.04, Discretization::kZoh, &dm);
  ControlLaw law(cfg.model, cfg.law);
  ControlGains g;
  law.ComputeGains(0.04, &g);
  VecX x = out.x_pred;
  double u = out.u(0);
  for (int k = 0; k < 5; ++k) {
    x = dm.Phi * x + dm.Gamma * VecU::Constant(1, u);
    const ReferenceSample r = unit.reference().At(40'000 + (k + 1) * 40'000);
    const double expect = r.a * 50.0 + g.K(0) * (r.p - x(0)) + g.K(1) * (r.v - x(1)) - x(2);
    EXPECT_NEAR(out.horizon(0, k), expect, 1e-9) << k;
    u = out.horizon(0, k);
  }
  req.horizon_steps = kMaxHorizon + 1;
  EXPECT_EQ(unit.CommandAt(req).status, Status::kWrongSize);
}

}  // namespace
}  // namespace aemc::control

namespace aemc::control {
namespace {

// The report's achieved eigenvalues come from the closed-loop matrices: for well-separated
// requested poles they match to round-off (defining property of the placement).
TEST(EigenReport, AchievedMatchesRequested) {
  ControllerConfig cfg = MassConfig(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact);
  ControllerUnit unit(cfg);
  unit.Feed(Meas(0, 0.0));
  unit.Feed(Meas(40'000, 0.01));
  unit.CommandAt(40'000, 0.04, 1);
  const auto r = unit.ReportEigenvalues();
  ASSERT_EQ(r.eso_requested.size(), 3);
  ASSERT_EQ(r.control_requested.size(), 2);
  EXPECT_LT(r.eso_max_error, 1e-9);
  EXPECT_LT(r.control_max_error, 1e-9);
  EXPECT_NEAR(r.eso_requested(0).real(), std::exp(-4.0 * 0.04), 1e-12);  // lambda = exp(sT)
}

}  // namespace
}  // namespace aemc::control

namespace aemc::control {
namespace {

// Feed(m, &echo) against its definition: confirm, feed, and if the measurement is rejected
// restore the unit as it was before the confirm (then feed again without the echo so the
// rejection is counted as it would be). Random sequences mix in-order, late, duplicate,
// too-old, too-close and too-long measurements with echoes of known, unknown and lost seqs;
// estimates and the command history's values must agree bit for bit.
TEST(FeedWithEcho, EqualsConfirmFeedAndRestoreOnReject) {
  for (EsoKind kind : {EsoKind::kStatic, EsoKind::kDynamic}) {
    for (std::uint64_t seed : {1u, 2u, 3u, 4u}) {
      ControllerConfig cfg = MassConfig(kind, Discretization::kZoh, EigenMapping::kExact);
      cfg.history_capacity = 16;
      cfg.command_capacity = 32;
      cfg.resync_after_rejects = 4;
      ControllerUnit unit(cfg), ref(cfg);
      std::mt19937_64 rng(seed);
      std::uniform_int_distribution<int> pick(0, 99);
      std::uniform_int_distribution<std::int64_t> jit(-8'000, 8'000);
      std::vector<std::int64_t> stamps;
      std::vector<std::pair<std::uint64_t, std::int64_t>> sent;  // seq, planned apply time
      std::int64_t t = 1'000'000;
      std::uint64_t seq = 0;
      int rejected = 0, echoes = 0, burst = 0;
      for (int k = 0; k < 600; ++k) {
        MeasurementIn m = Meas(t, 0.01 * std::sin(0.1 * k));
        const int c = pick(rng);
        if (burst > 0 || (k % 150 == 149 && !stamps.empty())) {  // a plant clock jump
          burst = burst > 0 ? burst - 1 : cfg.resync_after_rejects - 1;
          m.t_us = stamps.back() + 60'000'000 + 40'000 * (3 - burst);
        } else if (stamps.size() < 3 || c < 50) {  // in order
          t += 40'000 + jit(rng);
          m.t_us = t;
        } else if (c < 65) {  // late, between two known stamps
          const std::size_t back =
              static_cast<std::size_t>(pick(rng)) % std::min<std::size_t>(5, stamps.size());
          const std::size_t i = stamps.size() - 1 - back;
          m.t_us = stamps[i] - 15'000 - jit(rng) / 4;
        } else if (c < 72) {  // duplicate
          m.t_us = stamps[stamps.size() - 1 - static_cast<std::size_t>(pick(rng) % 3)];
        } else if (c < 78) {  // too old
          m.t_us = stamps.front() - 5'000'000;
        } else if (c < 84) {  // too close to the newest
          m.t_us = stamps.back() + 1;
        } else if (c < 88) {  // interval too long
          m.t_us = stamps.back() + 3'000'000;
        } else {
          t += 40'000;
          m.t_us = t;
        }
        ControllerUnit::EchoIn echo;
        bool has_echo = !sent.empty() && pick(rng) < 70;
        if (has_echo) {
          const int e = pick(rng);
          if (e < 10) {
            echo.seq = 1'000'000;  // unknown
            echo.t_us = m.t_us;
          } else {
            // A recent command (or an older one, making newer ones lost), on time or late.
            const std::size_t back = static_cast<std::size_t>(e % 4);
            const auto& s = sent[sent.size() - 1 - std::min(back, sent.size() - 1)];
            echo.seq = s.first;
            echo.t_us = s.second + (e < 60 ? 0 : 7'000);
          }
          ++echoes;
        }
        const std::uint64_t resyncs_before = unit.counters().resyncs;
        const FeedResult a = unit.Feed(m, has_echo ? &echo : nullptr);
        const ControllerUnit backup = ref;
        if (has_echo) ref.ConfirmApplied(echo.seq, echo.t_us, m.t_us);
        FeedResult b = ref.Feed(m);
        if (b.status != Status::kOk) {
          ref = backup;
          b = ref.Feed(m);
          ++rejected;
        }
        ASSERT_EQ(a.status, b.status) << k;
        ASSERT_EQ(a.replay_steps, b.replay_steps) << k;
        ASSERT_EQ(unit.estimate(), ref.estimate()) << "seed " << seed << " step " << k;
        ASSERT_EQ(unit.counters().resyncs, ref.counters().resyncs) << k;
        const bool resynced = unit.counters().resyncs != resyncs_before;
        if (a.status == Status::kOk && unit.last_stamp_us() == m.t_us) {
          if (resynced) {  // re-initialised on the jumped clock
            stamps.clear();
            sent.clear();
            t = m.t_us;
          }
          stamps.push_back(m.t_us);
        }
        if (a.status == Status::kOk && pick(rng) < 80 && unit.initialized()) {
          CommandRequest req;
          req.seq = ++seq;
          req.t_apply_us = unit.last_stamp_us() + 20'000;
          req.hold_s = 0.04;
          req.valid_us = pick(rng) < 50 ? 200'000 : 0;
          if (pick(rng) < 30) {
            req.horizon_steps = 3;
            req.horizon_dt_us = 40'000;
          }
          const CommandOut ua = unit.CommandAt(req), ub = ref.CommandAt(req);
          ASSERT_EQ(ua.u, ub.u) << k;
          sent.emplace_back(req.seq, req.t_apply_us);
        }
        ASSERT_EQ(unit.commands().size(), ref.commands().size()) << k;
        for (std::int64_t q = unit.last_stamp_us() - 600'000; q < unit.last_stamp_us() + 400'000;
             q += 3'000) {
          ASSERT_EQ(unit.commands().At(q), ref.commands().At(q)) << k << " at " << q;
        }
        ASSERT_EQ(unit.PredictTo(unit.last_stamp_us() + 100'000),
                  ref.PredictTo(ref.last_stamp_us() + 100'000));
      }
      EXPECT_GT(rejected, 100);
      EXPECT_GT(echoes, 200);
      EXPECT_GT(unit.counters().echo_replays, 10u);
      EXPECT_GT(unit.counters().late_replayed, 20u);
      EXPECT_GT(unit.counters().resyncs, 0u);
    }
  }
}

}  // namespace
}  // namespace aemc::control

namespace aemc::control {
namespace {

// The plain definition of the command history's semantics (a linear scan over every
// record), to check the ring with its running marks and binary searches against.
class NaiveHistory {
 public:
  explicit NaiveHistory(std::size_t capacity) : capacity_(capacity) {}
  void set_safe(const VecU& u) { safe_ = u; }
  void Record(const CommandEntry& e) {
    // Shadowed older planned commands stay (tests/loop/buffer_model_test.cpp shows why).
    if (v_.size() == capacity_) v_.erase(v_.begin());
    v_.push_back(e);
    Sort();
  }
  std::int64_t Confirm(std::uint64_t seq, std::int64_t t, std::int64_t sample) {
    std::int64_t changed = INT64_MAX;
    bool found = false;
    for (auto& e : v_) {
      if (e.seq == seq) {
        found = true;
        if (e.effect_us != t || e.state == CommandEntry::State::kLost ||
            (e.on_arrival && e.ref_us != t)) {
          changed = std::min({changed, e.effect_us, t});
        }
        e.effect_us = t;
        if (e.on_arrival) e.ref_us = t;
        e.state = CommandEntry::State::kConfirmed;
      } else if (e.seq > seq && e.effect_us <= sample &&
                 e.state == CommandEntry::State::kPlanned) {
        e.state = CommandEntry::State::kLost;
        changed = std::min(changed, e.effect_us);
      }
    }
    if (!found) return INT64_MIN;
    Sort();
    return changed;
  }
  std::int64_t ConfirmNone(std::int64_t sample) {
    std::int64_t changed = INT64_MAX;
    for (const CommandEntry* a = Active(sample);
         a != nullptr && a->state == CommandEntry::State::kPlanned &&
         !(a->valid_us > 0 && sample >= a->ref_us + a->valid_us);
         a = Active(sample)) {
      const_cast<CommandEntry*>(a)->state = CommandEntry::State::kLost;
      changed = std::min(changed, a->effect_us);
    }
    return changed;
  }
  const CommandEntry* Active(std::int64_t t) const {
    const CommandEntry* best = nullptr;
    for (const auto& e : v_) {
      if (e.effect_us > t || e.state == CommandEntry::State::kLost) continue;
      if (e.valid_us > 0 && e.effect_us >= e.ref_us + e.valid_us) continue;
      if (best == nullptr || e.seq > best->seq) best = &e;
    }
    return best;
  }
  VecU At(std::int64_t t) const {
    const CommandEntry* e = Active(t);
    if (e == nullptr || (e->valid_us > 0 && t >= e->ref_us + e->valid_us)) return safe_;
    const std::int64_t H = e->horizon.cols();
    if (H == 0 || t < e->ref_us) return e->u;
    const std::int64_t k = std::min<std::int64_t>((t - e->ref_us) / e->horizon_dt_us, H);
    return k == 0 ? VecU(e->u) : VecU(e->horizon.col(k - 1));
  }

 private:
  void Sort() {
    std::stable_sort(v_.begin(), v_.end(), [](const CommandEntry& a, const CommandEntry& b) {
      return a.effect_us != b.effect_us ? a.effect_us < b.effect_us : a.seq < b.seq;
    });
  }
  std::size_t capacity_;
  VecU safe_ = VecU::Zero(1);
  std::vector<CommandEntry> v_;
};

// Random records (horizons, validities, on-arrival, out-of-order apply times) and echoes
// (on time, late, of lost, older and unknown seqs, and of no command): the ring agrees with
// the plain definition on a 0.5 ms grid around the newest command, and its pieces are those
// of NextChange/At.
TEST(CommandHistory, RingMatchesThePlainDefinition) {
  for (std::uint64_t seed : {5u, 6u, 7u}) {
    std::mt19937_64 rng(seed);
    std::uniform_int_distribution<int> pick(0, 99);
    CommandHistory ring(24, 1);
    NaiveHistory naive(24);
    ring.set_safe(VecU::Constant(1, -1.0));
    naive.set_safe(VecU::Constant(1, -1.0));
    std::int64_t now = 0;
    std::uint64_t seq = 0;
    std::vector<std::pair<std::uint64_t, std::int64_t>> sent;
    for (int step = 0; step < 400; ++step) {
      now += 10'000;
      if (pick(rng) < 70) {
        CommandEntry e;
        e.seq = ++seq;
        e.ref_us = now + 20'000 + 1'000 * (pick(rng) % 30) - 10'000;
        e.effect_us = e.ref_us;
        e.u = VecU::Constant(1, static_cast<double>(seq));
        e.valid_us = pick(rng) < 50 ? 5'000 * (1 + pick(rng) % 10) : 0;
        const int H = pick(rng) < 40 ? 1 + pick(rng) % 4 : 0;
        e.horizon.resize(1, H);
        for (int k = 0; k < H; ++k) e.horizon(0, k) = static_cast<double>(seq) + 0.1 * (k + 1);
        e.horizon_dt_us = H > 0 ? 2'000 + 1'000 * (pick(rng) % 5) : 0;
        e.on_arrival = pick(rng) < 30;
        ring.Record(e);
        naive.Record(e);
        sent.emplace_back(e.seq, e.ref_us);
      }
      if (!sent.empty() && pick(rng) < 60) {
        const int c = pick(rng);
        std::uint64_t s = 0;
        std::int64_t t = 0;
        if (c < 10) {
          s = 999'999;
        } else {
          const std::size_t back =
              std::min<std::size_t>(static_cast<std::size_t>(c % 6), sent.size() - 1);
          const auto& x = sent[sent.size() - 1 - back];
          s = x.first;
          t = x.second + (c < 50 ? 0 : 1'000 * (c % 9));
        }
        const std::int64_t sample = t + 1'000 * (pick(rng) % 20);
        if (c >= 90) {  // the sample echoed no command: the plant was on its safe command
          ASSERT_EQ(ring.ConfirmNone(sample), naive.ConfirmNone(sample)) << step;
        } else {
          ASSERT_EQ(ring.Confirm(s, t, sample), naive.Confirm(s, t, sample)) << step;
        }
      }
      for (std::int64_t t = now - 60'000; t < now + 80'000; t += 500) {
        ASSERT_EQ(ring.At(t), naive.At(t)) << "seed " << seed << " step " << step << " t " << t;
      }
      // Pieces: the same as stepping with NextChange and At.
      std::int64_t expect_t = now - 60'000;
      ring.ForEachPiece(now - 60'000, now + 80'000,
                        [&](std::int64_t t0, std::int64_t t1, const double* u) {
                          ASSERT_EQ(t0, expect_t);
                          ASSERT_EQ(t1, std::min(ring.NextChange(t0), now + 80'000));
                          ASSERT_EQ(u[0], ring.At(t0)(0));
                          expect_t = t1;
                        });
      ASSERT_EQ(expect_t, now + 80'000);
    }
  }
}

// Pruning drops only what cannot matter: after PruneBefore(t) the values from t on are the
// same as without it, also after further echoes of recent commands.
TEST(CommandHistory, PruneKeepsEverythingFromThePruneTime) {
  CommandHistory a(64, 1), b(64, 1);
  std::int64_t t = 0;
  for (std::uint64_t s = 1; s <= 40; ++s) {
    CommandEntry e = Cmd(s, t += 10'000, static_cast<double>(s), s % 3 == 0 ? 15'000 : 0);
    a.Record(e);
    b.Record(e);
    if (s > 2) {  // the command two back applied 0.5 ms late
      ASSERT_EQ(a.Confirm(s - 2, static_cast<std::int64_t>(s - 2) * 10'000 + 500, t),
                b.Confirm(s - 2, static_cast<std::int64_t>(s - 2) * 10'000 + 500, t));
    }
    const std::int64_t oldest = t - 150'000;
    b.PruneBefore(oldest);
    for (std::int64_t q = oldest; q < t + 50'000; q += 250) ASSERT_EQ(a.At(q), b.At(q)) << q;
  }
  EXPECT_LT(b.size(), 20u);
  EXPECT_EQ(a.size(), 40u);
}

}  // namespace
}  // namespace aemc::control
