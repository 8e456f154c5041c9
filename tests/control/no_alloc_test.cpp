// No heap allocation on the per-measurement path: the library sources are compiled into this
// test with EIGEN_RUNTIME_NO_MALLOC (Eigen asserts on any allocation while disallowed), and a
// counting global operator new catches std:: containers too.
#include <gtest/gtest.h>

#include <array>
#include <atomic>
#include <cstdlib>
#include <new>

#include "aemc/control/controller_unit.h"

namespace {
std::atomic<long> g_allocations{0};
std::atomic<bool> g_counting{false};
}  // namespace

// AddressSanitizer owns operator new in the sanitizer build; the counting replacement is only
// installed in the ordinary build (Eigen's guard is armed in both).
#if defined(__SANITIZE_ADDRESS__)
#define AEMC_COUNTING_NEW 0
#else
#define AEMC_COUNTING_NEW 1
void* operator new(std::size_t n) {
  if (g_counting.load()) g_allocations.fetch_add(1);
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
#endif

namespace aemc::control {
namespace {

void RunLoop(EsoKind kind, Discretization disc, EigenMapping map, double gain_cap_s = 0.0,
             bool fused = false, bool multi_row = false) {
  ControllerConfig c;
  c.model = MakeMassModel(50.0);
  if (multi_row) {  // one position + velocity sensor: y of size 2 (rule 5, nested rows)
    c.model.ny = 2;
    c.model.C.setZero(2, 3);
    c.model.C(0, 0) = 1.0;
    c.model.C(1, 1) = 1.0;
    c.channel_sizes = {2};
  }
  if (fused) {  // two channels that each see the whole state: p and p + v (the fused design)
    c.model.ny = 2;
    c.model.C.setZero(2, 3);
    c.model.C(0, 0) = 1.0;
    c.model.C(1, 0) = 1.0;
    c.model.C(1, 1) = 1.0;
    c.channel_rows = {0, 1};
    c.channel_rate_hz = {25.0, 12.5};
  }
  c.eso.kind = kind;
  c.eso.discretization = disc;
  c.eso.mapping.kind = map;
  c.eso.gain_interval_max_s = gain_cap_s;
  c.eso.eigenvalues_rad_s = kind == EsoKind::kStatic
                                ? ContinuousEigenvalues{-4.0, -5.0, -6.0}
                                : ContinuousEigenvalues{-3.0, -4.0, -5.0, -6.0};
  c.law.discretization = disc;
  c.law.mapping.kind = map;
  c.law.eigenvalues_rad_s = {-1.0, -1.5};
  ControllerUnit unit(c);
  MeasurementIn m;
  m.y = VecY::Constant(multi_row ? 2 : 1, 0.0);
  m.t_us = 0;
  unit.Feed(m);
  unit.SetTarget(0, 1.0, TargetMode::kPosition);
  // Fill the histories first so inserts in steady state hit the drop-oldest path.
  for (int k = 1; k < 300; ++k) {
    m.t_us = k * 40'000;
    unit.Feed(m);
    unit.CommandAt(m.t_us + 830'000, 0.04, static_cast<std::uint64_t>(k));
  }
  Eigen::internal::set_is_malloc_allowed(false);
  g_allocations = 0;
  g_counting = true;
  for (int k = 300; k < 400; ++k) {
    m.t_us = k * 40'000 + (k % 3) * 7'000;
    m.y(0) = 0.001 * k;
    if (fused) m.channel = k % 3 == 0 ? 1 : 0;
    unit.Feed(m);
    unit.ConfirmApplied(static_cast<std::uint64_t>(k - 20), m.t_us - 10'000, m.t_us);
    unit.CommandAt(m.t_us + 830'000, 0.04, static_cast<std::uint64_t>(k));
    if (k % 10 == 0) {  // a late packet: replay
      MeasurementIn late = m;
      late.t_us -= 20'000;
      unit.Feed(late);
    }
    (void)unit.eso_eigenvalues();
    (void)unit.PredictTo(m.t_us + 500'000);
  }
  g_counting = false;
  Eigen::internal::set_is_malloc_allowed(true);
  EXPECT_EQ(g_allocations.load(), 0);
  EXPECT_GT(unit.counters().late_replayed, 5u);
}

// The guards themselves work: a std::vector is counted, an Eigen heap matrix aborts.
TEST(NoAlloc, GuardsDetectAllocations) {
  g_allocations = 0;
  g_counting = true;
  std::vector<int>* v = new std::vector<int>(100);
  g_counting = false;
  delete v;
  if (AEMC_COUNTING_NEW) {
    EXPECT_GE(g_allocations.load(), 1);
  }
  EXPECT_DEATH(
      {
        Eigen::internal::set_is_malloc_allowed(false);
        Eigen::MatrixXd m(50, 50);
        m.setZero();
      },
      "");
}

// The paths added with the ring histories: a full command history (no echo, nothing pruned),
// then echoes through Feed(m, &echo) that confirm (late) commands and prune, commands with a
// horizon and a validity, commands sent on arrival, late replays and rejected measurements.
TEST(NoAlloc, FullHistoryEchoHorizonAndReplay) {
  ControllerConfig c;
  c.model = MakeMassModel(50.0);
  c.eso.eigenvalues_rad_s = {-4.0, -5.0, -6.0};
  c.law.eigenvalues_rad_s = {-1.0, -1.5};
  c.command_capacity = 128;  // more than the 64 measurements reach back: pruning can work
  ControllerUnit unit(c);
  MeasurementIn m;
  m.y = VecY::Constant(1, 0.0);
  unit.Feed(m);
  unit.SetTarget(0, 1.0, TargetMode::kPosition);
  CommandRequest req;
  req.hold_s = 0.04;
  req.valid_us = 300'000;
  req.horizon_steps = 8;
  req.horizon_dt_us = 40'000;
  std::uint64_t seq = 0, last_cmd = 0;
  std::array<std::int64_t, 16> planned{};  // apply times of the CommandAt seqs
  auto cycle = [&](int k, bool echo) {
    m.t_us = k * 40'000 + (k % 3) * 5'000;
    m.y(0) = 0.001 * k;
    ControllerUnit::EchoIn e;  // the command before the newest one, applied 0.3 ms late
    e.seq = last_cmd > 2 ? last_cmd - 2 : 1;
    e.t_us = planned[e.seq % planned.size()] + 300;
    while (e.seq > 1 && planned[e.seq % planned.size()] + 300 > m.t_us) {
      --e.seq;
      e.t_us = planned[e.seq % planned.size()] + 300;
    }
    unit.Feed(m, echo ? &e : nullptr);
    req.seq = last_cmd = ++seq;
    req.t_apply_us = m.t_us + 100'000;
    planned[req.seq % planned.size()] = req.t_apply_us;
    req.on_arrival = k % 4 == 0;
    unit.CommandAt(req);
    if (k % 5 == 0) unit.RecordCommand(++seq, m.t_us + 120'000, VecU::Constant(1, 0.5), 0, true);
    if (k % 10 == 0) {  // a late packet: replay; and a rejected duplicate
      MeasurementIn late = m;
      late.t_us -= 20'000;
      unit.Feed(late, echo ? &e : nullptr);
      unit.Feed(late, echo ? &e : nullptr);
    }
  };
  int k = 1;
  for (; k < 150; ++k) cycle(k, false);  // fills the command history
  ASSERT_EQ(unit.commands().size(), unit.commands().capacity());
  Eigen::internal::set_is_malloc_allowed(false);
  g_allocations = 0;
  g_counting = true;
  for (; k < 250; ++k) cycle(k, false);  // full history, replays
  for (; k < 450; ++k) cycle(k, true);   // echoes confirm, replay and prune
  g_counting = false;
  Eigen::internal::set_is_malloc_allowed(true);
  EXPECT_EQ(g_allocations.load(), 0);
  EXPECT_GT(unit.counters().echo_replays, 10u);
  EXPECT_GT(unit.counters().late_replayed, 20u);
  EXPECT_GT(unit.counters().duplicates, 20u);
  EXPECT_LT(unit.commands().size(), unit.commands().capacity());  // pruned
}

TEST(NoAlloc, StaticZoh) { RunLoop(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact); }
// The fused design of channels that each see the whole state (multi-output placement per T_i).
TEST(NoAlloc, FusedFullChannels) {
  RunLoop(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact, 0.0, true);
}
// A multi-row channel (its rows' gains from their own design, applied together).
TEST(NoAlloc, MultiRowChannel) {
  RunLoop(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact, 0.0, false, true);
}
TEST(NoAlloc, DynamicEuler) {
  RunLoop(EsoKind::kDynamic, Discretization::kEuler, EigenMapping::kEulerComplementary);
}
// Loss-aware gains: the steady-state intervals 33-54 ms straddle the 42 ms cap.
TEST(NoAlloc, LossAwareGains) {
  RunLoop(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact, 0.042);
  RunLoop(EsoKind::kDynamic, Discretization::kEuler, EigenMapping::kEulerComplementary, 0.042);
}

// Two inputs (the two-axis plant of tests/control/mimo_test.cpp): two position channels in
// turn at intervals that keep missing the gain caches, so the multi-input placement
// (PlaceStateFeedbackMulti) and the per-axis reference run inside the guarded loop.
TEST(NoAlloc, TwoInputs) {
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(5, 5), B = Eigen::MatrixXd::Zero(5, 2),
                  C = Eigen::MatrixXd::Zero(2, 5), G = Eigen::MatrixXd::Zero(5, 1);
  A(0, 1) = 1.0;
  A(1, 0) = -0.2;
  A(1, 2) = 0.2;
  A(1, 4) = 0.1;
  A(2, 3) = 1.0;
  A(3, 0) = 0.1;
  A(3, 2) = -0.1;
  B(1, 0) = 0.1;
  B(1, 1) = 0.02;
  B(3, 0) = 0.01;
  B(3, 1) = 0.05;
  C(0, 0) = 1.0;
  C(1, 2) = 1.0;
  G(4, 0) = 1.0;
  ControllerConfig c;
  c.model = EmbeddedModel::FromMatrices(A, B, C, G, C, 4);
  c.channel_rows = {0, 1};
  c.eso.eigenvalues_rad_s = {-2.0, -2.5, -3.0, -3.5, -4.0};
  c.law.eigenvalues_rad_s = {-1.0, -1.2, -0.8, -0.9};
  c.law.u_min = VecU::Constant(2, -4.0);
  c.law.u_max = VecU::Constant(2, 4.0);
  ControllerUnit unit(c);
  MeasurementIn m;
  m.y = VecY::Constant(1, 0.0);
  unit.Feed(m);
  unit.SetTarget(0, 1.0, TargetMode::kPosition, 0);
  unit.SetTarget(0, -1.0, TargetMode::kPosition, 1);
  std::int64_t t = 0;
  auto cycle = [&](int k) {
    t += 10'000 + (k * 7919 % 29) * 1'000;
    m.t_us = t;
    m.channel = k % 2;
    m.y(0) = 0.001 * k;
    unit.Feed(m);
    unit.CommandAt(m.t_us, 0.0, static_cast<std::uint64_t>(k));
  };
  int k = 1;
  for (; k < 100; ++k) cycle(k);
  Eigen::internal::set_is_malloc_allowed(false);
  g_allocations = 0;
  g_counting = true;
  for (; k < 300; ++k) cycle(k);
  g_counting = false;
  Eigen::internal::set_is_malloc_allowed(true);
  EXPECT_EQ(g_allocations.load(), 0);
  EXPECT_EQ(unit.counters().commands, 299u);
}

}  // namespace
}  // namespace aemc::control
