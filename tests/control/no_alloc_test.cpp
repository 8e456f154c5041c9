// No heap allocation on the per-measurement path: the library sources are compiled into this
// test with EIGEN_RUNTIME_NO_MALLOC (Eigen asserts on any allocation while disallowed), and a
// counting global operator new catches std:: containers too.
#include <gtest/gtest.h>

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

void RunLoop(EsoKind kind, Discretization disc, EigenMapping map) {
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
  ControllerUnit unit(c);
  MeasurementIn m;
  m.y = VecY::Constant(1, 0.0);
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

TEST(NoAlloc, StaticZoh) { RunLoop(EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact); }
TEST(NoAlloc, DynamicEuler) {
  RunLoop(EsoKind::kDynamic, Discretization::kEuler, EigenMapping::kEulerComplementary);
}

}  // namespace
}  // namespace aemc::control
