// Several inputs (issue 12, MIMO): multi-input pole placement (Luenberger's canonical form,
// poles.h) checked by its defining property, one input as today's Ackermann bit for bit, the
// two-axis plant's control law (per-input limits, one reference per axis) and a closed loop of
// the two-axis plant with two asynchronous position sensors.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <random>
#include <stdexcept>
#include <string>

#include "aemc/control/certificate.h"
#include "aemc/control/control_law.h"
#include "aemc/control/controller_unit.h"
#include "test_util.h"

namespace aemc::control {
namespace {

using testing::EigenSetDistance;

CVecX ToCVec(const std::vector<std::complex<double>>& v) {
  CVecX c(static_cast<Eigen::Index>(v.size()));
  for (std::size_t i = 0; i < v.size(); ++i) c(static_cast<Eigen::Index>(i)) = v[i];
  return c;
}

// Largest distance between eig(N - Gamma K) and gamma, relative to max |gamma|.
double PlacementError(const MatX& N, const MatXU& G, const MatUX& K, const CVecX& gamma) {
  const MatX cl = N - G * K;
  return EigenSetDistance(Eigenvalues(cl), gamma) / gamma.cwiseAbs().maxCoeff();
}

// Defining property on pairs with unequal controllability indices, a dependent input and
// complex pairs dealt to one chain or split across two (then linked): eig(N - Gamma K) =
// gamma. Pairs are pseudo-random (fixed seed), so nothing about their structure is assumed.
TEST(MultiInputPlacement, ClosedLoopEigenvaluesAreTheRequestedOnes) {
  std::mt19937 rng(12);
  std::uniform_real_distribution<double> U(-1.0, 1.0);
  struct Case {
    int n, m;
    std::vector<std::complex<double>> gamma;
  };
  const std::vector<Case> cases = {
      {4, 2, {-0.1, -0.2, -0.3, -0.4}},
      {4, 2, {{-0.1, 0.2}, {-0.1, -0.2}, -0.3, -0.4}},  // a pair to input 0's chain
      {4, 2, {-0.3, {-0.1, 0.2}, {-0.1, -0.2}, -0.4}},  // a pair split: chains linked
      {5, 3, {-0.1, -0.15, {-0.2, 0.1}, {-0.2, -0.1}, -0.5}},
      {7, 3, {-0.05, -0.1, -0.15, -0.2, -0.25, {-0.3, 0.3}, {-0.3, -0.3}}},
      {6, 2, {-0.5, -0.6, -0.7, -0.8, -0.9, -0.95}},
  };
  for (const Case& c : cases) {
    for (int trial = 0; trial < 5; ++trial) {
      MatX N(c.n, c.n);
      MatXU G(c.n, c.m);
      for (int i = 0; i < c.n; ++i) {
        for (int j = 0; j < c.n; ++j) N(i, j) = 0.3 * U(rng);
        for (int j = 0; j < c.m; ++j) G(i, j) = U(rng);
      }
      const CVecX gamma = ToCVec(c.gamma);
      MatUX K;
      ASSERT_TRUE(PlaceStateFeedbackMulti(N, G, gamma, &K)) << "n " << c.n << " m " << c.m;
      ASSERT_EQ(K.rows(), c.m);
      ASSERT_EQ(K.cols(), c.n);
      EXPECT_LT(PlacementError(N, G, K, gamma), 1e-9)
          << "n " << c.n << " m " << c.m << " trial " << trial;
    }
  }
}

// Two inputs into the same direction: the second column is dependent (mu = 0), gets a zero
// row, and the first alone places all eigenvalues. No column reaching a state: refused.
TEST(MultiInputPlacement, DependentInputGetsZeroRowAndUncontrollableIsRefused) {
  MatX N = MatX::Zero(3, 3);
  N(0, 1) = 0.1;
  N(1, 2) = 0.1;
  MatXU G = MatXU::Zero(3, 2);
  G(2, 0) = 1.0;
  G(2, 1) = 2.0;  // 2 x column 0
  const CVecX gamma = ToCVec({-0.1, -0.2, -0.3});
  MatUX K;
  ASSERT_TRUE(PlaceStateFeedbackMulti(N, G, gamma, &K));
  EXPECT_EQ(K.row(1).cwiseAbs().maxCoeff(), 0.0);
  EXPECT_LT(PlacementError(N, G, K, gamma), 1e-9);
  // State 0 reached by neither column nor through N.
  MatX N2 = MatX::Zero(3, 3);
  N2(1, 2) = 0.1;
  MatUX K2 = MatUX::Constant(2, 3, 7.0);
  EXPECT_FALSE(PlaceStateFeedbackMulti(N2, G, gamma, &K2));
  EXPECT_EQ(K2, MatUX::Constant(2, 3, 7.0)) << "K untouched on failure";
  EXPECT_EQ(PlacementPivotRatioMulti(N2, G), 0.0);
}

// One input is today's design: PlaceStateFeedbackMulti is PlaceStateFeedback, and
// ControlLaw's gains are bit for bit those of the single-input code path (the model's own
// scaling S(T), Ackermann in x = S x_tilde, K = K_t S^-1: control_law.cpp before MIMO).
TEST(MultiInputPlacement, OneInputGivesTodaysGainsBitForBit) {
  const EmbeddedModel m = MakeMassModel(50.0);
  ControlLawConfig cfg;
  cfg.eigenvalues_rad_s = {{-0.8, 0.0}, {-0.8, 0.0}};  // config/cil.json
  const ControlLaw law(m, cfg);
  for (double T : {1e-5, 0.001, 0.04, 0.2, 1.0, 5.0}) {
    ControlGains g;
    law.ComputeGains(T, &g);
    ASSERT_TRUE(g.ok);
    DiscreteModel dm;
    Discretize(m, T, cfg.discretization, &dm);
    const VecX S = m.scaling(T).head(2);
    const MatX Nt = S.cwiseInverse().asDiagonal() * dm.N.topLeftCorner(2, 2) * S.asDiagonal();
    const VecX bt = S.cwiseInverse().cwiseProduct(dm.Gamma.topRows(2).col(0));
    RowVecX Kt;
    ASSERT_TRUE(PlaceStateFeedback(Nt, bt, g.gamma, &Kt));
    const RowVecX K = Kt.cwiseProduct(S.cwiseInverse().transpose());
    ASSERT_EQ(g.K.rows(), 1);
    for (int j = 0; j < 2; ++j) EXPECT_EQ(g.K(0, j), K(j)) << "T = " << T << ", K(" << j << ")";
    MatUX Km;
    ASSERT_TRUE(PlaceStateFeedbackMulti(Nt, MatXU(bt), g.gamma, &Km));
    for (int j = 0; j < 2; ++j) EXPECT_EQ(Km(0, j), Kt(j));
  }
}

// The two-axis plant (config/server-2axis.json): carts of 10 and 20 kg joined by a 2 N/m
// spring, each input pushing both through a linkage (0.2 cross-coupling), a force disturbance
// on cart 1. States (p1, v1, p2, v2, d1); outputs and performance outputs p1, p2. (A second
// constant force on cart 2 could balance d1 through the spring unseen by either position
// sensor alone, which the per-channel observer design does not support: docs/config.md.)
EmbeddedModel TwoAxis() {
  const double m1 = 10.0, m2 = 20.0, k = 2.0, c = 0.2;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(5, 5), B = Eigen::MatrixXd::Zero(5, 2),
                  C = Eigen::MatrixXd::Zero(2, 5), G = Eigen::MatrixXd::Zero(5, 1);
  A(0, 1) = 1.0;
  A(1, 0) = -k / m1;
  A(1, 2) = k / m1;
  A(1, 4) = 1.0 / m1;
  A(2, 3) = 1.0;
  A(3, 0) = k / m2;
  A(3, 2) = -k / m2;
  B(1, 0) = 1.0 / m1;
  B(1, 1) = c / m1;
  B(3, 0) = c / m2;
  B(3, 1) = 1.0 / m2;
  C(0, 0) = 1.0;
  C(1, 2) = 1.0;
  G(4, 0) = 1.0;
  return EmbeddedModel::FromMatrices(A, B, C, G, C, 4);
}

// One sensor channel, p1 at 20 Hz: it observes the whole state (p2 through the spring). Two
// position channels (p1 and p2, each placing all n eigenvalues alone, the multi-channel
// design's rule for channels that see the whole state) make an observer whose alternation is
// unstable on this plant although each channel alone is stable: docs/config.md.
ControllerConfig TwoAxisConfig() {
  ControllerConfig c;
  c.model = TwoAxis();
  c.model.C = c.model.C.topRows(1).eval();
  c.model.ny = 1;
  c.channel_rows = {0};
  c.eso.eigenvalues_rad_s = {-1.0, -1.25, -1.5, -1.75, -2.0};
  c.law.eigenvalues_rad_s = {-1.0, -1.2, -0.8, -0.9};
  c.law.u_min = VecU(2);
  c.law.u_max = VecU(2);
  c.law.u_min << -8.0, -4.0;
  c.law.u_max << 8.0, 4.0;
  c.reference = ReferenceLimits{0.5, 0.2};
  // The observer's single-row placement for channel 0 on this coupled model is numerically
  // refused at T = 1 us (fine from 10 us): the sensors are never closer than 12 ms.
  c.interval.min_interval_s = 1e-4;
  c.interval.max_interval_s = 1.0;
  return c;
}

// Over four decades of T, the two-axis law's gains place the requested discrete eigenvalues
// (in the complementary form, relative to max |gamma|), and eq. 18 is solved exactly.
TEST(TwoAxisLaw, GainsPlaceTheRequestedEigenvaluesAtEveryInterval) {
  const ControllerConfig c = TwoAxisConfig();
  const ControlLaw law(c.model, c.law);
  EXPECT_LT(law.rejection().residual, 1e-12);
  for (double T : {1e-4, 1e-3, 0.01, 0.05, 0.125, 0.5, 1.0}) {
    ControlGains g;
    law.ComputeGains(T, &g);
    ASSERT_TRUE(g.ok) << T;
    ASSERT_EQ(g.K.rows(), 2);
    DiscreteModel dm;
    Discretize(c.model, T, c.law.discretization, &dm);
    EXPECT_LT(PlacementError(dm.N.topLeftCorner(4, 4), dm.Gamma.topRows(4), g.K, g.gamma), 1e-7)
        << "T = " << T;
  }
}

// Saturation is per input, each at its own limit; the reference state puts each axis'
// profile on its own position and rate, with the acceleration feedforward solving the rate
// rows (by hand for this model: B_r u = a/1 - A_r x_ref).
TEST(TwoAxisLaw, PerInputLimitsAndOneReferencePerAxis) {
  const ControllerConfig c = TwoAxisConfig();
  const ControlLaw law(c.model, c.law);
  ControlGains g;
  law.ComputeGains(0.05, &g);
  ASSERT_TRUE(g.ok);
  const double p1 = 1.0, v1 = 0.1, a1 = 0.02, p2 = 0.5, v2 = -0.05, a2 = -0.01;
  ReferenceSample refs[2];
  refs[0] = {p1, v1, a1};
  refs[1] = {p2, v2, a2};
  VecX x_ref;
  VecU u_ref;
  law.ReferenceState(refs, &x_ref, &u_ref);
  EXPECT_EQ(x_ref(0), p1);
  EXPECT_EQ(x_ref(1), v1);
  EXPECT_EQ(x_ref(2), p2);
  EXPECT_EQ(x_ref(3), v2);
  EXPECT_EQ(x_ref(4), 0.0);
  // Rate rows at x_ref: v1' = -0.2 p1 + 0.2 p2 + (u1 + 0.2 u2)/10 = a1,
  //                     v2' = 0.1 p1 - 0.1 p2 + (0.2 u1 + u2)/20 = a2.
  const double r1 = 10.0 * (a1 + 0.2 * p1 - 0.2 * p2);
  const double r2 = 20.0 * (a2 - 0.1 * p1 + 0.1 * p2);
  const double u2 = (r2 - 0.2 * r1) / (1.0 - 0.04);
  const double u1 = r1 - 0.2 * u2;
  EXPECT_NEAR(u_ref(0), u1, 1e-12);
  EXPECT_NEAR(u_ref(1), u2, 1e-12);
  // An estimate far from the reference on both axes: each input at its own limit.
  VecX xh = VecX::Zero(5);
  xh(0) = -50.0;
  xh(2) = 50.0;
  VecU u;
  EXPECT_TRUE(law.Command(g, xh, x_ref, u_ref, &u));
  EXPECT_EQ(u(0), 8.0);
  EXPECT_EQ(u(1), -4.0);
  // Near the reference: neither input saturated, u = u_ref + K e_c - M x_d exactly.
  xh = x_ref;
  xh(0) += 0.01;
  EXPECT_FALSE(law.Command(g, xh, x_ref, u_ref, &u));
  VecX ec = VecX::Zero(4);
  ec(0) = -0.01;
  const VecU expect = u_ref + g.K * ec;
  EXPECT_NEAR(u(0), expect(0), 1e-12);
  EXPECT_NEAR(u(1), expect(1), 1e-12);
}

using testing::ThrowMessage;

// A multi-input model needs one position (a row of F selecting one state) per input.
TEST(TwoAxisLaw, RefusesAModelWithoutOnePositionPerInput) {
  ControllerConfig c = TwoAxisConfig();
  EmbeddedModel m = c.model;
  m.F = m.F.topRows(1).eval();
  EXPECT_NE(ThrowMessage([&] {
              ControlLaw(m, c.law);
            }).find("one performance output (row of F) per input"),
            std::string::npos);
  m = c.model;
  m.F(0, 1) = 1.0;
  EXPECT_NE(ThrowMessage([&] {
              ControlLaw(m, c.law);
            }).find("F row 0 must select one controllable state"),
            std::string::npos);
  c.law.u_max = VecU::Constant(1, 8.0);
  EXPECT_NE(
      ThrowMessage([&] { ControlLaw(c.model, c.law); }).find("u_min/u_max must have 2 entries"),
      std::string::npos);
}

// The simulated two-axis plant up to t (exact ZOH under u held since *t_prev), with the 1 N
// disturbance on cart 1 switched on at 15 s.
void AdvancePlant(const EmbeddedModel& model, std::int64_t t, std::int64_t* t_prev, VecX* x,
                  const VecU& u) {
  if (t > *t_prev) {
    DiscreteModel dm;
    Discretize(model, static_cast<double>(t - *t_prev) * 1e-6, Discretization::kZoh, &dm);
    *x = (dm.Phi * *x + dm.Gamma * u).eval();
  }
  *t_prev = t;
  if (t >= 15'000'000 && (*x)(4) == 0.0) (*x)(4) = 1.0;
}

// Closed loop: the two-axis plant (exact ZOH of the same model, a constant 1 N disturbance on
// cart 1 from 15 s) measured by a 20 Hz sensor on p1 (sigma 1 mm), with 0-9 ms of jitter; a
// command at every measurement, applied at once. Both axes reach their targets (1 m and
// -0.5 m: the numbers the test sets), no command exceeds its input's limit, and the tight
// second input (4 N) reaches its limit: holding the carts 1.5 m apart against the spring
// takes 3.75 N of it before the disturbance (u1 + 0.2 u2 = 3, 0.2 u1 + u2 = -3), the
// profile's acceleration of the 20 kg cart more.
TEST(TwoAxisLoop, TracksBothReferencesWithinPerInputLimits) {
  const ControllerConfig c = TwoAxisConfig();
  ASSERT_TRUE(CertifyDesign(c).certified) << CertifyDesign(c).message;
  ControllerUnit unit(c);
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0.0, 1e-3);
  VecX x = VecX::Zero(5);  // true state; d1 is the last
  VecU u = VecU::Zero(2);
  std::int64_t t_prev = 0, next = 0;
  const std::int64_t end_us = 60'000'000;
  bool targets_set = false, hit_limit_1 = false;
  double worst_u0 = 0.0, worst_u1 = 0.0;
  // For docs/results.md: last time outside a 1 cm band around the target (settling), the
  // RMS tracking error of each axis from 20 s on (after the disturbance step's transient).
  double out_of_band[2] = {0.0, 0.0}, sq[2] = {0.0, 0.0};
  int n_sq = 0, saturated_1 = 0;
  std::uint64_t seq = 0;
  while (true) {
    const std::int64_t t = next;
    if (t > end_us) break;
    AdvancePlant(c.model, t, &t_prev, &x, u);
    MeasurementIn m;
    m.t_us = t;
    m.y = VecY::Constant(1, x(0) + noise(rng));
    ASSERT_EQ(unit.Feed(m).status, Status::kOk) << t;
    if (!targets_set && t >= 1'000'000) {
      ASSERT_TRUE(unit.SetTarget(t, 1.0, TargetMode::kPosition, 0));
      ASSERT_TRUE(unit.SetTarget(t, -0.5, TargetMode::kPosition, 1));
      EXPECT_FALSE(unit.SetTarget(t, 0.0, TargetMode::kPosition, 2)) << "no third axis";
      targets_set = true;
    }
    const CommandOut out = unit.CommandAt(t, 0.0, ++seq);
    if (out.status == Status::kOk) {
      u = out.u;
      worst_u0 = std::max(worst_u0, std::abs(u(0)));
      worst_u1 = std::max(worst_u1, std::abs(u(1)));
      hit_limit_1 = hit_limit_1 || std::abs(u(1)) == 4.0;
      saturated_1 += std::abs(u(1)) == 4.0 ? 1 : 0;
    }
    const double e[2] = {x(0) - 1.0, x(2) + 0.5};
    for (int i = 0; i < 2; ++i) {
      if (std::abs(e[i]) > 0.01) out_of_band[i] = static_cast<double>(t) * 1e-6;
    }
    if (t >= 20'000'000) {
      for (int i = 0; i < 2; ++i) sq[i] += e[i] * e[i];
      ++n_sq;
    }
    next += 50'000 + static_cast<std::int64_t>(seq % 10) * 1'000;
  }
  EXPECT_NEAR(x(0), 1.0, 0.01);
  EXPECT_NEAR(x(2), -0.5, 0.01);
  EXPECT_NEAR(x(1), 0.0, 0.01);
  EXPECT_NEAR(x(3), 0.0, 0.01);
  EXPECT_EQ(unit.reference(0).target(), 1.0);
  EXPECT_EQ(unit.reference(1).target(), -0.5);
  EXPECT_LE(worst_u0, 8.0);
  EXPECT_LE(worst_u1, 4.0);
  EXPECT_TRUE(hit_limit_1) << "the premise: input 1's limit is reached";
  std::printf(
      "two-axis: settled (1 cm) at %.2f s / %.2f s; rms 20-60 s %.2e / %.2e m; "
      "peak |u| %.3f / %.3f N; input 1 at its limit in %d commands\n",
      out_of_band[0], out_of_band[1], std::sqrt(sq[0] / n_sq), std::sqrt(sq[1] / n_sq), worst_u0,
      worst_u1, saturated_1);
  // The disturbance estimate converged to the true force.
  EXPECT_NEAR(unit.estimate()(4), 1.0, 0.05);
}

// One sensor reading both positions (a multi-row channel, rows p1 and p2, y of size 2; rule 5
// of docs/config.md): both rows see the whole state, so they are stacked and all five
// eigenvalues are placed by multi-output placement at each T_i. Defining property: the error
// map Phi - L c_p1 - L_more c_p2 has the requested eigenvalues exp(s T), 0.1 ms to 1 s; and the
// unit's design is certified (each step is this placed map).
TEST(TwoAxisFusion, TwoPositionRowsInOneSensorPlaceAllEigenvalues) {
  ControllerConfig c = TwoAxisConfig();
  c.model = TwoAxis();
  c.channel_rows = {0};
  c.channel_sizes = {2};
  const CertificateReport rep = CertifyDesign(c);
  EXPECT_TRUE(rep.certified) << rep.message;
  const Eso eso(c.model, EsoConfigFor(c));
  ASSERT_EQ(eso.channel_rows(0), 2);
  for (double T : {1e-4, 0.01, 0.05, 0.3, 1.0}) {
    EsoGains g;
    eso.ComputeGains(T, 0, &g);
    ASSERT_TRUE(g.ok) << T;
    ASSERT_EQ(g.L_more.cols(), 1);
    DiscreteModel dm;
    Discretize(c.model, T, Discretization::kZoh, &dm);
    CVecX want(5);
    for (int i = 0; i < 5; ++i) want(i) = std::exp(c.eso.eigenvalues_rad_s[i] * T);
    EXPECT_LT(EigenSetDistance(Eigenvalues(eso.ErrorMatrix(dm, g, 0)), want), 1e-6) << T;
  }
}

// Two position channels on the two-axis plant, p1 at 20 Hz and p2 at 8 Hz (sigma 1 mm each):
// both see the whole state (p2 through the spring), the design fuses them (rule 4 of
// docs/config.md). Before it, each placed all n eigenvalues alone: each alone stable, their
// alternation not (the error grew by ~1e7 per 0.5 s, docs/config.md).
ControllerConfig TwoAxisFusedConfig() {
  ControllerConfig c = TwoAxisConfig();
  c.model = TwoAxis();
  c.channel_rows = {0, 1};
  c.channel_noise_density = {1e-6 / 20.0, 1e-6 / 8.0};
  c.channel_rate_hz = {20.0, 8.0};
  return c;
}

// The nominal fusion cycle: the hyperperiod of 50 ms and 125 ms periods (250 ms: p1 at 0, 50,
// .., 200 ms, p2 at 12.5 and 137.5 ms, the certificate's offset g / m = 25 ms / 2), each step
// with the gains of the channel measured over the interval to the next stamp. Its observer
// error map's spectral radius is that of the averaged error dynamics, the stacked placement's
// slowest eigenvalue -1 rad/s over 250 ms: exp(-0.25) = 0.7788, up to the second-order terms
// of the averaging ((|s| T_i / w)^2 up to (1 * 0.05 / (2/7))^2 = 0.03 for the slowest mode,
// which sits 0.25 rad/s from the next: within 0.05). The certificate passes the design on
// the same cycle, scaled over its grid of mean intervals.
TEST(TwoAxisFusion, NominalCycleErrorMapHasTheRequestedRadius) {
  const ControllerConfig c = TwoAxisFusedConfig();
  const Eso eso(c.model, EsoConfigFor(c));
  ASSERT_TRUE(eso.channels_fused());
  std::vector<std::pair<std::int64_t, int>> stamps;
  for (std::int64_t t = 0; t < 250'000; t += 50'000) stamps.emplace_back(t, 0);
  for (std::int64_t t = 12'500; t < 250'000; t += 125'000) stamps.emplace_back(t, 1);
  std::sort(stamps.begin(), stamps.end());
  MatX M = MatX::Identity(5, 5);
  for (std::size_t i = 0; i < stamps.size(); ++i) {
    const std::int64_t next = i + 1 < stamps.size() ? stamps[i + 1].first : 250'000;
    const double T = static_cast<double>(next - stamps[i].first) * 1e-6;
    DiscreteModel dm;
    Discretize(c.model, T, c.eso.discretization, &dm);
    EsoGains g;
    eso.ComputeGains(T, stamps[i].second, &g);
    ASSERT_TRUE(g.ok) << T;
    M = (eso.ErrorMatrix(dm, g, stamps[i].second) * M).eval();
  }
  const double radius = Eigenvalues(M).cwiseAbs().maxCoeff();
  EXPECT_LT(radius, 1.0);
  EXPECT_NEAR(radius, std::exp(-0.25), 0.05);
  const CertificateReport rep = CertifyDesign(c);
  EXPECT_TRUE(rep.certified) << rep.message;
  for (const FrozenLoop& p : rep.points) EXPECT_EQ(p.channel, -1) << "the cycle, not one alone";
}

// Closed loop with both sensors, 1 mm noise: the estimate follows both carts (the error of p1,
// p2 under 5 cm from 10 s on, through the unmodelled 1 N step at 15 s, and under 5 mm from
// 30 s, where the alternation of the two stand-alone designs diverged within seconds) and
// both axes reach their targets (1 m and -0.5 m, the numbers the test
// sets) as with p1 alone (TwoAxisLoop).
void TrackWithTwoPositionSensors(const ControllerConfig& c);

// Without rates (what aemc-server passes until it fills channel_rate_hz) the shares are equal,
// 1/2 each instead of 5/7 and 2/7: to first order the averaged error dynamics are then
// A - (10/7) l_1 c_1 - (4/7) l_2 c_2, not the placed ones; the loop is checked to stay bounded.
TEST(TwoAxisFusion, TwoPositionSensorsTrackWithBoundedEstimationError) {
  for (const bool rates : {true, false}) {
    SCOPED_TRACE(rates ? "nominal rates" : "no rates: equal shares");
    ControllerConfig c = TwoAxisFusedConfig();
    if (!rates) c.channel_rate_hz.clear();
    TrackWithTwoPositionSensors(c);
  }
}

void TrackWithTwoPositionSensors(const ControllerConfig& c) {
  ControllerUnit unit(c);
  std::mt19937 rng(12);
  std::normal_distribution<double> noise(0.0, 1e-3);
  VecX x = VecX::Zero(5);
  VecU u = VecU::Zero(2);
  std::int64_t t_prev = 0, next[2] = {0, 12'500};
  const std::int64_t end_us = 40'000'000, period[2] = {50'000, 125'000};
  double worst_est = 0.0, late_est = 0.0;
  std::uint64_t seq = 0;
  bool targets_set = false;
  while (true) {
    const int ch = next[0] <= next[1] ? 0 : 1;
    const std::int64_t t = next[ch];
    if (t > end_us) break;
    AdvancePlant(c.model, t, &t_prev, &x, u);
    MeasurementIn m;
    m.t_us = t;
    m.channel = ch;
    m.y = VecY::Constant(1, x(ch == 0 ? 0 : 2) + noise(rng));
    ASSERT_EQ(unit.Feed(m).status, Status::kOk) << t;
    if (!targets_set && t >= 1'000'000) {
      ASSERT_TRUE(unit.SetTarget(t, 1.0, TargetMode::kPosition, 0));
      ASSERT_TRUE(unit.SetTarget(t, -0.5, TargetMode::kPosition, 1));
      targets_set = true;
    }
    const CommandOut out = unit.CommandAt(t, 0.0, ++seq);
    if (out.status == Status::kOk) u = out.u;
    if (t >= 10'000'000) {
      const VecX xh = unit.estimate();
      const double e = std::max(std::abs(xh(0) - x(0)), std::abs(xh(2) - x(2)));
      worst_est = std::max(worst_est, e);
      if (t >= 30'000'000) late_est = std::max(late_est, e);
    }
    next[ch] += period[ch];
  }
  EXPECT_LT(worst_est, 0.05);
  EXPECT_LT(late_est, 0.005);
  EXPECT_NEAR(x(0), 1.0, 0.01);
  EXPECT_NEAR(x(2), -0.5, 0.01);
  EXPECT_NEAR(unit.estimate()(4), 1.0, 0.05);
  std::printf("two-axis fused: worst |p - p_hat| from 10 s %.2e m, from 30 s %.2e m\n", worst_est,
              late_est);
}

// The certificate refuses a fused design whose nominal cycle diverges, naming the cycle: ten
// times faster observer eigenvalues (-10..-20 rad/s) are stable at the nominal rates (mean
// interval 250 ms / 7 = 35.7 ms) but not over the accepted intervals (up to 1 s), where each
// channel's step corrects for T_i / w far beyond the averaging's range (|s| T_i / w > 1).
TEST(TwoAxisFusion, CertificateRefusesADivergingFusionCycleByName) {
  ControllerConfig c = TwoAxisFusedConfig();
  c.eso.eigenvalues_rad_s = {-10.0, -12.5, -15.0, -17.5, -20.0};
  const CertificateReport r = CertifyDesign(c);
  EXPECT_FALSE(r.certified);
  EXPECT_EQ(r.worst_channel, -1);
  EXPECT_NE(r.message.find("over the nominal fusion cycle (7 measurements"), std::string::npos)
      << r.message;
  EXPECT_GT(r.stable_below_s, 0.25 / 7.0) << "the nominal cycle itself is stable";
  EXPECT_TRUE(AnalyzeFrozenLoop(c, 0.25 / 7.0, -1).stable);
}

// Bad rates: named by field and index, the unit not built.
TEST(TwoAxisFusion, BadChannelRateIsRefusedByName) {
  ControllerConfig c = TwoAxisFusedConfig();
  c.channel_rate_hz = {20.0, -8.0};
  EXPECT_NE(ThrowMessage([&] { ControllerUnit u(c); }).find("channel_rate_hz[1] = -8"),
            std::string::npos);
  c.channel_rate_hz = {20.0};
  EXPECT_NE(ThrowMessage([&] { ControllerUnit u(c); }).find("channel_rate_hz: 1 entries"),
            std::string::npos);
  EsoConfig e = EsoConfigFor(TwoAxisFusedConfig());
  e.channels[1].rate_hz = 0.0;
  EXPECT_NE(ThrowMessage([&] { Eso(c.model, e); }).find("eso.channels[1].rate_hz = 0"),
            std::string::npos);
}

// Checkpoints carry one reference plan: a multi-input unit refuses them (field "ref") rather
// than warm axis 0 and start the others from rest, and stays as it was.
TEST(TwoAxisCheckpoint, RestoreIsRefusedByNameAndTheUnitIsUntouched) {
  const ControllerConfig c = TwoAxisConfig();
  ControllerUnit a(c);
  for (std::int64_t t = 0; t <= 200'000; t += 50'000) {
    MeasurementIn m;
    m.t_us = t;
    m.y = VecY::Constant(1, 0.01);
    ASSERT_EQ(a.Feed(m).status, Status::kOk) << t;
  }
  const UnitCheckpoint cp = a.Snapshot();
  ASSERT_FALSE(cp.history.empty());
  ControllerUnit b(c);
  const RestoreResult r = b.Restore(cp, 250'000);
  EXPECT_EQ(r.error, RestoreError::kWrongSize);
  EXPECT_EQ(r.field, "ref");
  EXPECT_FALSE(b.initialized());
}

}  // namespace
}  // namespace aemc::control
