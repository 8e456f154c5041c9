// Control law: eq. 18 solutions checked against the defining equation, K(T) eigenvalue
// property over four decades, saturation.
#include "aemc/control/control_law.h"

#include <gtest/gtest.h>

#include "test_util.h"

namespace aemc::control {
namespace {

using testing::EigenSetDistance;
using testing::ToC;

double Eq18Residual(const EmbeddedModel& m, const DisturbanceRejection& dr) {
  const MatX lhs = m.Hc() + dr.Q * m.Ad();
  const MatX rhs = m.Ac() * dr.Q + m.Bc() * dr.M;
  const MatX fq = m.Fc() * dr.Q;
  return std::max((lhs - rhs).cwiseAbs().maxCoeff(), fq.cwiseAbs().maxCoeff());
}

// Matched disturbance (it enters where the command does): Q = 0 and M = 1 exactly, since
// H_c = B_c (architecture.md section 5).
TEST(Eq18, MatchedMassAndRotaryGiveQZeroMOne) {
  for (const EmbeddedModel& m : {MakeMassModel(50.0), MakeRotaryModel(0.01)}) {
    const DisturbanceRejection dr = SolveDisturbanceRejection(m);
    EXPECT_LT(dr.Q.cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_NEAR(dr.M(0, 0), 1.0, 1e-12);
    EXPECT_LT(Eq18Residual(m, dr), 1e-12);
  }
}

// Non-matched: the disturbance drives the position rate directly (dp = v + d). By hand
// Q = [0; 1], M = 0; checked against the defining equation, not just the numbers.
TEST(Eq18, NonMatchedDisturbanceSatisfiesTheDefiningEquation) {
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(3, 3), B = Eigen::MatrixXd::Zero(3, 1),
                  C = Eigen::MatrixXd::Zero(1, 3);
  A(0, 1) = 1;
  A(0, 2) = 1;
  B(1, 0) = 0.5;
  C(0, 0) = 1;
  const EmbeddedModel m =
      EmbeddedModel::FromMatrices(A, B, C, Eigen::MatrixXd::Identity(3, 3), C, 2);
  const DisturbanceRejection dr = SolveDisturbanceRejection(m);
  EXPECT_LT(Eq18Residual(m, dr), 1e-12);
  EXPECT_NEAR(dr.Q(0, 0), 0.0, 1e-12);
  EXPECT_NEAR(dr.Q(1, 0), 1.0, 1e-12);
  EXPECT_NEAR(dr.M(0, 0), 0.0, 1e-12);
  // And a disturbance with its own dynamics (A_d = -0.5): residual still zero.
  A(2, 2) = -0.5;
  const EmbeddedModel m2 =
      EmbeddedModel::FromMatrices(A, B, C, Eigen::MatrixXd::Identity(3, 3), C, 2);
  EXPECT_LT(Eq18Residual(m2, SolveDisturbanceRejection(m2)), 1e-12);
}

TEST(Eq18, UnrejectableDisturbanceThrows) {
  // Disturbance on an uncontrollable, measured state: no Q, M can cancel it.
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(3, 3), B = Eigen::MatrixXd::Zero(3, 1),
                  C = Eigen::MatrixXd::Zero(1, 3), F = Eigen::MatrixXd::Zero(1, 3);
  A(0, 2) = 1;  // d drives state 0
  B(1, 0) = 1;  // u drives state 1 only, no coupling
  C(0, 0) = 1;
  F(0, 0) = 1;
  const EmbeddedModel m =
      EmbeddedModel::FromMatrices(A, B, C, Eigen::MatrixXd::Identity(3, 3), F, 2);
  EXPECT_THROW(SolveDisturbanceRejection(m), std::invalid_argument);
}

struct LawCase {
  Discretization disc;
  EigenMapping map;
};

class LawProperty : public ::testing::TestWithParam<LawCase> {};

TEST_P(LawProperty, EigenvaluesOfAcMinusBcKEqualMappedTargets) {
  for (const EmbeddedModel& model : {MakeMassModel(50.0), MakeRotaryModel(0.01)}) {
    ControlLawConfig cfg;
    cfg.discretization = GetParam().disc;
    cfg.mapping.kind = GetParam().map;
    cfg.eigenvalues_rad_s = {{-2.0, 1.5}, {-2.0, -1.5}};
    const ControlLaw law(model, cfg);
    for (double T : testing::LogSweep(1e-4, 1.0, 41)) {
      ControlGains g;
      law.ComputeGains(T, &g);
      ASSERT_TRUE(g.ok);
      DiscreteModel dm;
      Discretize(model, T, cfg.discretization, &dm);
      const MatX cl = dm.Phi.topLeftCorner(2, 2) - dm.Gamma.topRows(2) * g.K;
      CVecX target;
      MapEigenvalues(ToC(cfg.eigenvalues_rad_s), T, cfg.mapping, &target);
      target.array() += 1.0;
      EXPECT_LT(EigenSetDistance(Eigenvalues(cl), target), 1e-9) << "T=" << T;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Both, LawProperty,
                         ::testing::Values(LawCase{Discretization::kZoh, EigenMapping::kExact},
                                           LawCase{Discretization::kEuler,
                                                   EigenMapping::kEulerComplementary},
                                           LawCase{Discretization::kZoh,
                                                   EigenMapping::kEulerComplementary}));

TEST(ControlLaw, CommandIsEq15AndSaturates) {
  const EmbeddedModel model = MakeMassModel(50.0);
  ControlLawConfig cfg;
  cfg.eigenvalues_rad_s = {-1.0, -2.0};
  cfg.u_min = VecU::Constant(1, -100.0);
  cfg.u_max = VecU::Constant(1, 100.0);
  const ControlLaw law(model, cfg);
  ControlGains g;
  law.ComputeGains(0.04, &g);
  VecX x(3), xr(3);
  x << 0.1, -0.2, 7.0;
  xr << 0.3, 0.0, 0.0;
  VecU ur = VecU::Constant(1, 2.0), u;
  EXPECT_FALSE(law.Command(g, x, xr, ur, &u));
  // u = u_ref + K (x_ref - x_c) - M d with Q = 0, M = 1
  EXPECT_NEAR(u(0), 2.0 + g.K(0) * 0.2 + g.K(1) * 0.2 - 7.0, 1e-12);
  xr(0) = 1e6;
  EXPECT_TRUE(law.Command(g, x, xr, ur, &u));
  EXPECT_EQ(u(0), 100.0);
}

TEST(ControlLaw, SetupErrorsNameTheValues) {
  const EmbeddedModel model = MakeMassModel(50.0);
  ControlLawConfig cfg;
  cfg.eigenvalues_rad_s = {-1.0, -2.0};
  cfg.u_min = VecU::Constant(1, 5.0);
  cfg.u_max = VecU::Constant(1, -5.0);
  try {
    ControlLaw law(model, cfg);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("u_min[0] = 5 > u_max[0] = -5"), std::string::npos);
  }
  cfg.u_min = VecU();
  cfg.u_max = VecU();
  cfg.eigenvalues_rad_s = {-1.0};
  EXPECT_THROW(ControlLaw(model, cfg), std::invalid_argument);
}

}  // namespace
}  // namespace aemc::control
