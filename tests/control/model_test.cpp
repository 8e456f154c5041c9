// Embedded model factories, dimension checks and discretisation against analytic answers.
#include "aemc/control/discretize.h"
#include "aemc/control/model.h"

#include <gtest/gtest.h>

#include <unsupported/Eigen/MatrixFunctions>

#include "test_util.h"

namespace aemc::control {
namespace {

std::string ThrowMessage(const std::function<void()>& f) {
  try {
    f();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(Model, MassFactoryBlocks) {
  const EmbeddedModel m = MakeMassModel(50.0);
  EXPECT_EQ(m.nc, 2);
  EXPECT_EQ(m.nd, 1);
  EXPECT_EQ(m.nu, 1);
  EXPECT_TRUE(m.nilpotent);
  EXPECT_TRUE(m.chain3);
  EXPECT_DOUBLE_EQ(m.Bc()(1, 0), 1.0 / 50.0);
  EXPECT_DOUBLE_EQ(m.Hc()(1, 0), 1.0 / 50.0);  // matched: disturbance in force units
  EXPECT_DOUBLE_EQ(m.Ad()(0, 0), 0.0);
}

TEST(Model, BadParametersNameTheField) {
  EXPECT_NE(ThrowMessage([] { MakeMassModel(-1.0); }).find("mass_kg = -1"), std::string::npos);
  EXPECT_NE(ThrowMessage([] { MakeRotaryModel(0.0); }).find("inertia_kg_m2 = 0"),
            std::string::npos);
  EXPECT_NE(ThrowMessage([] { MakeMassModel(std::nan("")); }).find("mass_kg"), std::string::npos);
}

TEST(Model, FromMatricesChecksDimensionsAndStructure) {
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(3, 3), B = Eigen::MatrixXd::Zero(3, 1),
                  C = Eigen::MatrixXd::Zero(1, 3), G = Eigen::MatrixXd::Identity(3, 3);
  A(0, 1) = 1;
  A(1, 2) = 1;
  B(1, 0) = 1;
  C(0, 0) = 1;
  EXPECT_NO_THROW(EmbeddedModel::FromMatrices(A, B, C, G, C, 2));
  EXPECT_NE(ThrowMessage([&] { EmbeddedModel::FromMatrices(A, B, C.leftCols(2), G, C, 2); })
                .find("C is 1x2, expected 1x3"),
            std::string::npos);
  Eigen::MatrixXd Bbad = B;
  Bbad(2, 0) = 1;
  EXPECT_NE(ThrowMessage([&] { EmbeddedModel::FromMatrices(A, Bbad, C, G, C, 2); }).find("B_d"),
            std::string::npos);
  Eigen::MatrixXd Abad = A;
  Abad(2, 0) = 0.5;
  EXPECT_NE(ThrowMessage([&] { EmbeddedModel::FromMatrices(Abad, B, C, G, C, 2); })
                .find("(0,0) = 0.5"),
            std::string::npos);
  EXPECT_NE(ThrowMessage([&] { EmbeddedModel::FromMatrices(A, B, C, G, C, 4); }).find("nc = 4"),
            std::string::npos);
  Eigen::MatrixXd Anan = A;
  Anan(0, 0) = std::nan("");
  EXPECT_NE(ThrowMessage([&] { EmbeddedModel::FromMatrices(Anan, B, C, G, C, 2); })
                .find("non-finite"),
            std::string::npos);
}

// ZOH of the mass chain: analytic Phi = [[1,T,T^2/2m],[0,1,T/m],[0,0,1]], Gamma = [T^2/2m; T/m; 0].
TEST(Discretize, ZohChainIsAnalytic) {
  const EmbeddedModel m = MakeMassModel(50.0);
  for (double T : testing::LogSweep(1e-4, 1.0, 9)) {
    DiscreteModel dm;
    Discretize(m, T, Discretization::kZoh, &dm);
    MatX Phi(3, 3);
    Phi << 1, T, T * T / 100.0, 0, 1, T / 50.0, 0, 0, 1;
    EXPECT_LT((dm.Phi - Phi).cwiseAbs().maxCoeff(), 1e-15);
    EXPECT_NEAR(dm.Gamma(0, 0), T * T / 100.0, 1e-18);
    EXPECT_NEAR(dm.Gamma(1, 0), T / 50.0, 1e-18);
    EXPECT_EQ(dm.Gamma(2, 0), 0.0);
    EXPECT_LT((dm.N - (Phi - MatX::Identity(3, 3))).cwiseAbs().maxCoeff(), 1e-18);
  }
}

TEST(Discretize, EulerIsEq3) {
  const EmbeddedModel m = MakeRotaryModel(0.01);
  DiscreteModel dm;
  Discretize(m, 0.02, Discretization::kEuler, &dm);
  EXPECT_LT((dm.N - 0.02 * m.A).cwiseAbs().maxCoeff(), 1e-16);
  EXPECT_LT((dm.Gamma - 0.02 * m.B).cwiseAbs().maxCoeff(), 1e-16);
}

// Non-nilpotent model: the augmented-exponential path against Eigen's exp of A T directly and
// the defining integral Gamma = A^{-1}(Phi - I) B for invertible A.
TEST(Discretize, ZohGenericMatchesMatrixExponential) {
  Eigen::MatrixXd A(3, 3);
  A << -1, 2, 0, -3, -0.5, 1, 0, 0, -0.2;
  Eigen::MatrixXd B(3, 1);
  B << 0, 1, 0;
  Eigen::MatrixXd C(1, 3);
  C << 1, 0, 0;
  const EmbeddedModel m =
      EmbeddedModel::FromMatrices(A, B, C, Eigen::MatrixXd::Identity(3, 3), C, 2);
  EXPECT_FALSE(m.nilpotent);
  const double T = 0.3;
  DiscreteModel dm;
  Discretize(m, T, Discretization::kZoh, &dm);
  const Eigen::MatrixXd Phi = (A * T).exp();
  EXPECT_LT((Eigen::MatrixXd(dm.Phi) - Phi).cwiseAbs().maxCoeff(), 1e-13);
  const Eigen::MatrixXd Gamma = A.inverse() * (Phi - Eigen::MatrixXd::Identity(3, 3)) * B;
  EXPECT_LT((Eigen::MatrixXd(dm.Gamma) - Gamma).cwiseAbs().maxCoeff(), 1e-13);
}

}  // namespace
}  // namespace aemc::control
