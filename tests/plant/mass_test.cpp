// Tests of the Table II mass plant (aemc/plant/mass.h).
#include "aemc/plant/mass.h"

#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "stats.h"

namespace aemc::plant {
namespace {

using test::kSigmas;
using test::moments;

constexpr double kPi = 3.14159265358979323846;

MassPlantConfig noiseless(double mass_kg = 50.0) {
  MassPlantConfig c;
  c.mass_kg = mass_kg;
  c.actuator_noise_power = 0.0;
  c.sensor_noise_power = 0.0;
  return c;
}

double us_to_s(std::int64_t t_us) { return static_cast<double>(t_us) * 1e-6; }

TEST(MassPlant, DefaultsAreTableII) {
  const MassPlantConfig c;
  EXPECT_EQ(c.mass_kg, 50.0);
  EXPECT_EQ(c.actuator_noise_power, 100e-6);
  EXPECT_EQ(c.sensor_noise_power, 100e-3);
  EXPECT_EQ(c.sample_period_us, 40000);
  // Band-limited reading: variance = power / sample time.
  EXPECT_DOUBLE_EQ(c.sensor_noise_sigma_m(), std::sqrt(0.1 / 0.04));
  EXPECT_DOUBLE_EQ(c.actuator_noise_sigma_N(), std::sqrt(100e-6 / 1e-3));
  MassPlantConfig v = c;
  v.noise_power_mode = NoisePowerMode::kVariance;
  EXPECT_DOUBLE_EQ(v.sensor_noise_sigma_m(), std::sqrt(0.1));
}

TEST(MassPlant, FreeFallUnderConstantForceMatchesClosedForm) {
  // p = F t^2 / (2 m), v = F t / m, with the true mass (here 60 kg, not the controller's 50:
  // mismatch is just the plant's own number). Noise-free, so exact up to rounding.
  MassPlant plant(noiseless(60.0));
  const double force_N = 12.0;
  plant.set_force(force_N);
  for (std::int64_t t_us = 40000; t_us <= 10000000; t_us += 40000) {
    const double y = plant.sample(t_us);
    const double t = us_to_s(t_us);
    const double p = 0.5 * force_N / 60.0 * t * t;
    ASSERT_NEAR(y, p, 1e-13 * p) << t_us;
    ASSERT_NEAR(plant.true_state().v_m_s, force_N / 60.0 * t, 1e-13 * force_N / 60.0 * t);
  }
}

TEST(MassPlant, ForceIsHeldBetweenSetForceCalls) {
  // u = 10 N on [0, 1 s), -4 N after: p(1) = 0.1, v(1) = 0.2 at m = 50; then
  // p(t) = 0.1 + 0.2 (t - 1) - 0.04 (t - 1)^2.
  MassPlant plant(noiseless());
  plant.set_force(10.0);
  plant.advance_to(1000000);
  plant.set_force(-4.0);
  plant.advance_to(3500000);
  const double tau = 2.5;
  const double p = 0.1 + 0.2 * tau - 0.5 * 4.0 / 50.0 * tau * tau;
  EXPECT_NEAR(plant.true_state().p_m, p, 1e-14);
  EXPECT_NEAR(plant.true_state().v_m_s, 0.2 - 4.0 / 50.0 * tau, 1e-14);
  EXPECT_EQ(plant.true_state().u_N, -4.0);
}

TEST(MassPlant, StepDisturbanceIsIntegratedExactly) {
  // d = -5 N from t0 = 0.5123 s (not on the sampling grid): p = d (t - t0)^2 / (2 m).
  MassPlantConfig c = noiseless();
  c.disturbance.steps.push_back({0.5123, -5.0});
  MassPlant plant(c);
  for (std::int64_t t_us = 40000; t_us <= 4000000; t_us += 40000) {
    const double t = us_to_s(t_us);
    const double p = t < 0.5123 ? 0.0 : -5.0 / 50.0 * 0.5 * (t - 0.5123) * (t - 0.5123);
    ASSERT_NEAR(plant.sample(t_us), p, 1e-14) << t_us;
  }
  EXPECT_EQ(plant.true_state().disturbance_N, -5.0);
}

TEST(MassPlant, RampDisturbanceWithinTheMidpointBound) {
  // d = s (t - t0), s = 2 N/s, m = 1: v = s (t - t0)^2 / 2 exactly under the midpoint force
  // (midpoint is exact for linear force), p = s (t - t0)^3 / 6 with error
  // <= (s/m) h^2 T / 12 (per sub-step a' h^3 / 12, T/h sub-steps) = 2 * 1e-6 * 3 / 12 = 5e-7.
  MassPlantConfig c = noiseless(1.0);
  c.disturbance.ramps.push_back({0.25, 2.0});
  MassPlant plant(c);
  plant.advance_to(3250000);
  const double tau = 3.0;
  EXPECT_NEAR(plant.true_state().v_m_s, tau * tau, 1e-12);
  EXPECT_NEAR(plant.true_state().p_m, 2.0 * tau * tau * tau / 6.0, 5e-7);
}

double sinusoid_position(double amp, double omega, double phase, double t) {
  // p'' = amp sin(omega t + phase), p(0) = v(0) = 0.
  return amp / omega * t * std::cos(phase) -
         amp / (omega * omega) * (std::sin(omega * t + phase) - std::sin(phase));
}

TEST(MassPlant, SinusoidDisturbanceConvergesWithTheSubStep) {
  // Midpoint force on sub-steps h: per-step position error a' h^3 / 12 and a velocity error
  // a'' h^3 / 24 that accumulates, so |p error| <= (A w / m) h^2 T / 12 + (A w^2 / m) h^2 T^2 / 24;
  // A = 1 N, m = 1 kg, w = 2 pi rad/s, T = 2 s: 1.05e-6 + 6.6e-6 = 7.6e-6 at h = 1 ms and 100x
  // less at h = 0.1 ms (second order).
  const double omega = 2.0 * kPi;
  const double bound_1ms = omega * 1e-6 * 2.0 / 12.0 + omega * omega * 1e-6 * 4.0 / 24.0;
  const double exact = sinusoid_position(1.0, omega, 0.3, 2.0);
  for (std::int64_t h_us : {1000, 100}) {
    MassPlantConfig c = noiseless(1.0);
    c.substep_us = h_us;
    c.disturbance.sinusoids.push_back({1.0, 1.0, 0.3});
    MassPlant plant(c);
    plant.advance_to(2000000);
    const double scale = static_cast<double>(h_us * h_us) / 1e6;
    EXPECT_NEAR(plant.true_state().p_m, exact, bound_1ms * scale) << h_us;
  }
}

TEST(MassPlant, SensorNoiseVarianceIsPowerOverSampleTime) {
  // Band-limited: variance = 0.1 / 0.04 = 2.5 m^2; "variance" mode: 0.1 m^2. Normal noise, so
  // se(mean) = sigma / sqrt(n) and se(var) = var sqrt(2 / (n - 1)).
  for (NoisePowerMode mode : {NoisePowerMode::kBandLimited, NoisePowerMode::kVariance}) {
    MassPlantConfig c;
    c.actuator_noise_power = 0.0;
    c.noise_power_mode = mode;
    const double expected_var = mode == NoisePowerMode::kBandLimited ? 2.5 : 0.1;
    MassPlant plant(c);
    plant.set_force(1.0);
    std::vector<double> e;
    for (std::int64_t t_us = 40000; t_us <= 40000LL * 20000; t_us += 40000) {
      const double y = plant.sample(t_us);
      e.push_back(y - plant.true_state().p_m);
    }
    const auto m = moments(e);
    EXPECT_NEAR(m.mean, 0.0, kSigmas * std::sqrt(expected_var / m.n)) << to_string(mode);
    EXPECT_NEAR(m.var, expected_var, kSigmas * expected_var * std::sqrt(2.0 / (m.n - 1.0)))
        << to_string(mode);
  }
}

TEST(MassPlant, ActuatorNoiseIsHeldOverItsStepWithPowerOverStepVariance) {
  // Defaults: variance 100e-6 / 1e-3 = 0.1 N^2, constant on each 1 ms interval, and the
  // velocity moves by exactly noise * h / m over an interval when u = d = 0.
  MassPlantConfig c;
  c.sensor_noise_power = 0.0;
  MassPlant plant(c);
  std::vector<double> n;
  for (std::int64_t k = 0; k < 50000; ++k) {
    const double v0 = plant.true_state().v_m_s;
    const double nk = plant.true_state().actuator_noise_N;
    plant.advance_to(k * 1000 + 500);
    ASSERT_EQ(plant.true_state().actuator_noise_N, nk);  // held inside the interval
    plant.advance_to((k + 1) * 1000);
    ASSERT_NEAR(plant.true_state().v_m_s - v0, nk * 1e-3 / 50.0, 1e-15);
    n.push_back(nk);
  }
  const auto m = moments(n);
  EXPECT_NEAR(m.mean, 0.0, kSigmas * std::sqrt(0.1 / m.n));
  EXPECT_NEAR(m.var, 0.1, kSigmas * 0.1 * std::sqrt(2.0 / (m.n - 1.0)));
}

std::vector<double> run(std::uint64_t seed, std::int64_t period_us) {
  MassPlantConfig c;
  c.seed = seed;
  c.disturbance.sinusoids.push_back({0.5, 0.2, 0.0});
  MassPlant plant(c);
  std::vector<double> out;
  for (std::int64_t t_us = period_us; t_us <= 5000000; t_us += period_us) {
    out.push_back(plant.sample(t_us));
    plant.set_force(-0.1 * out.back());
  }
  out.push_back(plant.true_state().p_m);
  return out;
}

TEST(MassPlant, SameSeedIsBitIdentical) {
  const auto a = run(99, 40000);
  const auto b = run(99, 40000);
  const auto c = run(100, 40000);
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t i = 0; i < a.size(); ++i) ASSERT_EQ(a[i], b[i]) << i;
  EXPECT_NE(a, c);
}

TEST(MassPlant, ActuatorNoiseRealisationDoesNotDependOnCallPattern) {
  // Advancing in one call or in uneven chunks sees the same held noise values, so the states
  // agree to rounding.
  MassPlantConfig c;
  MassPlant one(c), chunked(c);
  one.set_force(3.0);
  chunked.set_force(3.0);
  one.advance_to(2000000);
  for (std::int64_t t_us = 333; t_us < 2000000; t_us += 4567) chunked.advance_to(t_us);
  chunked.advance_to(2000000);
  EXPECT_NEAR(one.true_state().p_m, chunked.true_state().p_m, 1e-12);
  EXPECT_NEAR(one.true_state().v_m_s, chunked.true_state().v_m_s, 1e-12);
  EXPECT_EQ(one.true_state().actuator_noise_N, chunked.true_state().actuator_noise_N);
}

TEST(MassPlant, PerEventCallsNeverThrow) {
  MassPlant plant(noiseless());
  ASSERT_TRUE(plant.set_force(2.0));
  EXPECT_FALSE(plant.set_force(std::nan("")));
  EXPECT_FALSE(plant.set_force(INFINITY));
  EXPECT_EQ(plant.true_state().u_N, 2.0);
  ASSERT_TRUE(plant.advance_to(1000));
  EXPECT_FALSE(plant.advance_to(999));
  EXPECT_EQ(plant.now_us(), 1000);
  const double p = plant.true_state().p_m;
  EXPECT_EQ(plant.sample(10), p);  // a past time samples now, noise-free here
}

std::string error_of(const MassPlantConfig& c) {
  try {
    MassPlant plant(c);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(MassPlant, BadConfigNamesTheField) {
  MassPlantConfig c;
  c.mass_kg = 0.0;
  EXPECT_EQ(error_of(c), "mass.mass_kg = 0 is outside the allowed range (0, inf)");
  c = MassPlantConfig{};
  c.sensor_noise_power = -1e-3;
  EXPECT_NE(error_of(c).find("mass.sensor_noise_power = -0.001"), std::string::npos);
  c = MassPlantConfig{};
  c.actuator_noise_step_us = 0;
  EXPECT_NE(error_of(c).find("mass.actuator_noise_step_us = 0 is outside the allowed range [1,"),
            std::string::npos)
      << error_of(c);
  c = MassPlantConfig{};
  c.v0_m_s = std::nan("");
  EXPECT_NE(error_of(c).find("mass.v0_m_s = nan"), std::string::npos);
  c = MassPlantConfig{};
  c.disturbance.ramps.push_back({INFINITY, 1.0});
  EXPECT_NE(error_of(c).find("mass.disturbance.ramps[0].t0_s = inf"), std::string::npos);
  EXPECT_EQ(error_of(MassPlantConfig{}), "");
}

}  // namespace
}  // namespace aemc::plant
