// Pole placement and eigenvalue mapping: reference numbers from other tools, analytic cases,
// and the defining property eig(Phi - b K) = requested.
#include "aemc/control/poles.h"

#include <gtest/gtest.h>

#include <cmath>

#include "test_util.h"

namespace aemc::control {
namespace {

using testing::EigenSetDistance;
using testing::ToC;

constexpr double kGainTol = 1e-12;  // closed-form cases, double round-off only

// Discrete double integrator A = [[1,1],[0,1]], B = [0.5; 1]; poles 0.78 +- 0.18j.
// Reference: Matlab place(A,B,[0.78+0.18i 0.78-0.18i]) = [0.0808 0.3996] (4 digits); exact by
// matching trace 1.56 and det 0.6408: 0.5 k1 + k2 = 0.44, 0.5 k1 - k2 = -0.3592.
TEST(Poles, DiscreteDoubleIntegratorMatchesMatlabPlace) {
  MatX A(2, 2);
  A << 1, 1, 0, 1;
  VecX b(2);
  b << 0.5, 1;
  const CVecX lam = ToC({{0.78, 0.18}, {0.78, -0.18}});
  CVecX gamma = lam;
  gamma.array() -= 1.0;
  RowVecX K;
  ASSERT_TRUE(PlaceStateFeedback(A - MatX::Identity(2, 2), b, gamma, &K));
  EXPECT_NEAR(K(0), 0.0808, 5e-5);
  EXPECT_NEAR(K(1), 0.3996, 5e-5);
  EXPECT_NEAR(K(0), 0.0808, kGainTol);
  EXPECT_NEAR(K(1), 0.3996, kGainTol);
  const MatX cl = A - b * K;
  EXPECT_LT(EigenSetDistance(Eigenvalues(cl), lam), 1e-12);
}

// Continuous A = [[0,1],[100,0]], B = [0;1], poles -20 +- 10j: s^2 + 40 s + 500 against
// s^2 + k2 s + (k1 - 100) gives K = [600, 40] (analytic; also python-control place()).
// In complementary form with N = A and gamma = s the formula is continuous Ackermann.
TEST(Poles, ContinuousUnstablePlantAnalytic) {
  MatX A(2, 2);
  A << 0, 1, 100, 0;
  VecX b(2);
  b << 0, 1;
  RowVecX K;
  ASSERT_TRUE(PlaceStateFeedback(A, b, ToC({{-20, 10}, {-20, -10}}), &K));
  EXPECT_NEAR(K(0), 600.0, 1e-9);
  EXPECT_NEAR(K(1), 40.0, 1e-12);
}

// Repeated pole: discrete double integrator, both poles at 0.5. Trace 1 and det 0.25 give
// 0.5 k1 + k2 = 1 and 0.5 k1 - k2 = -0.75, so K = [0.25, 0.875] (analytic).
TEST(Poles, RepeatedPoleAnalytic) {
  MatX N(2, 2);
  N << 0, 1, 0, 0;
  VecX b(2);
  b << 0.5, 1;
  RowVecX K;
  ASSERT_TRUE(PlaceStateFeedback(N, b, ToC({-0.5, -0.5}), &K));
  EXPECT_NEAR(K(0), 0.25, kGainTol);
  EXPECT_NEAR(K(1), 0.875, kGainTol);
  // Defining property: (A - bK - 0.5 I)^2 = 0 (double root at 0.5).
  const MatX cl = N + MatX::Identity(2, 2) - b * K;
  const MatX r = (cl - 0.5 * MatX::Identity(2, 2)) * (cl - 0.5 * MatX::Identity(2, 2));
  EXPECT_LT(r.cwiseAbs().maxCoeff(), 1e-14);
}

TEST(Poles, ObserverIsDualOfStateFeedback) {
  MatX N(3, 3);
  N << 0, 0.1, 0.005, 0, 0, 0.1, 0, 0, 0;
  RowVecX c(3);
  c << 1, 0, 0;
  const CVecX gamma = ToC({-0.2, {-0.3, 0.1}, {-0.3, -0.1}});
  VecX L;
  ASSERT_TRUE(PlaceObserver(N, c, gamma, &L));
  CVecX lam = gamma;
  lam.array() += 1.0;
  EXPECT_LT(EigenSetDistance(Eigenvalues(N + MatX::Identity(3, 3) - L * c), lam), 1e-12);
}

TEST(Poles, UncontrollablePairIsReported) {
  MatX N(2, 2);
  N << 0, 0, 0, 0;
  VecX b(2);
  b << 1, 0;
  RowVecX K(2);
  K << 7, 7;
  EXPECT_FALSE(PlaceStateFeedback(N, b, ToC({-0.5, -0.4}), &K));
  EXPECT_EQ(K(0), 7);  // untouched
}

TEST(Poles, MonicFromRootsAnalytic) {
  // (x+1)(x+2)(x+3) = x^3 + 6x^2 + 11x + 6
  const VecX c = MonicFromRoots(ToC({-1, -2, -3}));
  EXPECT_DOUBLE_EQ(c(0), 6);
  EXPECT_DOUBLE_EQ(c(1), 11);
  EXPECT_DOUBLE_EQ(c(2), 6);
  // (x - (1+2j))(x - (1-2j)) = x^2 - 2x + 5
  const VecX d = MonicFromRoots(ToC({{1, 2}, {1, -2}}));
  EXPECT_DOUBLE_EQ(d(0), 5);
  EXPECT_DOUBLE_EQ(d(1), -2);
}

// Exact mapping: lambda = exp(s T) (definition), for T over four decades.
TEST(Mapping, ExactIsExponential) {
  const CVecX s = ToC({-3.0, {-5.0, 4.0}, {-5.0, -4.0}});
  EigenMapConfig map;
  map.kind = EigenMapping::kExact;
  for (double T : testing::LogSweep(1e-4, 1.0, 25)) {
    CVecX g;
    EXPECT_EQ(MapEigenvalues(s, T, map, &g), 0);
    for (Eigen::Index k = 0; k < s.size(); ++k) {
      const std::complex<double> expect = std::exp(s(k) * T) - 1.0;
      EXPECT_LT(std::abs(g(k) - expect), 1e-15 + 1e-12 * std::abs(expect)) << "T=" << T;
    }
  }
}

// Euler mapping gamma = s T until |s| T exceeds gamma_max, where it is held at gamma_max along
// the direction of s: the clamp engages exactly at T = gamma_max / |s|.
TEST(Mapping, EulerClampEngagesExactlyAtTheLimit) {
  EigenMapConfig map;
  map.kind = EigenMapping::kEulerComplementary;
  map.gamma_max = 1.0;
  const std::complex<double> s0(-30.0, 40.0);  // |s| = 50, zeta = 0.6 > gamma_max / 2
  const CVecX s = ToC({s0, std::conj(s0), -10.0});
  for (double T : testing::LogSweep(1e-4, 1.0, 41)) {
    CVecX g;
    const int clamped = MapEigenvalues(s, T, map, &g);
    const int expect = (50.0 * T > 1.0 ? 2 : 0) + (10.0 * T > 1.0 ? 1 : 0);
    EXPECT_EQ(clamped, expect) << "T=" << T;
    for (Eigen::Index k = 0; k < 3; ++k) {
      EXPECT_LE(std::abs(g(k)), map.gamma_max + 1e-15);
      EXPECT_LT(std::abs(1.0 + g(k)), 1.0) << "discrete pole outside the unit circle";
      EXPECT_NEAR(std::arg(g(k)), std::arg(s(k)), 1e-12);
    }
  }
  CVecX g;
  EXPECT_EQ(MapEigenvalues(s, 0.02 - 1e-9, map, &g), 0);   // |s| T just below 1
  EXPECT_EQ(MapEigenvalues(s, 0.02 + 1e-9, map, &g), 2);   // just above
}

TEST(Mapping, ValidationNamesTheFieldAndValue) {
  EigenMapConfig euler;
  euler.kind = EigenMapping::kEulerComplementary;
  auto msg = [&](const ContinuousEigenvalues& s, int n, const EigenMapConfig& m) {
    try {
      ValidateEigenvalues(s, n, m, "eso.eigenvalues_rad_s");
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_NE(msg({-1.0, -2.0}, 3, euler).find("expected 3"), std::string::npos);
  EXPECT_NE(msg({1.0}, 1, euler).find("negative real part"), std::string::npos);
  EXPECT_NE(msg({{-1.0, 1.0}}, 1, euler).find("conjugate"), std::string::npos);
  // zeta = 0.1: clamped Euler pole would leave the unit circle
  EXPECT_NE(msg({{-1.0, 9.95}, {-1.0, -9.95}}, 2, euler).find("gamma_max"), std::string::npos);
  EXPECT_NE(msg({{-1.0, 9.95}, {-1.0, -9.95}}, 2, euler).find("eso.eigenvalues_rad_s"),
            std::string::npos);
  EigenMapConfig exact;
  EXPECT_EQ(msg({{-1.0, 9.95}, {-1.0, -9.95}}, 2, exact), "");
  EXPECT_NE(msg({std::nan("")}, 1, exact).find("not finite"), std::string::npos);
}

}  // namespace
}  // namespace aemc::control
