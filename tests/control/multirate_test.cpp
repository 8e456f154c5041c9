// Several sensor channels in one observer design (EsoConfig::channels): the paper's one-sensor
// gains as the special case, the blocks of channels that see part of the state, fusion in
// stamp order and replay across channels, and bad input per channel.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <stdexcept>
#include <string>

#include "aemc/control/certificate.h"
#include "aemc/control/controller_unit.h"
#include "aemc/control/eso.h"
#include "test_util.h"

namespace aemc::control {
namespace {

using testing::EigenSetDistance;

// The 50 kg mass of Table II with a position row and a second row measuring state
// `second` (1: velocity; 0: a second position sensor).
EmbeddedModel PosVelMass(int second = 1) {
  EmbeddedModel m = MakeMassModel(50.0);
  m.ny = 2;
  m.C.setZero(2, 3);
  m.C(0, 0) = 1.0;
  m.C(1, second) = 1.0;
  return m;
}

using testing::ThrowMessage;

// One channel through EsoConfig::channels gives bit for bit the gains of the legacy design
// (no channels: every row places all n eigenvalues alone), which is the paper's: so the
// one-sensor approach is the special case of the multi-channel design, whatever noise is given.
TEST(MultiRate, OneChannelDesignEqualsThePapersGains) {
  const EmbeddedModel m = MakeMassModel(50.0);
  EsoConfig legacy;
  legacy.eigenvalues_rad_s = {{-1.0, 0.0}, {-1.0, 0.0}, {-1.0, 0.0}};  // config/cil.json
  legacy.gain_interval_max_s = 0.04;
  legacy.gain_gap_min_s = 0.1;
  EsoConfig one = legacy;
  one.channels = {EsoChannel{0, 0.5 * 0.5 / 5.0}};
  const Eso a(m, legacy), b(m, one);
  ASSERT_EQ(b.channels(), 1);
  EXPECT_EQ(b.channel_block(0), 3);
  EXPECT_TRUE(b.channels_full());
  for (double T : {1e-5, 0.001, 0.04, 0.2, 0.35, 1.0, 5.0}) {
    EsoGains ga, gb;
    a.ComputeGains(T, 0, &ga);
    b.ComputeGains(T, 0, &gb);
    ASSERT_TRUE(ga.ok && gb.ok) << T;
    for (int i = 0; i < 3; ++i) EXPECT_EQ(ga.L(i), gb.L(i)) << "T = " << T << ", L(" << i << ")";
  }
  // And through the unit: the same stream gives the same estimates with and without noise.
  ControllerConfig ca;
  ca.eso = legacy;
  ca.law.eigenvalues_rad_s = {{-0.8, 0.0}, {-0.8, 0.0}};
  ca.law.u_min = VecU::Constant(1, -500.0);
  ca.law.u_max = VecU::Constant(1, 500.0);
  ControllerConfig cb = ca;
  cb.channel_noise_density = {0.05};
  ControllerUnit ua(ca), ub(cb);
  for (int k = 0; k < 50; ++k) {
    const MeasurementIn in = testing::Meas(40000 * k, 0.01 * k * k + std::sin(k));
    ua.Feed(in);
    ub.Feed(in);
  }
  for (int i = 0; i < 3; ++i) EXPECT_EQ(ua.estimate()(i), ub.estimate()(i));
}

// Position and velocity channels: the velocity channel (it does not see the position) places
// the first two eigenvalues on (v, d); the position channel the third, on p alone, with a gain
// that leaves the velocity channel's block untouched. Expected eigenvalues: exp(s T) of the
// requested ones (exact mapping) and 1 for what a channel does not correct.
TEST(MultiRate, PartialChannelsPlaceTheirBlocks) {
  const EmbeddedModel m = PosVelMass();
  EsoConfig cfg;
  cfg.eigenvalues_rad_s = {{-8.0, 0.0}, {-6.0, 0.0}, {-1.5, 0.0}};
  cfg.channels = {EsoChannel{0, 0.05}, EsoChannel{1, 5e-5}};
  const Eso eso(m, cfg);
  EXPECT_FALSE(eso.channels_full());
  EXPECT_EQ(eso.channel_block(1), 2);
  EXPECT_EQ(eso.channel_first_eigenvalue(1), 0);
  EXPECT_EQ(eso.channel_block(0), 1);
  EXPECT_EQ(eso.channel_first_eigenvalue(0), 2);
  for (double T : {0.001, 0.02, 0.2}) {
    DiscreteModel dm;
    Discretize(m, T, Discretization::kZoh, &dm);
    EsoGains gp, gv;
    eso.ComputeGains(T, 0, &gp);
    eso.ComputeGains(T, 1, &gv);
    ASSERT_TRUE(gp.ok && gv.ok);
    EXPECT_EQ(gp.L(1), 0.0);
    EXPECT_EQ(gp.L(2), 0.0);
    EXPECT_EQ(gv.L(0), 0.0);
    CVecX want_v(3), want_p(3);
    want_v << std::exp(-8.0 * T), std::exp(-6.0 * T), 1.0;
    want_p << std::exp(-1.5 * T), 1.0, 1.0;
    EXPECT_LT(EigenSetDistance(Eigenvalues(eso.ErrorMatrix(dm, gv, 1)), want_v), 1e-6) << T;
    EXPECT_LT(EigenSetDistance(Eigenvalues(eso.ErrorMatrix(dm, gp, 0)), want_p), 1e-6) << T;
  }
}

TEST(MultiRate, DesignRefusals) {
  const EmbeddedModel m = PosVelMass();
  EsoConfig cfg;
  cfg.eigenvalues_rad_s = {{-8.0, 0.0}, {-6.0, 0.0}, {-1.5, 0.0}};
  cfg.channels = {EsoChannel{1, 0.0}};
  EXPECT_NE(ThrowMessage([&] { Eso(m, cfg); }).find("do not observe the state"), std::string::npos);
  cfg.channels = {EsoChannel{0, 0.0}, EsoChannel{1, 0.0}};
  cfg.eigenvalues_rad_s = {{-8.0, 0.0}, {-2.0, 1.0}, {-2.0, -1.0}};  // a pair split by the blocks
  EXPECT_NE(ThrowMessage([&] { Eso(m, cfg); }).find("eso.eigenvalues_rad_s[0..1]"),
            std::string::npos);
  cfg.eigenvalues_rad_s = {{-8.0, 0.0}, {-6.0, 0.0}, {-1.5, 0.0}};
  cfg.channels = {EsoChannel{0, 0.0}, EsoChannel{2, 0.0}};
  EXPECT_NE(ThrowMessage([&] { Eso(m, cfg); }).find("eso.channels[1].row = 2"), std::string::npos);
  ControllerConfig c;
  c.model = m;
  c.eso.eigenvalues_rad_s = {{-8.0, 0.0}, {-6.0, 0.0}, {-1.5, 0.0}};
  c.law.eigenvalues_rad_s = {{-0.8, 0.0}, {-0.8, 0.0}};
  c.law.u_min = VecU::Constant(1, -500.0);
  c.law.u_max = VecU::Constant(1, 500.0);
  c.channel_rows = {0, 1};
  c.channel_noise_density = {0.05, -1.0};
  EXPECT_NE(ThrowMessage([&] { ControllerUnit u(c); }).find("channel_noise_density[1] = -1"),
            std::string::npos);
}

// Two position sensors (the same row of C, so one direction of the fused design, rule 4): the
// paper's one-row gain shared by information weight 1/R (64 : 1 here) and placed for T / w,
// w = 1/2 each (no rates): L_0 = L(2T) 64/65, L_1 = L(2T) 1/65. Two steps of T (one per
// channel) then average to the error dynamics placed at -2 rad/s over 2T: the trace of the
// cycle's map (robust, unlike a triple eigenvalue) is 3 exp(-2 * 2T) up to terms of second
// order in |s| T / w = 0.2 (within 3 * 0.2^2), and the cycle is stable.
TEST(MultiRate, EqualChannelsShareTheBlockScaledByNoise) {
  const EmbeddedModel m = PosVelMass(0);
  EsoConfig cfg;
  cfg.eigenvalues_rad_s = {{-2.0, 0.0}, {-2.0, 0.0}, {-2.0, 0.0}};
  EsoConfig one = cfg;
  cfg.channels = {EsoChannel{0, 0.01, 0.0}, EsoChannel{1, 0.01 * 64.0, 0.0}};
  one.channels = {EsoChannel{0, 0.01, 0.0}};
  const Eso eso(m, cfg), paper(MakeMassModel(50.0), one);
  EXPECT_TRUE(eso.channels_full());
  EXPECT_TRUE(eso.channels_fused());
  EXPECT_EQ(eso.channel_share(0), 0.5);
  const double T = 0.05;
  DiscreteModel dm;
  Discretize(m, T, Discretization::kZoh, &dm);
  EsoGains g0, g1, gp;
  eso.ComputeGains(T, 0, &g0);
  eso.ComputeGains(T, 1, &g1);
  paper.ComputeGains(2.0 * T, 0, &gp);
  ASSERT_TRUE(g0.ok && g1.ok && gp.ok);
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(g0.L(i), gp.L(i) * 64.0 / 65.0, 1e-12 * std::abs(gp.L(i))) << i;
    EXPECT_NEAR(g1.L(i), gp.L(i) * 1.0 / 65.0, 1e-12 * std::abs(gp.L(i))) << i;
  }
  const MatX cyc = eso.ErrorMatrix(dm, g1, 1) * eso.ErrorMatrix(dm, g0, 0);
  EXPECT_NEAR(cyc.trace(), 3.0 * std::exp(-2.0 * 2.0 * T), 3.0 * 0.04);
  EXPECT_LT(Eigenvalues(cyc).cwiseAbs().maxCoeff(), 1.0);
}

ControllerConfig FusedUnitConfig() {
  ControllerConfig c;
  c.model = PosVelMass();
  c.eso.eigenvalues_rad_s = {{-8.0, 0.0}, {-6.0, 0.0}, {-1.5, 0.0}};
  c.law.eigenvalues_rad_s = {{-0.8, 0.0}, {-0.8, 0.0}};
  c.law.u_min = VecU::Constant(1, -500.0);
  c.law.u_max = VecU::Constant(1, 500.0);
  c.channel_rows = {0, 1};
  c.channel_noise_density = {0.05, 5e-5};
  return c;
}

MeasurementIn On(int ch, std::int64_t t_us, double y) {
  MeasurementIn m = testing::Meas(t_us, y);
  m.channel = ch;
  return m;
}

// Position every 200 ms, velocity every 20 ms offset by 7 ms: the unit steps through the
// merged stamps, each interval since the previous measurement of any channel; a velocity
// sample delivered after the next position sample is replayed into its place, and the end
// state equals the in-order run's.
TEST(MultiRate, FusionInStampOrderAndReplayAcrossChannels) {
  std::vector<MeasurementIn> stream;
  for (int k = 0; k < 10; ++k) {
    const std::int64_t t = 200000 * k;
    stream.push_back(On(0, t, 0.3 * k));
    for (int j = 0; j < 10; ++j) {
      const std::int64_t tv = t + 7000 + 20000 * j;
      stream.push_back(On(1, tv, 1.5 + 0.01 * j));
    }
  }
  ControllerUnit in_order(FusedUnitConfig()), late(FusedUnitConfig());
  std::int64_t prev = -1;
  for (const MeasurementIn& m : stream) {
    ASSERT_EQ(in_order.Feed(m).status, Status::kOk);
    if (prev >= 0) {
      EXPECT_NEAR(in_order.last_interval_s(), static_cast<double>(m.t_us - prev) * 1e-6, 1e-12);
    }
    prev = m.t_us;
  }
  // The velocity sample at 1 807 000 us (channel 1) arrives after the position sample of
  // 2 000 000 us... that is after its successors up to the end of the stream.
  std::vector<MeasurementIn> shuffled = stream;
  const auto it = std::find_if(shuffled.begin(), shuffled.end(), [](const MeasurementIn& m) {
    return m.channel == 1 && m.t_us == 1807000;
  });
  ASSERT_NE(it, shuffled.end());
  const MeasurementIn held = *it;
  shuffled.erase(it);
  for (const MeasurementIn& m : shuffled) ASSERT_EQ(late.Feed(m).status, Status::kOk);
  const FeedResult r = late.Feed(held);
  EXPECT_EQ(r.status, Status::kOk);
  EXPECT_TRUE(r.replayed);
  EXPECT_GT(r.replay_steps, 1);
  EXPECT_EQ(late.counters().late_replayed, 1u);
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(late.estimate()(i), in_order.estimate()(i), 1e-9) << i;
  // The velocity channel corrected the rate: the estimate follows the measured 1.5..1.59 m/s.
  EXPECT_NEAR(in_order.estimate()(1), 1.59, 0.1);
}

// Bad input per channel: refused with its reason, counted once, state untouched.
TEST(MultiRate, BadInputPerChannelLeavesStateUntouched) {
  ControllerUnit u(FusedUnitConfig());
  ASSERT_EQ(u.Feed(On(0, 0, 1.0)).status, Status::kOk);
  ASSERT_EQ(u.Feed(On(1, 20000, 0.5)).status, Status::kOk);
  const VecX before = u.estimate();
  const std::int64_t stamp = u.last_stamp_us();
  EXPECT_EQ(u.Feed(On(2, 40000, 0.5)).status, Status::kUnknownChannel);
  MeasurementIn two = On(1, 40000, 0.5);
  two.y = VecY::Constant(2, 0.5);
  EXPECT_EQ(u.Feed(two).status, Status::kWrongSize);
  EXPECT_EQ(u.Feed(On(1, 40000, NAN)).status, Status::kNonFinite);
  EXPECT_EQ(u.Feed(On(1, 20000, 0.5)).status, Status::kDuplicate);
  EXPECT_EQ(u.counters().rejected_unknown_channel, 1u);
  EXPECT_EQ(u.counters().rejected_wrong_size, 1u);
  EXPECT_EQ(u.counters().rejected_non_finite, 1u);
  EXPECT_EQ(u.counters().duplicates, 1u);
  EXPECT_EQ(u.counters().accepted, 2u);
  EXPECT_EQ(u.last_stamp_us(), stamp);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(u.estimate()(i), before(i));
}

// One channel with two rows (a position + velocity sensor on the mass, y of size 2): its rows
// are stacked and placed together (rule 4 with one channel, share 1), so its gain has a column
// per row and the error dynamics Phi - L c_p - L_more c_v have exactly the requested
// eigenvalues exp(s T) (the defining property of the placement, exact mapping).
TEST(MultiRate, MultiRowChannelPlacesAllEigenvaluesWithItsRows) {
  const EmbeddedModel m = PosVelMass();
  EsoConfig cfg;
  cfg.eigenvalues_rad_s = {{-8.0, 0.0}, {-6.0, 0.0}, {-1.5, 0.0}};
  EsoChannel pv{0, 0.05, 0.0};
  pv.rows = 2;
  cfg.channels = {pv};
  const Eso eso(m, cfg);
  ASSERT_EQ(eso.channels(), 1);
  EXPECT_EQ(eso.channel_rows(0), 2);
  EXPECT_TRUE(eso.channels_full());
  EXPECT_FALSE(eso.channels_fused());  // one channel: its own loop, certified alone
  for (double T : {0.001, 0.02, 0.2, 1.0}) {
    DiscreteModel dm;
    Discretize(m, T, Discretization::kZoh, &dm);
    EsoGains g;
    eso.ComputeGains(T, 0, &g);
    ASSERT_TRUE(g.ok) << T;
    ASSERT_EQ(g.L_more.cols(), 1);
    EXPECT_GT(g.L_more.col(0).cwiseAbs().maxCoeff(), 0.0) << T;  // the velocity row corrects
    // Nested rows (rule 5): the velocity row's gain lies in (v, d), the position row's in p
    // (rule 2's blocks, both rows applied at once), not the stacked placement's large gains.
    EXPECT_EQ(g.L(1), 0.0) << T;
    EXPECT_EQ(g.L(2), 0.0) << T;
    EXPECT_EQ(g.L_more(0, 0), 0.0) << T;
    CVecX want(3);
    want << std::exp(-8.0 * T), std::exp(-6.0 * T), std::exp(-1.5 * T);
    EXPECT_LT(EigenSetDistance(Eigenvalues(eso.ErrorMatrix(dm, g, 0)), want), 1e-6) << T;
  }
  // What the design refuses: rows beyond C, and a multi-row channel beside another channel
  // that sees the same part of the state (here the whole of it: a position sensor beside the
  // position + velocity one). Each alone is stable, but their alternation need not be: with
  // the position sample 10 ms before a (p, v) sample every 200 ms, the error map of that cycle
  // has a per-step radius of 1.39 at every short interval (computed while writing this).
  pv.rows = 3;
  cfg.channels = {pv};
  EXPECT_NE(ThrowMessage([&] { Eso(m, cfg); }).find("eso.channels[0].rows = 3: allowed 1..2"),
            std::string::npos);
  EmbeddedModel m3 = MakeMassModel(50.0);
  m3.ny = 3;
  m3.C.setZero(3, 3);
  m3.C(0, 0) = 1.0;
  m3.C(1, 0) = 1.0;
  m3.C(2, 1) = 1.0;
  EsoChannel p_and_pv{1, 0.01, 0.0};
  p_and_pv.rows = 2;
  cfg.channels = {EsoChannel{0, 0.05, 0.0}, p_and_pv};
  EXPECT_NE(ThrowMessage([&] {
              Eso(m3, cfg);
            }).find("sensor channel 1 has 2 rows and sees the same part of the state"),
            std::string::npos);
}

// A velocity sensor (ch 0, one row, 50 Hz: odometry) and a position + velocity sensor (ch 1,
// two rows, y of size 2, 5 Hz: a GNSS fix with its Doppler velocity), C = [v; p; v]. Rule 2:
// the velocity channel places the first two eigenvalues on (v, d); rule 5: the two-row channel
// places the third on what it adds (p), its two rows restricted to that block placed together.
ControllerConfig MultiRowUnitConfig() {
  ControllerConfig c = FusedUnitConfig();
  c.model.ny = 3;
  c.model.C.setZero(3, 3);
  c.model.C(0, 1) = 1.0;
  c.model.C(1, 0) = 1.0;
  c.model.C(2, 1) = 1.0;
  c.channel_rows = {0, 1};
  c.channel_sizes = {1, 2};
  c.channel_noise_density = {0.05 * 0.05 / 50.0, 0.5 * 0.5 / 5.0};
  c.channel_rate_hz = {50.0, 5.0};
  return c;
}

// The unit with a multi-row channel, on exact measurements of the mass coasting at 0.5 m/s
// (no command: the safe zero force), starting from the (p, v) sample: the estimate converges
// to the true (p, v, d = 0). The design is certified over its nominal fusion cycle and its
// error dynamics are block triangular (rule 2): the (v, d) block, corrected at 50 Hz with
// eigenvalues -8 and -6 rad/s, is exact to 1e-4 after 10 s (exp(-6 * 10) of 0.5 m/s, with room
// for round-off). The position block is corrected once per 200 ms, at the -1.5 rad/s mapped
// over the 7 ms to the next velocity sample (factor exp(-1.5 * 0.007) = 0.99 per cycle, a time
// constant of ~19 s): its error (from the initial velocity error) only has to shrink from 5 s to
// 10 s and stay within 1 cm. Then a wrong y size on either channel (1 on the two-row ch 1, 2 on
// the one-row ch 0) is refused as kWrongSize, counted, and changes nothing.
TEST(MultiRate, MultiRowChannelFusesAndRefusesTheWrongSizePerChannel) {
  const ControllerConfig cfg = MultiRowUnitConfig();
  EXPECT_TRUE(CertifyDesign(cfg).certified) << CertifyDesign(cfg).message;
  ControllerUnit u(cfg);
  EXPECT_EQ(u.ChannelSize(0), 1);
  EXPECT_EQ(u.ChannelSize(1), 2);
  const auto p = [](std::int64_t t) { return 1.0 + 0.5 * static_cast<double>(t) * 1e-6; };
  std::vector<MeasurementIn> stream;
  for (std::int64_t t = 0; t <= 10000000; t += 200000) {
    MeasurementIn m = On(1, t, 0.0);
    m.y = VecY(2);
    m.y << p(t), 0.5;
    stream.push_back(m);
  }
  for (std::int64_t t = 7000; t <= 10000000; t += 20000) stream.push_back(On(0, t, 0.5));
  std::stable_sort(stream.begin(), stream.end(),
                   [](const MeasurementIn& a, const MeasurementIn& b) { return a.t_us < b.t_us; });
  double e_p_5s = 0.0;
  for (const MeasurementIn& m : stream) {
    ASSERT_EQ(u.Feed(m).status, Status::kOk) << m.t_us;
    if (m.t_us <= 5000000) e_p_5s = std::abs(u.estimate()(0) - p(m.t_us));
  }
  const std::int64_t stamp = u.last_stamp_us();
  const VecX x = u.estimate();
  EXPECT_LT(std::abs(x(0) - p(stamp)), e_p_5s);
  EXPECT_LT(std::abs(x(0) - p(stamp)), 0.01);
  EXPECT_NEAR(x(1), 0.5, 1e-4);
  EXPECT_NEAR(x(2), 0.0, 1e-4 * 50.0);                             // a force [N] on 50 kg
  MeasurementIn short_y = On(1, stamp + 20000, p(stamp + 20000));  // y of size 1 on ch 1
  EXPECT_EQ(u.Feed(short_y).status, Status::kWrongSize);
  MeasurementIn long_y = On(0, stamp + 20000, 0.0);  // y of size 2 on ch 0
  long_y.y = VecY::Constant(2, p(stamp + 20000));
  EXPECT_EQ(u.Feed(long_y).status, Status::kWrongSize);
  EXPECT_EQ(u.counters().rejected_wrong_size, 2u);
  EXPECT_EQ(u.counters().accepted, stream.size());
  EXPECT_EQ(u.last_stamp_us(), stamp);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(u.estimate()(i), x(i));
  // A checkpoint's wire form carries one y per entry: a multi-row unit refuses to restore one.
  ControllerUnit v(cfg);
  const RestoreResult r = v.Restore(u.Snapshot(), stamp);
  EXPECT_FALSE(r.ok());
  EXPECT_NE(r.detail.find("multi-row sensor channels are not supported yet"), std::string::npos)
      << r.detail;
  // And the configuration is checked: sizes per channel, within C.
  ControllerConfig bad = cfg;
  bad.channel_sizes = {1, 3};
  EXPECT_NE(ThrowMessage([&] { ControllerUnit w(bad); }).find("channel_sizes[1] = 3: allowed 1..2"),
            std::string::npos);
  bad.channel_sizes = {2};
  EXPECT_NE(ThrowMessage([&] { ControllerUnit w(bad); }).find("channel_sizes: 1 entries for 2"),
            std::string::npos);
}

// The fused design cannot be certified channel by channel (the velocity channel alone leaves
// the position open loop: a mode at 1); the certificate checks the fusion cycle instead.
TEST(MultiRate, CertificateChecksTheFusionCycle) {
  ControllerConfig c = FusedUnitConfig();
  c.interval.max_interval_s = 0.5;
  const CertificateReport rep = CertifyDesign(c, 4);
  EXPECT_TRUE(rep.certified) << rep.message;
  ASSERT_FALSE(rep.points.empty());
  for (const FrozenLoop& p : rep.points) EXPECT_EQ(p.channel, -1);
  const FrozenLoop cyc = AnalyzeFrozenLoop(c, 0.02, -1);
  EXPECT_TRUE(cyc.stable);
  EXPECT_LT(cyc.radius, 1.0);
  // One channel alone is the paper's frozen loop (and still reachable by index).
  EXPECT_EQ(AnalyzeFrozenLoop(c, 0.02, 0).channel, 0);
  // With the nominal rates (case study 3: position 5 Hz, velocity 50 Hz) the cycle is the
  // hyperperiod's 11 measurements in stamp order; the design (partial channels: rules 2-3,
  // which do not use the rates) is certified on it too.
  c.channel_rate_hz = {5.0, 50.0};
  const CertificateReport rated = CertifyDesign(c, 4);
  EXPECT_TRUE(rated.certified) << rated.message;
}

}  // namespace
}  // namespace aemc::control
