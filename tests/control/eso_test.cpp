// ESO gains over T_i from 1e-4 s to 1 s: the per-step closed-loop error matrix, built from the
// observer's own update as a black box, has exactly the mapped eigenvalues.
#include "aemc/control/eso.h"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <string>

#include "test_util.h"

namespace aemc::control {
namespace {

using testing::EigenSetDistance;
using testing::ToC;

// The defining property is checked twice. (1) The characteristic polynomial of the per-step
// matrix (Faddeev-LeVerrier, in gamma = lambda - 1) equals prod (gamma - gamma_k): well
// conditioned at every T. (2) Its eigenvalues equal the targets: accurate to ~1e-9 when the
// targets are apart, but a cluster of k poles near lambda = 0 (long T, exact mapping) moves by
// ~eps^(1/k) under round-off, so there the bound is the clustered one.
constexpr double kCoeffTol = 1e-9;
constexpr double kEigTol = 1e-7;
constexpr double kClusteredEigTol = 1e-3;

// The map (x_hat, p) -> (x_hat+, p+) of one interval with the plant at rest at 0, measured by
// running Propagate on basis vectors: by linearity it is the error dynamics, up to the
// similarity diag(-I, 1) between (x_hat, p) and (x - x_hat, p).
MatX BlackBoxErrorMatrix(const Eso& eso, const EmbeddedModel& m, const DiscreteModel& dm,
                         const EsoGains& g) {
  const int n = m.n();
  const int q = eso.order();
  MatX F(q, q);
  for (int j = 0; j < q; ++j) {
    EsoState s;
    s.x = VecX::Zero(n);
    s.p = 0.0;
    if (j < n) s.x(j) = 1.0;
    else s.p = 1.0;
    s.e = 0.0 - m.C.row(0).dot(s.x);  // plant at 0, estimate at the basis vector
    EsoState next = s;
    eso.Propagate(dm, g, VecX::Zero(n), &next);
    F.col(j).head(n) = next.x;
    if (q > n) F(n, j) = next.p;
  }
  return F;
}

struct Case {
  const char* name;
  EsoKind kind;
  Discretization disc;
  EigenMapping map;
};

class EsoProperty : public ::testing::TestWithParam<Case> {};

TEST_P(EsoProperty, ClosedLoopEigenvaluesEqualMappedTargetsOverFourDecades) {
  const Case c = GetParam();
  for (const EmbeddedModel& model : {MakeMassModel(50.0), MakeRotaryModel(0.01)}) {
    EsoConfig cfg;
    cfg.kind = c.kind;
    cfg.discretization = c.disc;
    cfg.mapping.kind = c.map;
    cfg.mapping.gamma_max = 1.0;
    if (c.kind == EsoKind::kStatic) {
      cfg.eigenvalues_rad_s = {-6.0, {-9.0, 3.0}, {-9.0, -3.0}};
    } else {
      cfg.eigenvalues_rad_s = {-5.0, -8.0, {-12.0, 4.0}, {-12.0, -4.0}};
    }
    const Eso eso(model, cfg);
    int clamped_steps = 0;
    for (double T : testing::LogSweep(1e-4, 1.0, 41)) {
      EsoGains g;
      eso.ComputeGains(T, 0, &g);
      ASSERT_TRUE(g.ok) << c.name << " T=" << T;
      DiscreteModel dm;
      Discretize(model, T, c.disc, &dm);
      CVecX target;
      MapEigenvalues(ToC(cfg.eigenvalues_rad_s), T, cfg.mapping, &target);
      target.array() += 1.0;
      const MatX F = BlackBoxErrorMatrix(eso, model, dm, g);
      // Physical coordinates mix entries of order 1 and m/T^2; the eigen-solver is given the
      // similar matrix D^-1 F D (same eigenvalues) with D = diag(1, T, T^2/m, 1) so that its
      // round-off does not swamp poles 1e-4 apart.
      VecX dg = VecX::Ones(F.rows());
      dg.head(model.n()) = model.scaling(T);
      const MatX Fb = dg.cwiseInverse().asDiagonal() * F * dg.asDiagonal();
      const MatX Fg = Fb - MatX::Identity(Fb.rows(), Fb.rows());
      CVecX gamma_target = target;
      gamma_target.array() -= 1.0;
      EXPECT_LT((testing::CharPoly(Fg) - MonicFromRoots(gamma_target)).cwiseAbs().maxCoeff(),
                kCoeffTol)
          << c.name << " T=" << T;
      const double tol = testing::MinSeparation(target) > 1e-3 ? kEigTol : kClusteredEigTol;
      EXPECT_LT(EigenSetDistance(Eigenvalues(Fb), target), tol) << c.name << " T=" << T;
      // The reporting matrix agrees with the black box (after the similarity).
      VecX d = -VecX::Ones(F.rows());
      if (F.rows() > model.n()) d(model.n()) = 1.0;
      const MatX Fe = d.asDiagonal() * F * d.asDiagonal();
      EXPECT_LT((eso.ErrorMatrix(dm, g, 0) - Fe).cwiseAbs().maxCoeff(),
                1e-9 * (1.0 + Fe.cwiseAbs().maxCoeff()));
      clamped_steps += g.clamped > 0 ? 1 : 0;
      for (Eigen::Index k = 0; k < target.size(); ++k) EXPECT_LT(std::abs(target(k)), 1.0);
    }
    if (c.map == EigenMapping::kExact) {
      EXPECT_EQ(clamped_steps, 0);
    }
    // Euler: |s|max = 12.65 (dynamic) or 9.49 (static): clamp from T ~ 0.08-0.1 s on.
    if (c.map == EigenMapping::kEulerComplementary) {
      EXPECT_GT(clamped_steps, 0);
    }
  }
}

INSTANTIATE_TEST_SUITE_P(
    AllKinds, EsoProperty,
    ::testing::Values(
        Case{"static_zoh_exact", EsoKind::kStatic, Discretization::kZoh, EigenMapping::kExact},
        Case{"static_euler_euler", EsoKind::kStatic, Discretization::kEuler,
             EigenMapping::kEulerComplementary},
        Case{"static_zoh_euler", EsoKind::kStatic, Discretization::kZoh,
             EigenMapping::kEulerComplementary},
        Case{"dynamic_zoh_exact", EsoKind::kDynamic, Discretization::kZoh, EigenMapping::kExact},
        Case{"dynamic_euler_euler", EsoKind::kDynamic, Discretization::kEuler,
             EigenMapping::kEulerComplementary},
        Case{"dynamic_euler_exact", EsoKind::kDynamic, Discretization::kEuler,
             EigenMapping::kExact}),
    [](const ::testing::TestParamInfo<Case>& i) { return std::string(i.param.name); });

// The filtered estimate's defining property: x+ = x + M e (+ Mp p) with Phi M = L (Phi Mp =
// Lp), propagated open loop over T with the commands, is the predictor-form step over T with
// the same innovation, for both kinds, both discretisations, both chain models, T over four
// decades and arbitrary states.
TEST_P(EsoProperty, FilteredEstimatePropagatesToThePredictorStep) {
  const Case c = GetParam();
  // A generic model with a full (not triangular) Phi: the LU path.
  Eigen::MatrixXd A(3, 3), B(3, 1), C(1, 3);
  A << 0.0, 1.0, 0.0, -0.5, -0.5, 1.0, 0.0, 0.0, 0.0;  // complex modes: I + A T regular
  B << 0.0, 1.0, 0.0;
  C << 1.0, 0.0, 0.0;
  const EmbeddedModel generic =
      EmbeddedModel::FromMatrices(A, B, C, Eigen::MatrixXd::Identity(3, 3), C, 2);
  for (const EmbeddedModel& model : {MakeMassModel(50.0), MakeRotaryModel(0.01), generic}) {
    if (c.kind == EsoKind::kDynamic && !model.chain3) continue;
    EsoConfig cfg;
    cfg.kind = c.kind;
    cfg.discretization = c.disc;
    cfg.mapping.kind = c.map;
    cfg.eigenvalues_rad_s = c.kind == EsoKind::kStatic
                                ? ContinuousEigenvalues{-6.0, {-9.0, 3.0}, {-9.0, -3.0}}
                                : ContinuousEigenvalues{-5.0, -8.0, {-12.0, 4.0}, {-12.0, -4.0}};
    const Eso eso(model, cfg);
    const int n = model.n();
    int k = 0;
    for (double T : testing::LogSweep(1e-4, 1.0, 21)) {
      ++k;
      EsoGains g;
      eso.ComputeGains(T, 0, &g);
      ASSERT_TRUE(g.ok);
      DiscreteModel dm;
      Discretize(model, T, c.disc, &dm);
      EsoState s;
      s.x = VecX(n);
      for (int i = 0; i < n; ++i) s.x(i) = std::sin(1.0 + k + 3.0 * i) * (i == 2 ? 40.0 : 3.0);
      s.e = 0.7 * std::cos(2.0 * k);
      s.p = c.kind == EsoKind::kDynamic ? 0.3 * std::sin(5.0 * k) : 0.0;
      const VecX du = dm.Gamma * VecU::Constant(1, 12.5);
      VecX xf;
      ASSERT_TRUE(eso.Filter(dm, g, s, &xf)) << c.name << " T=" << T;
      VecX open = dm.Phi * xf + du;
      EsoState next = s;
      eso.Propagate(dm, g, du, &next);
      // Entries of order 1 and m/T^2: compare each in the scaled coordinates.
      const VecX S = model.scaling(T);
      const VecX d = (open - next.x).cwiseQuotient(S);
      const VecX ref = next.x.cwiseQuotient(S);
      EXPECT_LT(d.cwiseAbs().maxCoeff(), 1e-12 * (1.0 + ref.cwiseAbs().maxCoeff()))
          << c.name << " T=" << T;
      // No pending innovation: nothing to fold in.
      s.e = 0.0;
      s.p = 0.0;
      ASSERT_TRUE(eso.Filter(dm, g, s, &xf));
      EXPECT_EQ(xf, s.x);
    }
  }
}

// Loss-aware gains: up to T_c the paper's gains; beyond, gains placed for T with the
// eigenvalues mapped at T_c. Defining property (exact mapping): the error matrix over T has
// the eigenvalues requested at T_c (exp(s T_c) for the exact mapping), not those of T; and
// the correction is smaller than the paper's.
TEST(EsoLossAware, LongIntervalsKeepThePerStepEigenvaluesOfTc) {
  for (EsoKind kind : {EsoKind::kStatic, EsoKind::kDynamic}) {
    for (Discretization disc : {Discretization::kZoh, Discretization::kEuler}) {
      const EmbeddedModel model = MakeMassModel(50.0);
      EsoConfig cfg;
      cfg.kind = kind;
      cfg.discretization = disc;
      cfg.eigenvalues_rad_s = kind == EsoKind::kStatic ? ContinuousEigenvalues{-1.0, -2.0, -3.0}
                                                       : ContinuousEigenvalues{-1.0, -2.0, -3.0, -4.0};
      const Eso plain(model, cfg);
      cfg.gain_interval_max_s = 0.06;
      const Eso capped(model, cfg);
      EsoGains a, b, c;
      plain.ComputeGains(0.05, 0, &a);
      capped.ComputeGains(0.05, 0, &b);
      EXPECT_EQ(a.L, b.L);  // at or below T_c: the paper's gains
      EXPECT_EQ(a.Lp, b.Lp);
      for (const double T : {0.2, 1.0, 5.0}) {
        capped.ComputeGains(T, 0, &b);
        ASSERT_TRUE(b.ok) << T;
        EXPECT_EQ(b.T_s, T);
        DiscreteModel dm;
        Discretize(model, T, disc, &dm);
        // The eigenvalues the paper's design requests at T_c (its mapping of s at T_c).
        EsoGains at_tc;
        plain.ComputeGains(0.06, 0, &at_tc);
        const CVecX got = Eigenvalues(capped.ErrorMatrix(dm, b, 0));
        for (Eigen::Index k = 0; k < at_tc.gamma.size(); ++k) {
          const std::complex<double> want = 1.0 + at_tc.gamma(k);
          double best = 1e300;
          for (Eigen::Index i = 0; i < got.size(); ++i) best = std::min(best, std::abs(got(i) - want));
          EXPECT_LT(best, 1e-6) << "T = " << T << " s, lambda = " << want;
        }
        // Smaller per-sample correction than the paper's gains for T.
        plain.ComputeGains(T, 0, &c);
        const int k = kind == EsoKind::kStatic ? 0 : 1;
        EXPECT_LT(std::abs(b.L(k)), std::abs(c.L(k))) << T;
      }
    }
  }
  EsoConfig bad;
  bad.eigenvalues_rad_s = {-1.0, -1.0, -1.0};
  bad.gain_interval_max_s = -0.1;
  try {
    Eso e(MakeMassModel(50.0), bad);
    ADD_FAILURE() << "accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("eso.gain_interval_max_s = -0.1"), std::string::npos)
        << e.what();
  }
}

// gain_gap_min_s: intervals up to it keep the paper's gains even above T_c (one lost sample),
// longer ones get the loss-aware gains, bit for bit those of the rule without the gap.
TEST(EsoLossAware, GapMinimumKeepsThePapersGainsForShortGaps) {
  const EmbeddedModel model = MakeMassModel(50.0);
  EsoConfig cfg;
  cfg.eigenvalues_rad_s = {-1.0, -1.0, -1.0};
  const Eso plain(model, cfg);
  cfg.gain_interval_max_s = 0.04;
  const Eso capped(model, cfg);
  cfg.gain_gap_min_s = 0.1;
  const Eso gapped(model, cfg);
  EsoGains p, c, g;
  for (const double T : {0.04, 0.08, 0.1}) {  // up to the gap minimum: the paper's gains
    plain.ComputeGains(T, 0, &p);
    gapped.ComputeGains(T, 0, &g);
    EXPECT_EQ(p.L, g.L) << T;
  }
  cfg.gain_interval_max_s = 0.0;  // off: the gap minimum alone changes nothing
  const Eso gap_alone(model, cfg);
  gap_alone.ComputeGains(0.4, 0, &g);
  plain.ComputeGains(0.4, 0, &p);
  EXPECT_EQ(p.L, g.L);
  capped.ComputeGains(0.08, 0, &c);
  plain.ComputeGains(0.08, 0, &p);
  EXPECT_NE(c.L, p.L);  // without the gap minimum, one lost sample already changes them
  for (const double T : {0.12, 0.4, 5.0}) {  // beyond it: the loss-aware gains
    capped.ComputeGains(T, 0, &c);
    gapped.ComputeGains(T, 0, &g);
    plain.ComputeGains(T, 0, &p);
    EXPECT_EQ(c.L, g.L) << T;
    EXPECT_NE(p.L, g.L) << T;
  }
  struct Bad {
    double tc, gap;
    const char* says;
  };
  for (const Bad& b : {Bad{0.04, 0.02,
                           "eso.gain_gap_min_s = 0.02: must be 0 or >= "
                           "eso.gain_interval_max_s = 0.04"},
                       Bad{0.04, -1.0,
                           "eso.gain_gap_min_s = -1: must be 0 or >= "
                           "eso.gain_interval_max_s = 0.04"}}) {
    EsoConfig bad = cfg;
    bad.gain_interval_max_s = b.tc;
    bad.gain_gap_min_s = b.gap;
    try {
      Eso e(model, bad);
      ADD_FAILURE() << "accepted " << b.tc << " / " << b.gap;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(b.says), std::string::npos) << e.what();
    }
  }
}

// Phi singular (an Euler I + A T of a generic model with an eigenvalue -1/T): no M, refused.
TEST(EsoFilter, RefusesASingularPhi) {
  Eigen::MatrixXd A(2, 2), B(2, 1), C(1, 2), G = Eigen::MatrixXd::Identity(2, 2);
  A << -10.0, 1.0, 0.0, 0.0;
  B << 1.0, 0.0;
  C << 1.0, 0.0;
  const EmbeddedModel model = EmbeddedModel::FromMatrices(A, B, C, G, C, 1);
  EsoConfig cfg;
  cfg.discretization = Discretization::kEuler;
  cfg.eigenvalues_rad_s = {-2.0, -3.0};
  const Eso eso(model, cfg);
  EsoGains g;
  eso.ComputeGains(0.1, 0, &g);
  ASSERT_TRUE(g.ok);
  DiscreteModel dm;
  Discretize(model, 0.1, Discretization::kEuler, &dm);
  EsoState s;
  s.x = VecX::Constant(2, 1.0);
  s.e = 0.5;
  VecX x = VecX::Constant(2, 7.0);
  EXPECT_FALSE(eso.Filter(dm, g, s, &x));
  EXPECT_EQ(x, VecX::Constant(2, 7.0));
  Discretize(model, 0.05, Discretization::kEuler, &dm);  // I + A T regular again
  eso.ComputeGains(0.05, 0, &g);
  EXPECT_TRUE(eso.Filter(dm, g, s, &x));
}

// Eq. 27 as corrected in architecture.md: with Euler, the normalised gains satisfy
// beta = c3, l0 = c2, l1 = c0 / beta, m0 = c1 - beta l0 - l1, and the physical gains are
// g_omega = l0 / T, g_d = m l1 / T^2, g_p = m0 / T (disturbance in force units).
TEST(EsoDynamic, EulerGainsFollowTheCorrectedEq27) {
  const EmbeddedModel model = MakeMassModel(50.0);
  EsoConfig cfg;
  cfg.kind = EsoKind::kDynamic;
  cfg.discretization = Discretization::kEuler;
  cfg.mapping.kind = EigenMapping::kEulerComplementary;
  cfg.eigenvalues_rad_s = {-1.0, -2.0, -3.0, -4.0};
  const Eso eso(model, cfg);
  const double T = 0.1;  // gamma = -0.1, -0.2, -0.3, -0.4
  EsoGains g;
  eso.ComputeGains(T, 0, &g);
  // prod (gamma + 0.1k): c3 = 1.0, c2 = 0.35, c1 = 0.05, c0 = 0.0024 (by hand)
  const double beta = 1.0, l0 = 0.35, l1 = 0.0024, m0 = 0.05 - 0.35 - 0.0024;
  EXPECT_NEAR(g.beta, beta, 1e-14);
  EXPECT_NEAR(g.L(0), 0.0, 0.0);
  EXPECT_NEAR(g.L(1), l0 / T, 1e-12);
  EXPECT_NEAR(g.L(2), 50.0 * l1 / (T * T), 1e-10);
  EXPECT_NEAR(g.Lp(1), m0 / T, 1e-12);
}

TEST(EsoSetup, RejectsBadConfigurations) {
  EsoConfig cfg;
  cfg.kind = EsoKind::kDynamic;
  cfg.eigenvalues_rad_s = {-1.0, -2.0, -3.0};  // dynamic needs 4
  EXPECT_THROW(Eso(MakeMassModel(1.0), cfg), std::invalid_argument);
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(2, 2), B(2, 1), C(1, 2);
  A(0, 1) = 1;
  B << 1, 0;
  C << 1, 0;
  const EmbeddedModel two =
      EmbeddedModel::FromMatrices(A, B, C, Eigen::MatrixXd::Identity(2, 2), C, 1);
  cfg.eigenvalues_rad_s = {-1.0, -2.0, -3.0};
  try {
    Eso e(two, cfg);
    FAIL() << "dynamic ESO accepted a non-chain model";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("eso.kind = dynamic"), std::string::npos);
  }
}

}  // namespace
}  // namespace aemc::control
