// Generic (`matrices`) models: placement over the whole accepted interval range (1 us to 5 s)
// for a badly scaled 4-state model, construction-time refusal of uncontrollable and
// unobservable pairs, and a first-ever placement failure in the unit (issue 10 item 6).
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "aemc/control/control_law.h"
#include "aemc/control/controller_unit.h"
#include "aemc/control/eso.h"
#include "test_util.h"

namespace aemc::control {

using testing::Meas;
namespace {

using testing::ToC;

// DC motor driving a large inertia, states in mixed units: theta [rad], omega [rad/s],
// armature current i [mA], load torque disturbance d [N m]; command: voltage [V].
//   J domega = kt i + d,  L di = u - R i - ke omega  (i in A inside the physics).
// Electrical pole R/L = 2000 rad/s against a mechanical integrator chain. Unscaled, the ESO's
// placement was refused for T <= 1e-4 s and the control law's at 1e-6 s.
EmbeddedModel MotorModel() {
  const double J = 1.0, kt = 0.05, ke = 0.05, R = 2.0, L = 1e-3, mA = 1000.0;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(4, 4), B = Eigen::MatrixXd::Zero(4, 1),
                  C = Eigen::MatrixXd::Zero(1, 4);
  A(0, 1) = 1.0;
  A(1, 2) = kt / (mA * J);
  A(1, 3) = 1.0 / J;
  A(2, 1) = -mA * ke / L;
  A(2, 2) = -R / L;
  B(2, 0) = mA / L;
  C(0, 0) = 1.0;
  return EmbeddedModel::FromMatrices(A, B, C, Eigen::MatrixXd::Identity(4, 4), C, 3);
}

// Osborne balancing (power-of-two diagonal similarity) of the matrix handed to the
// eigen-solver: the eigenvalues are those of m itself, but its entries span many decades at
// short T and the solver's round-off would otherwise be relative to the largest. This is the
// test's own balancing, independent of the scaling the placement uses.
MatX Balanced(MatX m) {
  const Eigen::Index n = m.rows();
  for (int sweep = 0; sweep < 100; ++sweep) {
    bool changed = false;
    for (Eigen::Index i = 0; i < n; ++i) {
      double c = 0.0, r = 0.0;
      for (Eigen::Index j = 0; j < n; ++j) {
        if (j == i) continue;
        c += std::abs(m(j, i));
        r += std::abs(m(i, j));
      }
      if (c == 0.0 || r == 0.0) continue;
      int e = 0;
      std::frexp(std::sqrt(r / c), &e);
      if (std::abs(e) <= 1) continue;
      const double f = std::ldexp(1.0, e);
      m.col(i) *= f;
      m.row(i) /= f;
      changed = true;
    }
    if (!changed) break;
  }
  return m;
}

// Worst over the requested complementary eigenvalues gamma_k = lambda_k - 1 (matched as sets
// to the achieved ones) of |gamma_achieved - gamma_k| / (kappa_k |gamma_k|): the relative
// error, divided by the eigenvalue's condition number kappa_k = |x_k| |y_k| / |y_k^H x_k|
// (how much a relative perturbation of the matrix moves that eigenvalue). At long intervals
// the closed loop of this stiff model is strongly non-normal (kappa up to ~1e8): the raw
// relative error reaches 1e-4 (ZOH) there whether or not the placement scales, while the
// kappa-normalised one stays ~1e-11 over the whole range. `Ng` is the unscaled closed-loop
// matrix minus I (Phi - Gamma K - I or Phi - L c - I, formed from N = Phi - I).
// `raw` (if given) gets the plain worst relative error.
double WorstRelativeError(const MatX& Ng, const CVecX& gamma, double* raw = nullptr) {
  const Eigen::EigenSolver<MatX> es(Balanced(Ng));
  const CVecX achieved = es.eigenvalues();
  const Eigen::MatrixXcd X = es.eigenvectors();
  const Eigen::MatrixXcd Y = X.inverse();  // rows: left eigenvectors, y_k^H x_k = 1
  std::vector<bool> used(static_cast<std::size_t>(achieved.size()), false);
  double worst = 0.0;
  for (Eigen::Index i = 0; i < gamma.size(); ++i) {
    double best = 1e300;
    Eigen::Index bj = -1;
    for (Eigen::Index j = 0; j < achieved.size(); ++j) {
      const double kappa = X.col(j).norm() * Y.row(j).norm();
      const double d = std::abs(achieved(j) - gamma(i)) / (kappa * std::abs(gamma(i)));
      if (!used[static_cast<std::size_t>(j)] && d < best) {
        best = d;
        bj = j;
      }
    }
    if (bj < 0) return 1e300;
    used[static_cast<std::size_t>(bj)] = true;
    worst = std::max(worst, best);
    if (raw != nullptr) {
      *raw = std::max(i == 0 ? 0.0 : *raw, std::abs(achieved(bj) - gamma(i)) / std::abs(gamma(i)));
    }
  }
  return worst;
}

// Up to T = 0.1 s (where the unscaled placement was refused, and beyond) the plain relative
// error is also small: measured worst 6e-8 (ESO, Euler).
constexpr double kRawRelTol = 1e-6;
// Measured worst 8.5e-12 (ESO, ZOH, T ~ 1 s); the law's worst 1e-12 and below.
constexpr double kRelTol = 1e-9;

class MotorPlacement : public ::testing::TestWithParam<Discretization> {};

// The defining property of the ESO gains: eig(Phi - L c) of the *unscaled* pair equals the
// requested 1 + gamma, for T on a log grid from 1 us to 5 s.
TEST_P(MotorPlacement, EsoErrorMatrixHasTheRequestedEigenvalues) {
  const EmbeddedModel model = MotorModel();
  EsoConfig cfg;
  cfg.discretization = GetParam();
  cfg.eigenvalues_rad_s = {-5.0, -8.0, {-12.0, 4.0}, {-12.0, -4.0}};
  const Eso eso(model, cfg);
  double worst = 0.0;
  for (double T : testing::LogSweep(1e-6, 5.0, 46)) {
    EsoGains g;
    eso.ComputeGains(T, 0, &g);
    ASSERT_TRUE(g.ok) << "T=" << T;
    DiscreteModel dm;
    Discretize(model, T, cfg.discretization, &dm);
    double raw = 0.0;
    const double err = WorstRelativeError(dm.N - g.L * model.C.row(0), g.gamma, &raw);
    EXPECT_LT(err, kRelTol) << "T=" << T;
    if (T <= 0.1) {
      EXPECT_LT(raw, kRawRelTol) << "T=" << T;
    }
    worst = std::max(worst, err);
  }
  RecordProperty("worst_relative_error", std::to_string(worst));
}

// The same for the control law: eig(Phi_c - Gamma_c K) of the unscaled pair.
TEST_P(MotorPlacement, ControlClosedLoopHasTheRequestedEigenvalues) {
  const EmbeddedModel model = MotorModel();
  ControlLawConfig cfg;
  cfg.discretization = GetParam();
  cfg.eigenvalues_rad_s = {-2.0, {-3.0, 1.0}, {-3.0, -1.0}};
  const ControlLaw law(model, cfg);
  double worst = 0.0;
  for (double T : testing::LogSweep(1e-6, 5.0, 46)) {
    ControlGains g;
    law.ComputeGains(T, &g);
    ASSERT_TRUE(g.ok) << "T=" << T;
    DiscreteModel dm;
    Discretize(model, T, cfg.discretization, &dm);
    const MatX Ng = dm.N.topLeftCorner(3, 3) - dm.Gamma.topRows(3) * g.K;
    double raw = 0.0;
    const double err = WorstRelativeError(Ng, g.gamma, &raw);
    EXPECT_LT(err, kRelTol) << "T=" << T;
    if (T <= 0.1) {
      EXPECT_LT(raw, kRawRelTol) << "T=" << T;
    }
    worst = std::max(worst, err);
  }
  RecordProperty("worst_relative_error", std::to_string(worst));
}

INSTANTIATE_TEST_SUITE_P(Disc, MotorPlacement,
                         ::testing::Values(Discretization::kZoh, Discretization::kEuler),
                         [](const auto& i) {
                           return i.param == Discretization::kZoh ? "Zoh" : "Euler";
                         });

// Two masses and a stiff spring (k = 1e4 N/m, 1 kg and 0.1 kg), force on the first, the
// second's position measured, force disturbance on the first: 5 states.
EmbeddedModel TwoMassModel() {
  const double m1 = 1.0, m2 = 0.1, k = 1e4, c = 1.0;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(5, 5), B = Eigen::MatrixXd::Zero(5, 1),
                  C = Eigen::MatrixXd::Zero(1, 5);
  A(0, 1) = 1.0;
  A(1, 0) = -k / m1;
  A(1, 1) = -c / m1;
  A(1, 2) = k / m1;
  A(1, 3) = c / m1;
  A(1, 4) = 1.0 / m1;
  A(2, 3) = 1.0;
  A(3, 0) = k / m2;
  A(3, 1) = c / m2;
  A(3, 2) = -k / m2;
  A(3, 3) = -c / m2;
  B(1, 0) = 1.0 / m1;
  C(0, 2) = 1.0;
  return EmbeddedModel::FromMatrices(A, B, C, Eigen::MatrixXd::Identity(5, 5), C, 4);
}

// The scaled placement never refuses an interval the unscaled one (main's) accepts, and
// accepts the short ones it refused. Measured over the 46 intervals, ESO + law, before/now:
// motor ZOH 26/0, Euler 39/0; two-mass ZOH 13/2 (ESO and law at T = 5 s, refused by both:
// the spring modes have decayed by e^-27 over the interval), Euler 11/0.
TEST(GenericModel, ScaledPlacementAcceptsWhereverUnscaledDoes) {
  for (const EmbeddedModel& model : {MotorModel(), TwoMassModel()}) {
    const int n = model.n(), nc = model.nc;
    EsoConfig ecfg;
    ControlLawConfig lcfg;
    for (int k = 0; k < n; ++k) ecfg.eigenvalues_rad_s.push_back(-20.0 - 10.0 * k);
    for (int k = 0; k < nc; ++k) lcfg.eigenvalues_rad_s.push_back(-2.0 - 1.0 * k);
    for (Discretization disc : {Discretization::kZoh, Discretization::kEuler}) {
      ecfg.discretization = lcfg.discretization = disc;
      const Eso eso(model, ecfg);
      const ControlLaw law(model, lcfg);
      int refused_before = 0, refused_now = 0;
      for (double T : testing::LogSweep(1e-6, 5.0, 46)) {
        DiscreteModel dm;
        Discretize(model, T, disc, &dm);
        const bool eso_before =
            PlacementPivotRatio(dm.N.transpose(), model.C.row(0).transpose()) > kMinPivotRatio;
        const bool law_before = PlacementPivotRatio(dm.N.topLeftCorner(nc, nc),
                                                    dm.Gamma.topRows(nc).col(0)) > kMinPivotRatio;
        EsoGains g;
        eso.ComputeGains(T, 0, &g);
        ControlGains kg;
        law.ComputeGains(T, &kg);
        EXPECT_TRUE(g.ok || !eso_before) << "T=" << T;
        EXPECT_TRUE(kg.ok || !law_before) << "T=" << T;
        if (T <= 1e-3) {
          EXPECT_TRUE(g.ok) << "T=" << T;
          EXPECT_TRUE(kg.ok) << "T=" << T;
        }
        refused_before += (eso_before ? 0 : 1) + (law_before ? 0 : 1);
        refused_now += (g.ok ? 0 : 1) + (kg.ok ? 0 : 1);
      }
      EXPECT_GT(refused_before, 0);
      EXPECT_LT(refused_now, refused_before);
    }
  }
}

// Construction refuses a pair that no interval can place, naming the matrix.
TEST(GenericModel, UncontrollableOrUnobservablePairIsRefusedAtConstruction) {
  auto message = [](auto&& f) {
    try {
      f();
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  const EmbeddedModel motor = MotorModel();
  ControlLawConfig law;
  law.eigenvalues_rad_s = {-2.0, -3.0, -4.0};
  EsoConfig eso;
  eso.eigenvalues_rad_s = {-5.0, -6.0, -7.0, -8.0};
  EXPECT_NO_THROW(ControlLaw(motor, law));
  EXPECT_NO_THROW(Eso(motor, eso));
  // The current no longer drives the shaft, nor the shaft the current: theta and omega are not
  // reached from B, the current is seen by no row of C.
  Eigen::MatrixXd A = motor.A, B = motor.B, C = motor.C;
  A(1, 2) = 0.0;
  A(2, 1) = 0.0;
  const EmbeddedModel cut =
      EmbeddedModel::FromMatrices(A, B, C, Eigen::MatrixXd::Identity(4, 4), C, 3);
  EXPECT_NE(message([&] { ControlLaw(cut, law); }).find("(A_c, B_c) is not controllable"),
            std::string::npos);
  EXPECT_NE(message([&] { Eso(cut, eso); }).find("(A, C) is not observable"), std::string::npos);
  // Numerically, not structurally: two identical decoupled integrators driven by one input.
  Eigen::MatrixXd A2 = Eigen::MatrixXd::Zero(3, 3), B2(3, 1), C2(1, 3);
  A2(0, 2) = 1.0;
  B2 << 1.0, 1.0, 0.0;
  C2 << 1.0, 1.0, 0.0;
  const EmbeddedModel twin =
      EmbeddedModel::FromMatrices(A2, B2, C2, Eigen::MatrixXd::Identity(3, 3), C2, 2);
  ControlLawConfig law2;
  law2.eigenvalues_rad_s = {-2.0, -3.0};
  EsoConfig eso2;
  eso2.eigenvalues_rad_s = {-5.0, -6.0, -7.0};
  EXPECT_NE(message([&] { ControlLaw(twin, law2); }).find("not controllable"), std::string::npos);
  EXPECT_NE(message([&] { Eso(twin, eso2); }).find("not observable"), std::string::npos);
}

// Undamped oscillator (omega = pi rad/s) with a matched force disturbance: over T = 1 s,
// omega T = pi and the sampled pair loses both observability and controllability (the rate
// no longer shows in the sampled position, nor is it steered), so the very first placement of
// a unit whose first interval is 1 s fails. Construction accepts the model (it is fine at
// every other interval).
ControllerConfig OscillatorConfig() {
  const double w = M_PI;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(3, 3), B = Eigen::MatrixXd::Zero(3, 1),
                  C = Eigen::MatrixXd::Zero(1, 3);
  A(0, 1) = 1.0;
  A(1, 0) = -w * w;
  A(1, 2) = 1.0;
  B(1, 0) = 1.0;
  C(0, 0) = 1.0;
  ControllerConfig c;
  c.model = EmbeddedModel::FromMatrices(A, B, C, Eigen::MatrixXd::Identity(3, 3), C, 2);
  c.eso.eigenvalues_rad_s = {-20.0, -30.0, -40.0};
  c.law.eigenvalues_rad_s = {-5.0, -6.0};
  return c;
}

TEST(GenericModel, FirstEverPlacementFailureLeavesNoEmptyGainsInUse) {
  const ControllerConfig cfg = OscillatorConfig();
  {
    EsoGains g;
    Eso(cfg.model, cfg.eso).ComputeGains(1.0, 0, &g);
    ASSERT_FALSE(g.ok) << "the premise: placement fails at omega T = pi";
    ControlGains k;
    ControlLaw(cfg.model, cfg.law).ComputeGains(1.0, &k);
    ASSERT_FALSE(k.ok);
  }
  ControllerUnit u(cfg);
  ASSERT_EQ(u.Feed(Meas(0, 0.01)).status, Status::kOk);
  const VecX x0 = u.estimate();
  // The command before any control gains exist: a status, counted, nothing recorded.
  const CommandOut c0 = u.CommandAt(0, 1.0, 1);
  EXPECT_EQ(c0.status, Status::kNotInitialized);
  EXPECT_EQ(u.counters().placement_failures, 1u);
  EXPECT_EQ(u.counters().commands, 0u);
  // The first ESO step would have no gains: the measurement is refused, state untouched.
  const FeedResult r = u.Feed(Meas(1000000, 0.01));
  EXPECT_EQ(r.status, Status::kNoGains);
  EXPECT_EQ(u.counters().rejected_no_gains, 1u);
  EXPECT_EQ(u.counters().accepted, 1u);
  EXPECT_EQ(u.last_stamp_us(), 0);
  EXPECT_EQ(u.estimate(), x0);
  // A placeable interval is accepted; afterwards a failing one keeps those gains.
  ASSERT_EQ(u.Feed(Meas(1000, 0.01)).status, Status::kOk);
  EXPECT_TRUE(u.estimate().allFinite());
  ASSERT_EQ(u.Feed(Meas(1001000, 0.01)).status, Status::kOk);
  EXPECT_EQ(u.counters().placement_failures, 2u);  // the command's and this step's
  EXPECT_TRUE(u.estimate().allFinite());
  const CommandOut c1 = u.CommandAt(1001000, 0.001, 2);
  EXPECT_EQ(c1.status, Status::kOk);
  const CommandOut c2 = u.CommandAt(1001000, 1.0, 3);  // fails, keeps the 1 ms gains
  EXPECT_EQ(c2.status, Status::kOk);
  EXPECT_TRUE(c2.u.allFinite());
  EXPECT_EQ(u.counters().placement_failures, 3u);
  EXPECT_STREQ(to_string(Status::kNoGains), "no_gains");
}

}  // namespace
}  // namespace aemc::control
