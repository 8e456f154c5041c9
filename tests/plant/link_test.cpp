// Tests of the network impairment model (aemc/plant/link.h): statistics against their
// settings, reproducibility, trace.
#include "aemc/plant/link.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "stats.h"

namespace aemc::plant {
namespace {

using test::kSigmas;
using test::moments;

constexpr double kPi = 3.14159265358979323846;
constexpr int kN = 200000;
constexpr std::int64_t kPeriod_us = 10000;

/// Submits kN packets every 10 ms; returns the per-packet extra delay (s) of the first
/// delivery beyond the constant delay, for delivered packets.
std::vector<double> jitters(Link& link) {
  std::vector<double> out;
  for (int i = 0; i < kN; ++i) {
    const std::int64_t t = i * kPeriod_us;
    const Deliveries d = link.submit(t, static_cast<std::uint64_t>(i));
    if (!d.empty()) {
      out.push_back(static_cast<double>(d[0] - t) * 1e-6 - link.config().delay_s);
    }
  }
  return out;
}

TEST(PlantLink, NoImpairmentsDeliversAtTheSendTime) {
  Link link(LinkConfig{});
  for (int i = 0; i < 100; ++i) {
    const Deliveries d = link.submit(1000 * i, static_cast<std::uint64_t>(i));
    ASSERT_EQ(d.size(), 1U);
    EXPECT_EQ(d[0], 1000 * i);
  }
}

TEST(PlantLink, ConstantDelayIsExact) {
  // The paper's 0.83 s: 830000 us on every packet.
  LinkConfig c;
  c.delay_s = 0.83;
  Link link(c);
  for (int i = 0; i < 1000; ++i) {
    const Deliveries d = link.submit(40000 * i, static_cast<std::uint64_t>(i));
    ASSERT_EQ(d.size(), 1U);
    EXPECT_EQ(d[0], 40000 * i + 830000);
  }
}

TEST(PlantLink, BernoulliLossRateWithinFourSigma) {
  // Binomial: se = sqrt(p (1 - p) / n) = 6.7e-4 for p = 0.1, n = 2e5.
  for (double p : {0.0, 0.1, 0.5, 1.0}) {
    LinkConfig c;
    c.loss.kind = LossKind::kBernoulli;
    c.loss.p = p;
    c.trace = false;
    Link link(c);
    for (int i = 0; i < kN; ++i) link.submit(i * kPeriod_us, static_cast<std::uint64_t>(i));
    const double rate = static_cast<double>(link.counters().dropped) / kN;
    EXPECT_NEAR(rate, p, kSigmas * std::sqrt(p * (1.0 - p) / kN) + 1e-12) << p;
    EXPECT_EQ(link.counters().delivered + link.counters().dropped, static_cast<std::uint64_t>(kN));
    EXPECT_TRUE(link.trace().empty());
  }
}

/// Long-run variance of the loss indicator mean of a Gilbert-Elliott chain, times n:
/// r (1 - r) + 2 (l_B - l_G)^2 pi_B pi_G lambda / (1 - lambda), lambda = 1 - p_gb - p_bg
/// (the state indicator's autocorrelation at lag j is lambda^j).
double ge_variance_times_n(const LossConfig& l) {
  const double r = l.mean_loss_rate();
  const double pi_b = l.p_good_to_bad / (l.p_good_to_bad + l.p_bad_to_good);
  const double lambda = 1.0 - l.p_good_to_bad - l.p_bad_to_good;
  const double dl = l.loss_in_bad - l.loss_in_good;
  return r * (1.0 - r) + 2.0 * dl * dl * pi_b * (1.0 - pi_b) * lambda / (1.0 - lambda);
}

TEST(PlantLink, GilbertLossRateAndBurstLengthMatchTheFormulas) {
  // Simple Gilbert (loss 0 in Good, 1 in Bad), p_gb = 0.05, p_bg = 0.3: mean loss
  // 0.05 / 0.35 = 0.142857, mean burst 1 / 0.3 = 3.333 packets. Burst lengths are geometric
  // (variance (1 - p_bg) / p_bg^2), so se(mean burst) = sqrt(7.78 / bursts).
  LinkConfig c;
  c.loss.kind = LossKind::kGilbertElliott;
  c.loss.p_good_to_bad = 0.05;
  c.loss.p_bad_to_good = 0.3;
  c.loss.loss_in_good = 0.0;
  c.loss.loss_in_bad = 1.0;
  ASSERT_DOUBLE_EQ(c.loss.mean_loss_rate(), 0.05 / 0.35);
  ASSERT_DOUBLE_EQ(c.loss.mean_bad_run(), 1.0 / 0.3);
  Link link(c);
  std::vector<double> bursts;
  int run = 0;
  for (int i = 0; i < kN; ++i) {
    const bool lost = link.submit(i * kPeriod_us, static_cast<std::uint64_t>(i)).empty();
    if (lost) {
      ++run;
    } else if (run > 0) {
      bursts.push_back(run);
      run = 0;
    }
  }
  const double rate = static_cast<double>(link.counters().dropped) / kN;
  EXPECT_NEAR(rate, c.loss.mean_loss_rate(), kSigmas * std::sqrt(ge_variance_times_n(c.loss) / kN));
  const auto m = moments(bursts);
  const double burst_var = (1.0 - 0.3) / (0.3 * 0.3);
  EXPECT_NEAR(m.mean, 1.0 / 0.3, kSigmas * std::sqrt(burst_var / m.n));
  EXPECT_NEAR(m.var, burst_var, kSigmas * m.var_se);
}

TEST(PlantLink, GilbertElliottLossRateMatchesTheFormula) {
  // loss 0.01 in Good, 0.6 in Bad, p_gb = 0.02, p_bg = 0.1:
  // (0.1 * 0.01 + 0.02 * 0.6) / 0.12 = 0.108333.
  LinkConfig c;
  c.loss.kind = LossKind::kGilbertElliott;
  c.loss.p_good_to_bad = 0.02;
  c.loss.p_bad_to_good = 0.1;
  c.loss.loss_in_good = 0.01;
  c.loss.loss_in_bad = 0.6;
  c.seed = 3;
  ASSERT_NEAR(c.loss.mean_loss_rate(), 0.013 / 0.12, 1e-15);
  Link link(c);
  std::vector<double> bad_runs;
  int run = 0;
  for (int i = 0; i < kN; ++i) link.submit(i * kPeriod_us, static_cast<std::uint64_t>(i));
  std::uint64_t lost_good = 0, lost_bad = 0, good = 0, bad = 0;
  for (const LinkTraceEntry& e : link.trace()) {
    (e.ge_bad ? bad : good) += 1;
    if (e.reason == DropReason::kGoodState) ++lost_good;
    if (e.reason == DropReason::kBadState) ++lost_bad;
    if (e.ge_bad) {
      ++run;
    } else if (run > 0) {
      bad_runs.push_back(run);
      run = 0;
    }
  }
  const double rate = static_cast<double>(link.counters().dropped) / kN;
  EXPECT_NEAR(rate, c.loss.mean_loss_rate(), kSigmas * std::sqrt(ge_variance_times_n(c.loss) / kN));
  EXPECT_EQ(lost_good + lost_bad, link.counters().dropped);
  // Per-state loss probabilities are Bernoulli given the state.
  const double gd = static_cast<double>(good), bd = static_cast<double>(bad);
  EXPECT_NEAR(static_cast<double>(lost_good) / gd, 0.01, kSigmas * std::sqrt(0.01 * 0.99 / gd));
  EXPECT_NEAR(static_cast<double>(lost_bad) / bd, 0.6, kSigmas * std::sqrt(0.6 * 0.4 / bd));
  // Sojourn in Bad: geometric with mean 1 / p_bg = 10, variance 0.9 / 0.01 = 90.
  const auto m = moments(bad_runs);
  EXPECT_NEAR(m.mean, 10.0, kSigmas * std::sqrt(90.0 / m.n));
}

TEST(PlantLink, UniformJitterMeanAndVariance) {
  // U[0, a], a = 20 ms: mean a / 2, variance a^2 / 12; fourth central moment a^4 / 80 gives
  // se(var) = sqrt((a^4/80 - a^4/144) / n). Rounding to 1 us adds variance 1/12 us^2, far
  // below the bound.
  LinkConfig c;
  c.delay_s = 0.1;
  c.jitter.kind = JitterKind::kUniform;
  c.jitter.max_s = 0.02;
  Link link(c);
  const auto x = jitters(link);
  const auto m = moments(x);
  const double a = 0.02;
  EXPECT_NEAR(m.mean, a / 2.0, kSigmas * std::sqrt(a * a / 12.0 / m.n));
  const double a4 = a * a * a * a;
  EXPECT_NEAR(m.var, a * a / 12.0, kSigmas * std::sqrt((a4 / 80.0 - a4 / 144.0) / m.n));
  for (double v : x) {
    ASSERT_GE(v, -0.5e-6);
    ASSERT_LE(v, a + 0.5e-6);
  }
}

/// Mean and variance of N(mu, sigma^2) conditioned on x >= 0:
/// alpha = -mu / sigma, lambda = phi(alpha) / (1 - Phi(alpha)),
/// mean = mu + sigma lambda, var = sigma^2 (1 + alpha lambda - lambda^2).
void truncated_normal(double mu, double sigma, double& mean, double& var) {
  const double alpha = -mu / sigma;
  const double phi = std::exp(-0.5 * alpha * alpha) / std::sqrt(2.0 * kPi);
  const double tail = 0.5 * std::erfc(alpha / std::sqrt(2.0));
  const double lambda = phi / tail;
  mean = mu + sigma * lambda;
  var = sigma * sigma * (1.0 + alpha * lambda - lambda * lambda);
}

TEST(PlantLink, TruncatedNormalJitterMeanAndVariance) {
  // mean 0: half-normal, mean sigma sqrt(2/pi), var sigma^2 (1 - 2/pi); mean 5 ms,
  // sigma 10 ms: the general truncated-normal formulas above.
  for (double mu : {0.0, 0.005}) {
    LinkConfig c;
    c.jitter.kind = JitterKind::kNormal;
    c.jitter.mean_s = mu;
    c.jitter.sigma_s = 0.01;
    Link link(c);
    const auto x = jitters(link);
    const auto m = moments(x);
    double mean = 0.0, var = 0.0;
    truncated_normal(mu, 0.01, mean, var);
    if (mu == 0.0) {
      EXPECT_NEAR(mean, 0.01 * std::sqrt(2.0 / kPi), 1e-15);
    }
    EXPECT_NEAR(m.mean, mean, kSigmas * std::sqrt(var / m.n)) << mu;
    EXPECT_NEAR(m.var, var, kSigmas * m.var_se) << mu;
    for (double v : x) ASSERT_GE(v, 0.0);
  }
}

TEST(PlantLink, ParetoJitterMeanAndTail) {
  // Pareto I, scale 1 ms, shape 3: mean 1.5 ms, variance scale^2 * 3 / 4, and
  // P(X > 2 scale) = 2^-3 = 0.125 (binomial se).
  LinkConfig c;
  c.jitter.kind = JitterKind::kPareto;
  c.jitter.scale_s = 0.001;
  c.jitter.shape = 3.0;
  Link link(c);
  const auto x = jitters(link);
  const auto m = moments(x);
  EXPECT_NEAR(m.mean, 0.0015, kSigmas * std::sqrt(0.75e-6 / m.n));
  double above = 0.0;
  for (double v : x) {
    ASSERT_GE(v, 0.001 - 0.5e-6);
    above += v > 0.002 ? 1.0 : 0.0;
  }
  EXPECT_NEAR(above / m.n, 0.125, kSigmas * std::sqrt(0.125 * 0.875 / m.n));
}

TEST(PlantLink, ReorderingHoldsPacketsBackSoLaterOnesOvertake) {
  // p = 0.1, extra 50 ms, sent every 10 ms: a held packet is overtaken by the next four.
  LinkConfig c;
  c.delay_s = 0.2;
  c.reorder_probability = 0.1;
  c.reorder_extra_s = 0.05;
  Link link(c);
  std::int64_t inversions = 0;
  std::int64_t last_delivery = -1;
  for (int i = 0; i < kN; ++i) {
    const std::int64_t t = i * kPeriod_us;
    const Deliveries d = link.submit(t, static_cast<std::uint64_t>(i));
    ASSERT_EQ(d.size(), 1U);
    const bool held = link.trace().back().reordered;
    EXPECT_EQ(d[0], t + (held ? 250000 : 200000));
    if (d[0] < last_delivery) ++inversions;
    last_delivery = std::max(last_delivery, d[0]);
  }
  const double rate = static_cast<double>(link.counters().reordered) / kN;
  EXPECT_NEAR(rate, 0.1, kSigmas * std::sqrt(0.1 * 0.9 / kN));
  EXPECT_GT(inversions, 0);
}

TEST(PlantLink, DuplicatesGetIndependentJitter) {
  // p = 0.2: binomial bound on the duplicated fraction; the copy's jitter is independent of
  // the original's, so their sample correlation is within 4 / sqrt(n) of 0.
  LinkConfig c;
  c.delay_s = 0.05;
  c.jitter.kind = JitterKind::kUniform;
  c.jitter.max_s = 0.01;
  c.duplicate_probability = 0.2;
  Link link(c);
  std::vector<double> j0, j1;
  for (int i = 0; i < kN; ++i) {
    const std::int64_t t = i * kPeriod_us;
    const Deliveries d = link.submit(t, static_cast<std::uint64_t>(i));
    ASSERT_GE(d.size(), 1U);
    if (d.size() == 2) {
      j0.push_back(static_cast<double>(d[0] - t - 50000));
      j1.push_back(static_cast<double>(d[1] - t - 50000));
    }
  }
  const double n = static_cast<double>(j0.size());
  EXPECT_NEAR(n / kN, 0.2, kSigmas * std::sqrt(0.2 * 0.8 / kN));
  EXPECT_EQ(link.counters().duplicated, j0.size());
  EXPECT_EQ(link.counters().delivered, static_cast<std::uint64_t>(kN) + j0.size());
  const auto m0 = moments(j0), m1 = moments(j1);
  double cov = 0.0;
  for (std::size_t i = 0; i < j0.size(); ++i) cov += (j0[i] - m0.mean) * (j1[i] - m1.mean);
  const double r = cov / (n - 1.0) / std::sqrt(m0.var * m1.var);
  EXPECT_NEAR(r, 0.0, kSigmas / std::sqrt(n));
  EXPECT_NEAR(m1.mean, 5000.0, kSigmas * std::sqrt(1e8 / 12.0 / n));  // copy: U[0, 10 ms] too
}

LinkConfig everything(std::uint64_t seed, double loss_p) {
  LinkConfig c;
  c.delay_s = 0.83;
  c.jitter.kind = JitterKind::kNormal;
  c.jitter.mean_s = 0.002;
  c.jitter.sigma_s = 0.004;
  c.loss.kind = LossKind::kBernoulli;
  c.loss.p = loss_p;
  c.reorder_probability = 0.05;
  c.reorder_extra_s = 0.03;
  c.duplicate_probability = 0.05;
  c.seed = seed;
  return c;
}

TEST(PlantLink, SameSeedGivesTheSameDecisions) {
  Link a(everything(7, 0.2)), b(everything(7, 0.2)), other(everything(8, 0.2));
  bool differs = false;
  for (int i = 0; i < 20000; ++i) {
    const auto da = a.submit(i * 40000, static_cast<std::uint64_t>(i));
    const auto db = b.submit(i * 40000, static_cast<std::uint64_t>(i));
    const auto dc = other.submit(i * 40000, static_cast<std::uint64_t>(i));
    ASSERT_EQ(da.size(), db.size());
    for (std::size_t k = 0; k < da.size(); ++k) ASSERT_EQ(da[k], db[k]);
    ASSERT_EQ(a.trace().back().jitter_s, b.trace().back().jitter_s);
    differs = differs || da.size() != dc.size() || (da.size() > 0 && da[0] != dc[0]);
  }
  EXPECT_TRUE(differs);
  std::ostringstream csv_a, csv_b;
  a.write_trace_csv(csv_a);
  b.write_trace_csv(csv_b);
  EXPECT_EQ(csv_a.str(), csv_b.str());
}

TEST(PlantLink, LossSettingDoesNotShiftTheOtherStreams) {
  // Common random numbers: the jitter, reorder and duplicate decisions of every packet are the
  // same whatever the loss rate.
  Link low(everything(7, 0.0)), high(everything(7, 0.5));
  for (int i = 0; i < 5000; ++i) {
    low.submit(i * 40000, static_cast<std::uint64_t>(i));
    high.submit(i * 40000, static_cast<std::uint64_t>(i));
    const LinkTraceEntry& l = low.trace().back();
    const LinkTraceEntry& h = high.trace().back();
    ASSERT_EQ(l.jitter_s, h.jitter_s);
    if (!h.dropped) {
      ASSERT_EQ(l.deliveries.count, h.deliveries.count);
      ASSERT_EQ(l.deliveries.t_us[0], h.deliveries.t_us[0]);
    }
  }
  EXPECT_GT(high.counters().dropped, 2000U);
  EXPECT_EQ(low.counters().dropped, 0U);
}

TEST(PlantLink, TraceCsvHasOneRowPerPacketWithTheDecisions) {
  LinkConfig c;
  c.delay_s = 0.01;
  c.loss.kind = LossKind::kGilbertElliott;
  c.loss.p_good_to_bad = 0.3;
  c.loss.p_bad_to_good = 0.3;
  c.duplicate_probability = 0.3;
  Link link(c);
  for (int i = 0; i < 200; ++i) link.submit(1000 * i, static_cast<std::uint64_t>(100 + i));
  std::ostringstream os;
  link.write_trace_csv(os);
  std::istringstream is(os.str());
  std::string line;
  std::getline(is, line);
  EXPECT_EQ(line,
            "packet_id,t_send_us,dropped,reason,ge_state,reordered,duplicated,n_deliveries,"
            "t_deliver0_us,t_deliver1_us,jitter0_s,jitter1_s");
  int rows = 0, dropped_rows = 0, dup_rows = 0;
  while (std::getline(is, line)) {
    const LinkTraceEntry& e = link.trace()[static_cast<std::size_t>(rows)];
    const std::string prefix = std::to_string(e.packet_id) + "," + std::to_string(e.t_send_us);
    EXPECT_EQ(line.rfind(prefix, 0), 0U) << line;
    if (e.dropped) {
      ++dropped_rows;
      EXPECT_NE(line.find(",1,loss_ge_bad,bad,0,0,0,,,"), std::string::npos) << line;
    } else if (e.duplicated) {
      ++dup_rows;
      EXPECT_NE(line.find(",2," + std::to_string(e.deliveries[0]) + "," +
                          std::to_string(e.deliveries[1]) + ","),
                std::string::npos)
          << line;
    }
    ++rows;
  }
  EXPECT_EQ(rows, 200);
  EXPECT_GT(dropped_rows, 0);
  EXPECT_GT(dup_rows, 0);
}

std::string error_of(const LinkConfig& c) {
  try {
    Link link(c);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(PlantLink, BadConfigNamesTheField) {
  LinkConfig c;
  c.delay_s = -0.1;
  EXPECT_EQ(error_of(c), "link.delay_s = -0.1 is outside the allowed range [0, 1e+06]");
  c = LinkConfig{};
  c.loss.kind = LossKind::kBernoulli;
  c.loss.p = 1.5;
  EXPECT_EQ(error_of(c), "link.loss.p = 1.5 is outside the allowed range [0, 1]");
  c = LinkConfig{};
  c.loss.kind = LossKind::kGilbertElliott;
  c.loss.p_bad_to_good = -0.2;
  EXPECT_NE(error_of(c).find("link.loss.p_bad_to_good = -0.2"), std::string::npos);
  c = LinkConfig{};
  c.jitter.kind = JitterKind::kPareto;
  c.jitter.scale_s = 0.001;
  EXPECT_NE(error_of(c).find("link.jitter.shape = 0"), std::string::npos);
  c = LinkConfig{};
  c.jitter.kind = JitterKind::kNormal;
  c.jitter.sigma_s = std::nan("");
  EXPECT_NE(error_of(c).find("link.jitter.sigma_s = nan"), std::string::npos);
  c = LinkConfig{};
  c.duplicate_probability = 2.0;
  EXPECT_NE(error_of(c).find("link.duplicate_probability = 2"), std::string::npos);
  EXPECT_EQ(error_of(LinkConfig{}), "");
}

}  // namespace
}  // namespace aemc::plant

namespace aemc::plant {
namespace {

// The command-line overrides: the burst model's mean loss rate and mean burst length are the
// requested ones (LossConfig's own formulas), and zero means "no impairment".
TEST(PlantLinkOverrides, BurstBernoulliAndJitter) {
  LinkConfig l;
  SetBurstLoss(&l, 0.2, 4.0);
  EXPECT_EQ(l.loss.kind, LossKind::kGilbertElliott);
  EXPECT_NEAR(l.loss.mean_loss_rate(), 0.2, 1e-12);
  EXPECT_NEAR(l.loss.mean_bad_run(), 4.0, 1e-12);
  SetBernoulliLoss(&l, 0.3);
  EXPECT_EQ(l.loss.kind, LossKind::kBernoulli);
  EXPECT_NEAR(l.loss.mean_loss_rate(), 0.3, 1e-12);
  SetBernoulliLoss(&l, 0.0);
  EXPECT_EQ(l.loss.kind, LossKind::kNone);
  SetUniformJitter(&l, 0.01);
  EXPECT_EQ(l.jitter.kind, JitterKind::kUniform);
  EXPECT_EQ(l.jitter.max_s, 0.01);
  SetUniformJitter(&l, 0.0);
  EXPECT_EQ(l.jitter.kind, JitterKind::kNone);
  l.validate();
}

}  // namespace
}  // namespace aemc::plant
