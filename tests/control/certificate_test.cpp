// Design certificate: the frozen-interval closed loop against the separation principle, against
// the ControllerUnit run in closed loop with an exact plant, and the figures for the
// paper's Euler rotary design.
#include "aemc/control/certificate.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "test_util.h"

namespace aemc::control {

using testing::Meas;
namespace {

using testing::EigenSetDistance;

ControllerConfig Design(bool rotary, EsoKind kind, Discretization disc, EigenMapping map) {
  ControllerConfig c;
  c.model = rotary ? MakeRotaryModel(0.01) : MakeMassModel(50.0);
  c.eso.kind = kind;
  c.eso.discretization = disc;
  c.eso.mapping.kind = map;
  // Distinct eigenvalues: a repeated one is only resolvable to eps^(1/multiplicity).
  c.eso.eigenvalues_rad_s = kind == EsoKind::kStatic ? ContinuousEigenvalues{-20.0, -25.0, -30.0}
                                                     : ContinuousEigenvalues{-20.0, -25.0, -30.0, -35.0};
  c.law.discretization = disc;
  c.law.mapping.kind = map;
  c.law.eigenvalues_rad_s = {-8.0, -10.0};
  c.interval.min_interval_s = 0.0;
  c.interval.max_interval_s = 5.0;
  return c;
}

// config/rotary.json as shipped before the fix: the paper's forward-Euler model and mapping,
// the dynamic ESO with all four poles at -25 rad/s, control poles at -8 rad/s, gamma_max = 1.
ControllerConfig PaperEulerRotary() {
  ControllerConfig c;
  c.model = MakeRotaryModel(0.01);
  c.eso.kind = EsoKind::kDynamic;
  c.eso.discretization = Discretization::kEuler;
  c.eso.mapping.kind = EigenMapping::kEulerComplementary;
  c.eso.mapping.gamma_max = 1.0;
  c.eso.eigenvalues_rad_s.assign(4, {-25.0, 0.0});
  c.law.discretization = Discretization::kEuler;
  c.law.mapping.kind = EigenMapping::kEulerComplementary;
  c.law.mapping.gamma_max = 1.0;
  c.law.eigenvalues_rad_s.assign(2, {-8.0, 0.0});
  c.law.u_min = VecU::Constant(1, -0.5);
  c.law.u_max = VecU::Constant(1, 0.5);
  c.interval.max_interval_s = 1.0;
  return c;
}

// Whole microseconds on a log grid from 1 us to 5 s (the unit works on integer stamps).
std::vector<std::int64_t> GridUs() {
  std::vector<std::int64_t> out;
  for (const double T : CertificateGrid(1e-6, 5.0, 8)) {
    const auto us = static_cast<std::int64_t>(std::llround(T * 1e6));
    if (out.empty() || us != out.back()) out.push_back(us);
  }
  return out;
}

TEST(CertificateGrid, LogGridWithBothEnds) {
  const std::vector<double> g = CertificateGrid(1e-6, 5.0, 8);
  ASSERT_GE(g.size(), 2u);
  EXPECT_EQ(g.front(), 1e-6);
  EXPECT_EQ(g.back(), 5.0);
  for (std::size_t i = 1; i < g.size(); ++i) {
    EXPECT_GT(g[i], g[i - 1]);
    EXPECT_LE(g[i] / g[i - 1], std::pow(10.0, 1.0 / 8.0) * (1 + 1e-12));
  }
  // 6.7 decades, 8 per decade: 1e-6 .. 10^(5/8) on the lattice, then 5.
  EXPECT_EQ(g.size(), 2u + 53u);
  EXPECT_EQ(CertificateGrid(0.03, 0.03, 8).size(), 1u);
  EXPECT_THROW(CertificateGrid(1e-3, 1.0, 0), std::invalid_argument);
}

struct SepCase {
  const char* name;
  bool rotary;
  EsoKind kind;
};

class Separation : public ::testing::TestWithParam<SepCase> {};

// ZOH observer and law with the exact mapping: the real loop's eigenvalues are the union of the
// observer's and the control law's (separation principle), which the unit reports as the ones
// it requested, for every T from 1 us to 5 s. Compared on gamma = lambda - 1, relative to
// |gamma|: near T -> 0 every lambda is ~1 and only gamma tells them apart. The tolerance 1e-3
// is set by the long end, where the observer's four poles all sit near lambda = 0
// (exp(-20 * 5 s)) and a cluster of k eigenvalues is only determined to about eps^(1/k) of the
// matrix norm (measured: 3e-4 for the dynamic ESO, 9e-6 for the static one); up to T = 10 ms
// the agreement is ~5e-12, asserted below 1e-9.
TEST_P(Separation, JointEigenvaluesAreTheRequestedOnesFrom1usTo5s) {
  const SepCase sc = GetParam();
  const ControllerConfig cfg =
      Design(sc.rotary, sc.kind, Discretization::kZoh, EigenMapping::kExact);
  double worst_short = 0.0;
  for (const std::int64_t T_us : GridUs()) {
    const double T = static_cast<double>(T_us) * 1e-6;
    ControllerUnit unit(cfg);
    for (int k = 0; k < 3; ++k) ASSERT_EQ(unit.Feed(Meas(k * T_us, 0.0)).status, Status::kOk);
    ASSERT_EQ(unit.CommandAt(2 * T_us, T, 1).status, Status::kOk);
    CVecX requested(unit.eso_eigenvalues().size() + unit.control_eigenvalues().size());
    requested << unit.eso_eigenvalues(), unit.control_eigenvalues();
    const FrozenLoop loop = AnalyzeFrozenLoop(cfg, T, 0);
    ASSERT_TRUE(loop.placed) << "T = " << T;
    ASSERT_EQ(loop.gamma.size(), requested.size());
    // Relative on gamma: match each requested gamma to the nearest joint one.
    CVecX g_req = requested;
    g_req.array() -= 1.0;
    for (Eigen::Index i = 0; i < g_req.size(); ++i) {
      double best = 1e300;
      for (Eigen::Index j = 0; j < loop.gamma.size(); ++j) {
        best = std::min(best, std::abs(loop.gamma(j) - g_req(i)));
      }
      const double rel = best / std::abs(g_req(i));
      EXPECT_LT(rel, 1e-3) << sc.name << " T = " << T << " gamma = " << g_req(i);
      if (T <= 1e-2) worst_short = std::max(worst_short, rel);
    }
    EXPECT_LT(EigenSetDistance(loop.eigenvalues, requested), 1e-3) << "T = " << T;
    EXPECT_TRUE(loop.stable) << "T = " << T;
    EXPECT_LT(loop.radius, 1.0);
  }
  EXPECT_LT(worst_short, 1e-9) << sc.name;
  const CertificateReport rep = CertifyDesign(cfg);
  EXPECT_TRUE(rep.certified) << rep.message;
  EXPECT_TRUE(rep.message.empty());
  EXPECT_EQ(rep.lo_s, 1e-6);
  EXPECT_EQ(rep.hi_s, 5.0);
}

INSTANTIATE_TEST_SUITE_P(
    Designs, Separation,
    ::testing::Values(SepCase{"mass_static", false, EsoKind::kStatic},
                      SepCase{"mass_dynamic", false, EsoKind::kDynamic},
                      SepCase{"rotary_static", true, EsoKind::kStatic},
                      SepCase{"rotary_dynamic", true, EsoKind::kDynamic}),
    [](const ::testing::TestParamInfo<SepCase>& i) { return std::string(i.param.name); });

// Worst growth factor per step of the plant's (angle, rate) over steps [a, b).
double GrowthPerStep(const ControllerConfig& cfg, std::int64_t T_us, int a, int b) {
  ControllerUnit unit(cfg);
  const double T = static_cast<double>(T_us) * 1e-6;
  const double J = 1.0 / cfg.model.B(1, 0);
  double th = 0.0, om = 1.0;  // a kick the observer does not know about
  double na = 0.0, nb = 0.0;
  for (int k = 0; k < b; ++k) {
    const std::int64_t t = k * T_us;
    if (unit.Feed(Meas(t, th)).status != Status::kOk) return NAN;
    const CommandOut out = unit.CommandAt(t, T, static_cast<std::uint64_t>(k + 1));
    if (out.status != Status::kOk) return NAN;
    const double u = out.u(0);
    th += om * T + 0.5 * u / J * T * T;
    om += u / J * T;
    const double norm = std::hypot(th, om * T);
    if (k >= a - 4 && k < a) na = std::max(na, norm);  // max over a few steps: oscillation
    if (k >= b - 4) nb = std::max(nb, norm);
  }
  return std::pow(nb / na, 1.0 / (b - a));
}

// The certificate's radius is what the unit does: the ControllerUnit run step by step against
// an exact plant (no saturation) grows or decays per step by the predicted spectral radius.
TEST(Certificate, RadiusIsTheUnitsClosedLoopGrowth) {
  ControllerConfig cfg = PaperEulerRotary();
  cfg.law.u_min.resize(0);  // linear loop: no saturation
  cfg.law.u_max.resize(0);
  for (const std::int64_t T_us : {10'000, 20'000, 30'000, 50'000}) {
    const double rho = AnalyzeFrozenLoop(cfg, static_cast<double>(T_us) * 1e-6, 0).radius;
    const double growth = GrowthPerStep(cfg, T_us, 150, 250);
    EXPECT_NEAR(growth, rho, 0.01 * rho) << "T = " << T_us << " us";
  }
  const ControllerConfig zoh =
      Design(true, EsoKind::kDynamic, Discretization::kZoh, EigenMapping::kExact);
  for (const std::int64_t T_us : {10'000, 40'000}) {
    const double rho = AnalyzeFrozenLoop(zoh, static_cast<double>(T_us) * 1e-6, 0).radius;
    EXPECT_NEAR(GrowthPerStep(zoh, T_us, 40, 120), rho, 0.02 * rho) << "T = " << T_us << " us";
  }
}

// Issue 10 item 4, from its independent review: the paper's forward-Euler rotary design has
// spectral radius 1.12 at T = 30 ms and 1.96 at 50 ms, and the certificate refuses it. The
// review ran the paper's predictor form (commands from the a priori estimate); with the
// filtered estimate (the default since item 5) the same design is refused too.
TEST(Certificate, RefusesThePaperEulerRotaryDesign) {
  ControllerConfig cfg = PaperEulerRotary();
  ControllerConfig filtered = cfg;
  filtered.estimate_for_command = CommandEstimate::kFiltered;
  EXPECT_FALSE(CertifyDesign(filtered).certified);
  EXPECT_FALSE(AnalyzeFrozenLoop(filtered, 0.050, 0).stable);
  cfg.estimate_for_command = CommandEstimate::kPredictor;
  EXPECT_NEAR(AnalyzeFrozenLoop(cfg, 0.030, 0).radius, 1.12, 0.005);
  EXPECT_NEAR(AnalyzeFrozenLoop(cfg, 0.050, 0).radius, 1.96, 0.005);
  EXPECT_FALSE(AnalyzeFrozenLoop(cfg, 0.030, 0).stable);
  EXPECT_TRUE(AnalyzeFrozenLoop(cfg, 0.010, 0).stable);
  const CertificateReport rep = CertifyDesign(cfg);
  EXPECT_FALSE(rep.certified);
  // The first failing grid point is 10^(-1.5) = 31.6 ms; the boundary lies below 30 ms.
  EXPECT_NEAR(rep.first_bad_T_s, std::pow(10.0, -1.5), 1e-12);
  EXPECT_GT(rep.first_bad_radius, 1.0);
  EXPECT_GT(rep.stable_below_s, 0.02);
  EXPECT_LT(rep.stable_below_s, 0.03);
  EXPECT_GE(rep.worst_radius, 1.96);
  EXPECT_NE(rep.message.find("closed loop unstable at T = 0.03162 s (spectral radius 1.2"),
            std::string::npos)
      << rep.message;
  EXPECT_NE(rep.message.find("max_interval_s or the bandwidths must change, or set "
                             "allow_uncertified"),
            std::string::npos)
      << rep.message;
  // The same design on the exact ZOH model (and mapping) passes, up to 5 s.
  ControllerConfig fixed = cfg;
  fixed.eso.discretization = fixed.law.discretization = Discretization::kZoh;
  fixed.eso.mapping.kind = fixed.law.mapping.kind = EigenMapping::kExact;
  fixed.interval.max_interval_s = 5.0;
  const CertificateReport ok = CertifyDesign(fixed);
  EXPECT_TRUE(ok.certified) << ok.message;
  EXPECT_LT(ok.worst_radius, 1.0);
  // Euler with max_interval_s inside the stable range passes too.
  ControllerConfig short_euler = cfg;
  short_euler.interval.max_interval_s = 0.02;
  EXPECT_TRUE(CertifyDesign(short_euler).certified);
}

TEST(Certificate, InvalidConfigThrows) {
  ControllerConfig cfg = PaperEulerRotary();
  cfg.eso.eigenvalues_rad_s.pop_back();
  EXPECT_THROW(CertifyDesign(cfg), std::invalid_argument);
  EXPECT_THROW(AnalyzeFrozenLoop(PaperEulerRotary(), 0.0, 0), std::invalid_argument);
  EXPECT_THROW(CertifyDesign(PaperEulerRotary(), 0), std::invalid_argument);
}

}  // namespace
}  // namespace aemc::control
