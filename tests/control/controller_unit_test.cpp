// ControllerUnit: observer convergence on a noise-free plant, replay of out-of-order packets,
// prediction through the command history, and every bad-input class.
#include "aemc/control/controller_unit.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>

#include "test_util.h"

namespace aemc::control {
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

MeasurementIn Meas(std::int64_t t_us, double y) {
  MeasurementIn m;
  m.t_us = t_us;
  m.y = VecY::Constant(1, y);
  return m;
}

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

TEST(BadInput, PlantClockResetResyncsAfterConsecutiveRejects) {
  ControllerConfig cfg = MassConfig(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact);
  cfg.resync_after_rejects = 3;
  ControllerUnit unit(cfg);
  for (int k = 0; k < 10; ++k) unit.Feed(Meas(10'000'000 + k * 40'000, 0.5));
  EXPECT_EQ(unit.Feed(Meas(0, 0.7)).status, Status::kTooOld);
  EXPECT_EQ(unit.Feed(Meas(40'000, 0.7)).status, Status::kTooOld);
  EXPECT_EQ(unit.Feed(Meas(80'000, 0.7)).status, Status::kOk);  // third: resync
  EXPECT_EQ(unit.counters().resyncs, 1u);
  EXPECT_EQ(unit.last_stamp_us(), 80'000);
  EXPECT_EQ(unit.estimate()(0), 0.7);
  EXPECT_EQ(unit.Feed(Meas(120'000, 0.7)).status, Status::kOk);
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
  EXPECT_EQ(msg(c), "");
}

TEST(Counters, ForEachNamesEveryCounter) {
  Counters c;
  int n = 0;
  c.ForEach([&](const char* name, std::uint64_t) {
    EXPECT_NE(std::string(name), "");
    ++n;
  });
  EXPECT_EQ(n, 17);
}

}  // namespace
}  // namespace aemc::control
