// Tests of the Table I rotary plant with encoder and wrapping stamp timer (aemc/plant/rotary.h).
#include "aemc/plant/rotary.h"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

namespace aemc::plant {
namespace {

constexpr double kStep = 52.4e-3;  // Table I delta-theta

// Stamp expected from the analytic time: floor(t / 0.1 ms) mod 2^bits.
std::uint32_t expected_raw(double t_s, int bits = 16) {
  const auto ticks = static_cast<std::uint64_t>(std::floor(t_s * 1e4));
  return static_cast<std::uint32_t>(ticks & ((std::uint64_t{1} << bits) - 1U));
}

// True if t_s is within 1e-6 us of a whole microsecond, where floor() of the plant's rounded
// time could legitimately differ by one from floor() of the analytic value.
bool near_whole_us(double t_s) {
  const double us = t_s * 1e6;
  return std::fabs(us - std::round(us)) < 1e-6;
}

TEST(RotaryPlant, DefaultsAreTableI) {
  const RotaryPlantConfig c;
  EXPECT_EQ(c.inertia_kg_m2, 0.01);
  EXPECT_EQ(c.encoder_step_rad, 52.4e-3);
  EXPECT_EQ(c.timer_bits, 16);
  EXPECT_EQ(c.timer_base_us, 100);
}

TEST(RotaryPlant, TicksAtTheAnalyticCrossingTimeUnderConstantTorqueFromRest) {
  // theta = u t^2 / (2 J) reaches k dtheta at t_k = sqrt(2 k dtheta J / u).
  RotaryPlantConfig c;
  c.longest_wait_us = 0;
  RotaryPlant plant(c);
  const double u = 0.01;
  plant.set_torque(u);
  for (int k = 1; k <= 40; ++k) {
    const auto e = plant.next_event(100000000);
    ASSERT_TRUE(e.has_value());
    const double t_k = std::sqrt(2.0 * k * kStep * 0.01 / u);
    EXPECT_EQ(e->kind, EncoderEventKind::kTickUp);
    EXPECT_EQ(e->count, k);
    EXPECT_DOUBLE_EQ(e->y_rad, k * kStep);
    EXPECT_NEAR(e->t_s, t_k, 1e-12);
    if (!near_whole_us(t_k)) {
      EXPECT_EQ(e->t_us, static_cast<std::int64_t>(std::floor(t_k * 1e6)));
      EXPECT_EQ(e->raw_counter, expected_raw(t_k));
    }
    EXPECT_NEAR(plant.true_state().theta_rad, k * kStep, 1e-15);
  }
}

TEST(RotaryPlant, LongestWaitEmitsFromStandstillThenTicksResumeOnTime) {
  // At rest with no torque: an event every 50 ms, count 0, stamp = t / 0.1 ms. Then torque
  // 0.01 N m from t = 0.2 s: first edge at 0.2 + sqrt(2 dtheta) s, and timeouts 50 ms after
  // the previous event in between.
  RotaryPlant plant(RotaryPlantConfig{});
  for (int i = 1; i <= 4; ++i) {
    const auto e = plant.next_event(10000000);
    ASSERT_TRUE(e.has_value());
    EXPECT_EQ(e->kind, EncoderEventKind::kTimeout);
    EXPECT_EQ(e->t_us, 50000 * i);
    EXPECT_EQ(e->count, 0);
    EXPECT_EQ(e->y_rad, 0.0);
    EXPECT_EQ(e->raw_counter, static_cast<std::uint32_t>(500 * i));
  }
  plant.set_torque(0.01);
  const double t1 = 0.2 + std::sqrt(2.0 * kStep);  // 0.5237 s
  std::vector<std::int64_t> timeouts;
  std::optional<EncoderEvent> e;
  while ((e = plant.next_event(10000000)) && e->kind == EncoderEventKind::kTimeout) {
    timeouts.push_back(e->t_us);
  }
  ASSERT_TRUE(e.has_value());
  EXPECT_EQ(e->kind, EncoderEventKind::kTickUp);
  EXPECT_NEAR(e->t_s, t1, 1e-12);
  ASSERT_EQ(timeouts.size(), 6U);  // 0.25, 0.30, ..., 0.50
  for (std::size_t i = 0; i < timeouts.size(); ++i) {
    EXPECT_EQ(timeouts[i], 250000 + 50000 * static_cast<std::int64_t>(i));
  }
  // The next timeout counts from the edge: floor(t1 in us) + 50 ms, if no edge comes first
  // (the second edge is at 0.2 + sqrt(4 dtheta) = 0.6578 s > 0.5737 s).
  e = plant.next_event(10000000);
  ASSERT_TRUE(e.has_value());
  EXPECT_EQ(e->kind, EncoderEventKind::kTimeout);
  EXPECT_EQ(e->t_us, static_cast<std::int64_t>(std::floor(t1 * 1e6)) + 50000);
  EXPECT_EQ(e->count, 1);
}

TEST(RotaryPlant, EdgesBothWaysWhenTheMotionReverses) {
  // omega0 = 1 rad/s, alpha = u / J = -1 rad/s^2: theta = t - t^2 / 2, peak 0.5 rad at 1 s.
  // Up through k dtheta at 1 - sqrt(1 - 2 k dtheta) for k = 1..9 (9 dtheta = 0.4716 < 0.5),
  // then down through k dtheta at 1 + sqrt(1 - 2 k dtheta) for k = 9..1, then below 0.
  RotaryPlantConfig c;
  c.omega0_rad_s = 1.0;
  c.longest_wait_us = 0;
  RotaryPlant plant(c);
  plant.set_torque(-0.01);
  for (int k = 1; k <= 9; ++k) {
    const auto e = plant.next_event(3000000);
    ASSERT_TRUE(e.has_value());
    EXPECT_EQ(e->kind, EncoderEventKind::kTickUp);
    EXPECT_EQ(e->count, k);
    EXPECT_NEAR(e->t_s, 1.0 - std::sqrt(1.0 - 2.0 * k * kStep), 1e-12);
  }
  for (int k = 9; k >= 0; --k) {
    const auto e = plant.next_event(3000000);
    ASSERT_TRUE(e.has_value());
    EXPECT_EQ(e->kind, EncoderEventKind::kTickDown);
    EXPECT_EQ(e->count, k - 1);
    EXPECT_DOUBLE_EQ(e->y_rad, (k - 1) * kStep);
    EXPECT_NEAR(e->t_s, 1.0 + std::sqrt(1.0 - 2.0 * k * kStep), 1e-12);
  }
  // Next: down through -dtheta at 1 + sqrt(1 + 2 dtheta) = 2.0497 s.
  const auto e = plant.next_event(3000000);
  ASSERT_TRUE(e.has_value());
  EXPECT_EQ(e->count, -2);
  EXPECT_NEAR(e->t_s, 1.0 + std::sqrt(1.0 + 2.0 * kStep), 1e-12);
}

TEST(RotaryPlant, TorqueSetAtAnEdgeActsFromTheExactEdgeTime) {
  // Torque 0.01 from rest, removed at the first edge t1 = sqrt(2 dtheta): then omega stays
  // at omega1 = t1 rad/s and the edges follow every dtheta / omega1 seconds after t1.
  RotaryPlantConfig c;
  c.longest_wait_us = 0;
  RotaryPlant plant(c);
  plant.set_torque(0.01);
  const auto first = plant.next_event(10000000);
  ASSERT_TRUE(first.has_value());
  const double t1 = std::sqrt(2.0 * kStep);
  ASSERT_NEAR(first->t_s, t1, 1e-12);
  plant.set_torque(0.0);
  for (int k = 1; k <= 100; ++k) {
    const auto e = plant.next_event(100000000);
    ASSERT_TRUE(e.has_value());
    EXPECT_NEAR(e->t_s, t1 + k * kStep / t1, 1e-11) << k;
  }
  EXPECT_NEAR(plant.true_state().omega_rad_s, t1, 1e-14);
}

TEST(RotaryPlant, StampCounterWrapsEvery6_5536s) {
  // Constant 0.95 rad/s, no torque: edges at t_k = k dtheta / 0.95 (55.158 ms apart, off the
  // microsecond grid except for k multiple of 19). The raw stamp floor(t / 0.1 ms) mod 65536
  // wraps once, between edge 118 (6.50863 s, raw 65086) and edge 119 (6.56379 s,
  // raw 65637 - 65536 = 101), and adding 65536 per wrap recovers floor(t / 0.1 ms).
  RotaryPlantConfig c;
  c.omega0_rad_s = 0.95;
  c.longest_wait_us = 0;
  RotaryPlant plant(c);
  std::uint32_t prev = 0;
  int wraps = 0;
  for (int k = 1; k <= 200; ++k) {
    const auto e = plant.next_event(20000000);
    ASSERT_TRUE(e.has_value());
    const double t_k = k * kStep / 0.95;
    ASSERT_NEAR(e->t_s, t_k, 1e-12);
    if (!near_whole_us(t_k)) {
      EXPECT_EQ(e->raw_counter, expected_raw(t_k)) << k;
    }
    if (e->raw_counter < prev) {
      ++wraps;
      EXPECT_EQ(k, 119);
      EXPECT_EQ(prev, 65086U);
      EXPECT_EQ(e->raw_counter, 101U);
    }
    const std::int64_t unwrapped = wraps * 65536LL + e->raw_counter;
    EXPECT_EQ(unwrapped, e->t_us / 100) << k;
    prev = e->raw_counter;
  }
  EXPECT_EQ(wraps, 1);  // edge 200 is at 11.03 s < 2 * 6.5536 s
}

TEST(RotaryPlant, TimerBitsAndBaseAreSettings) {
  // 8 bits at 1 ms: wraps every 256 ms. Timeouts every 50 ms from standstill:
  // raw = (t / 1 ms) mod 256: 50, 100, 150, 200, 250, 300 - 256 = 44.
  RotaryPlantConfig c;
  c.timer_bits = 8;
  c.timer_base_us = 1000;
  RotaryPlant plant(c);
  const std::uint32_t expected[] = {50, 100, 150, 200, 250, 44};
  for (std::uint32_t raw : expected) {
    const auto e = plant.next_event(1000000);
    ASSERT_TRUE(e.has_value());
    EXPECT_EQ(e->raw_counter, raw);
  }
  EXPECT_EQ(plant.raw_counter_at(256000), 0U);
  EXPECT_EQ(plant.raw_counter_at(255999), 255U);
}

TEST(RotaryPlant, LimitAndEdgeExactlyAtTheLimit) {
  // omega0 = dtheta rad/s: the first edge is at exactly 1 s (c = -dtheta, w = dtheta).
  RotaryPlantConfig c;
  c.omega0_rad_s = kStep;
  c.longest_wait_us = 0;
  RotaryPlant plant(c);
  EXPECT_FALSE(plant.next_event(500000).has_value());
  EXPECT_EQ(plant.now_us(), 500000);
  EXPECT_NEAR(plant.true_state().theta_rad, 0.5 * kStep, 1e-15);
  EXPECT_FALSE(plant.next_event(500000).has_value());  // not after now: nothing to do
  EXPECT_FALSE(plant.next_event(100).has_value());     // in the past: nothing to do
  const auto e = plant.next_event(1000000);
  ASSERT_TRUE(e.has_value());
  EXPECT_EQ(e->t_us, 1000000);
  EXPECT_EQ(e->count, 1);
  EXPECT_FALSE(plant.next_event(1000000).has_value());
}

TEST(RotaryPlant, StartingOnABoundaryDoesNotChatter) {
  // theta0 = 3 dtheta exactly, at rest, no torque: count 3, and no edge ever fires (only
  // timeouts), although the angle sits on the boundary.
  RotaryPlantConfig c;
  c.theta0_rad = 3.0 * kStep;
  RotaryPlant plant(c);
  EXPECT_EQ(plant.true_state().count, 3);
  for (int i = 0; i < 20; ++i) {
    const auto e = plant.next_event(2000000);
    ASSERT_TRUE(e.has_value());
    EXPECT_EQ(e->kind, EncoderEventKind::kTimeout);
    EXPECT_EQ(e->count, 3);
  }
  // A small negative torque moves it below at once: down edge at the current time.
  plant.set_torque(-1e-6);
  const auto e = plant.next_event(2000000);
  ASSERT_TRUE(e.has_value());
  EXPECT_EQ(e->kind, EncoderEventKind::kTickDown);
  EXPECT_EQ(e->count, 2);
  EXPECT_EQ(e->t_us, 1000000);
}

TEST(RotaryPlant, DisturbanceTorqueAndTrueInertiaDriveTheEdges) {
  // True J = 0.02 (mismatch against the nominal 0.01), no command, a disturbance step of
  // 0.01 N m at t0 = 0.1 s: alpha = 0.5 rad/s^2 from t0, so edge k at t0 + sqrt(2 k dtheta / 0.5).
  RotaryPlantConfig c;
  c.inertia_kg_m2 = 0.02;
  c.longest_wait_us = 0;
  c.disturbance.steps.push_back({0.1, 0.01});
  RotaryPlant plant(c);
  for (int k = 1; k <= 10; ++k) {
    const auto e = plant.next_event(10000000);
    ASSERT_TRUE(e.has_value());
    EXPECT_NEAR(e->t_s, 0.1 + std::sqrt(2.0 * k * kStep / 0.5), 1e-12) << k;
  }
  EXPECT_EQ(plant.true_state().disturbance_Nm, 0.01);
}

TEST(RotaryPlant, TorqueNoiseIsHeldWithPowerOverStepVariance) {
  // Band-limited torque noise, power 1e-9 at a 1 ms step: variance 1e-6 (N m)^2 per interval;
  // normal, so se(var) = var sqrt(2 / (n - 1)).
  RotaryPlantConfig c;
  c.actuator_noise_power = 1e-9;
  c.longest_wait_us = 0;
  c.encoder_step_rad = 1e3;  // start mid-step: no edges, the loop only visits the noise grid
  c.theta0_rad = 500.0;
  RotaryPlant plant(c);
  std::vector<double> n;
  for (std::int64_t k = 1; k <= 20000; ++k) {
    ASSERT_FALSE(plant.next_event(k * 1000 - 400).has_value());
    const double mid = plant.true_state().actuator_noise_Nm;
    ASSERT_FALSE(plant.next_event(k * 1000 - 1).has_value());
    ASSERT_EQ(plant.true_state().actuator_noise_Nm, mid);  // held within the interval
    ASSERT_FALSE(plant.next_event(k * 1000).has_value());
    n.push_back(mid);
  }
  double sum = 0.0, sum2 = 0.0;
  for (double v : n) {
    sum += v;
    sum2 += v * v;
  }
  const double count = static_cast<double>(n.size());
  const double mean = sum / count;
  const double var = (sum2 - count * mean * mean) / (count - 1.0);
  EXPECT_NEAR(mean, 0.0, 4.0 * std::sqrt(1e-6 / count));
  EXPECT_NEAR(var, 1e-6, 4.0 * 1e-6 * std::sqrt(2.0 / (count - 1.0)));
}

std::vector<EncoderEvent> noisy_run(std::uint64_t seed) {
  RotaryPlantConfig c;
  c.actuator_noise_power = 1e-7;
  c.seed = seed;
  c.disturbance.sinusoids.push_back({2e-3, 0.5, 0.0});
  RotaryPlant plant(c);
  std::vector<EncoderEvent> out;
  while (auto e = plant.next_event(3000000)) {
    out.push_back(*e);
    plant.set_torque(0.01 - 0.02 * e->y_rad);
  }
  return out;
}

TEST(RotaryPlant, SameSeedIsBitIdentical) {
  const auto a = noisy_run(5), b = noisy_run(5), c = noisy_run(6);
  ASSERT_EQ(a.size(), b.size());
  ASSERT_GT(a.size(), 50U);
  bool differs = a.size() != c.size();
  for (std::size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a[i].t_s, b[i].t_s) << i;
    ASSERT_EQ(a[i].count, b[i].count);
    ASSERT_EQ(a[i].raw_counter, b[i].raw_counter);
    if (i < c.size()) differs = differs || a[i].t_s != c[i].t_s;
  }
  EXPECT_TRUE(differs);
}

TEST(RotaryPlant, PerEventCallsNeverThrow) {
  RotaryPlant plant(RotaryPlantConfig{});
  ASSERT_TRUE(plant.set_torque(0.5));
  EXPECT_FALSE(plant.set_torque(std::nan("")));
  EXPECT_EQ(plant.true_state().torque_Nm, 0.5);
}

std::string error_of(const RotaryPlantConfig& c) {
  try {
    RotaryPlant plant(c);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(RotaryPlant, BadConfigNamesTheField) {
  RotaryPlantConfig c;
  c.timer_bits = 33;
  EXPECT_EQ(error_of(c), "rotary.timer_bits = 33 is outside the allowed range [1, 32]");
  c = RotaryPlantConfig{};
  c.encoder_step_rad = -0.01;
  EXPECT_NE(error_of(c).find("rotary.encoder_step_rad = -0.01"), std::string::npos);
  c = RotaryPlantConfig{};
  c.longest_wait_us = -1;
  EXPECT_NE(error_of(c).find("rotary.longest_wait_us = -1"), std::string::npos);
  c = RotaryPlantConfig{};
  c.inertia_kg_m2 = 0.0;
  EXPECT_NE(error_of(c).find("rotary.inertia_kg_m2 = 0"), std::string::npos);
  EXPECT_EQ(error_of(RotaryPlantConfig{}), "");
}

}  // namespace
}  // namespace aemc::plant
