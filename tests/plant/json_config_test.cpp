// Tests of the JSON config readers (aemc/plant/json_config.h): values land in the structs,
// and every error names the field path.
#include "aemc/plant/json_config.h"

#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>

namespace aemc::plant {
namespace {

using nlohmann::json;

template <typename F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(PlantJsonConfig, LinkReadsEveryField) {
  const json j = json::parse(R"({
    "delay_s": 0.83,
    "jitter": {"kind": "pareto", "scale_s": 0.002, "shape": 2.5},
    "loss": {"kind": "gilbert_elliott", "p_good_to_bad": 0.01, "p_bad_to_good": 0.2,
             "loss_in_good": 0.001, "loss_in_bad": 0.9},
    "reorder_probability": 0.05, "reorder_extra_s": 0.02,
    "duplicate_probability": 0.01, "seed": 18446744073709551615, "trace": false})");
  const LinkConfig c = link_config_from_json(j);
  EXPECT_EQ(c.delay_s, 0.83);
  EXPECT_EQ(c.jitter.kind, JitterKind::kPareto);
  EXPECT_EQ(c.jitter.scale_s, 0.002);
  EXPECT_EQ(c.jitter.shape, 2.5);
  EXPECT_EQ(c.loss.kind, LossKind::kGilbertElliott);
  EXPECT_EQ(c.loss.p_good_to_bad, 0.01);
  EXPECT_EQ(c.loss.p_bad_to_good, 0.2);
  EXPECT_EQ(c.loss.loss_in_good, 0.001);
  EXPECT_EQ(c.loss.loss_in_bad, 0.9);
  EXPECT_EQ(c.reorder_probability, 0.05);
  EXPECT_EQ(c.reorder_extra_s, 0.02);
  EXPECT_EQ(c.duplicate_probability, 0.01);
  EXPECT_EQ(c.seed, 18446744073709551615ULL);
  EXPECT_FALSE(c.trace);
  // ADL hook: j.get<LinkConfig>() goes through the same reader.
  EXPECT_EQ(j.get<LinkConfig>().jitter.shape, 2.5);
  // Absent keys keep the defaults.
  const LinkConfig d = link_config_from_json(json::object());
  EXPECT_EQ(d.delay_s, 0.0);
  EXPECT_EQ(d.loss.kind, LossKind::kNone);
  EXPECT_TRUE(d.trace);
}

TEST(PlantJsonConfig, LinkErrorsNameTheField) {
  auto link = [](const char* text) {
    return error_of([&] { link_config_from_json(json::parse(text)); });
  };
  EXPECT_EQ(link(R"({"delay_s": -0.1})"),
            "link.delay_s = -0.1 is outside the allowed range [0, 1e+06]");
  EXPECT_EQ(link(R"({"loss": {"kind": "bernoulli", "p": 1.5}})"),
            "link.loss.p = 1.5 is outside the allowed range [0, 1]");
  EXPECT_EQ(link(R"({"jitter": {"kind": "gauss"}})"),
            "link.jitter.kind = \"gauss\" is not one of: none, uniform, normal, pareto");
  EXPECT_EQ(link(R"({"loss": {"kind": "bursty"}})"),
            "link.loss.kind = \"bursty\" is not one of: none, bernoulli, gilbert_elliott");
  EXPECT_EQ(link(R"({"jitter": {"max_s": 0.01}})"), "link.jitter.kind = (missing) is required");
  EXPECT_EQ(link(R"({"delay_s": "0.83"})"), "link.delay_s = \"0.83\" must be a number");
  EXPECT_EQ(link(R"({"seed": -4})"), "link.seed = -4 must be a non-negative integer");
  EXPECT_EQ(link(R"({"trace": 1})"), "link.trace = 1 must be true or false");
  EXPECT_EQ(link(R"([1, 2])"), "link = [1,2] must be a JSON object");
  // A typo, and a parameter that belongs to another jitter kind, are both unknown settings.
  EXPECT_NE(link(R"({"delya_s": 0.5})").find("link.delya_s is not a known setting"),
            std::string::npos);
  EXPECT_NE(link(R"({"jitter": {"kind": "uniform", "sigma_s": 0.01}})")
                .find("link.jitter.sigma_s is not a known setting (allowed: kind, max_s)"),
            std::string::npos)
      << link(R"({"jitter": {"kind": "uniform", "sigma_s": 0.01}})");
  // The caller chooses the path prefix (e.g. one link per direction).
  EXPECT_EQ(error_of([] { link_config_from_json(json::parse(R"({"delay_s": -1})"), "uplink"); }),
            "uplink.delay_s = -1 is outside the allowed range [0, 1e+06]");
}

TEST(PlantJsonConfig, MassReadsFieldsAndNestedDisturbance) {
  const json j = json::parse(R"({
    "mass_kg": 55, "p0_m": 1.0, "v0_m_s": -0.5, "actuator_noise_power": 2e-4,
    "actuator_noise_step_us": 2000, "sensor_noise_power": 0.05, "sample_period_us": 40000.0,
    "noise_power_mode": "variance", "substep_us": 500, "seed": 9,
    "disturbance": {"steps": [{"t0_s": 5, "amplitude": 10}],
                    "ramps": [{"t0_s": 1, "slope_per_s": -0.5}],
                    "sinusoids": [{"amplitude": 2, "freq_hz": 0.1, "phase_rad": 1.0}]}})");
  const MassPlantConfig c = j.get<MassPlantConfig>();
  EXPECT_EQ(c.mass_kg, 55.0);
  EXPECT_EQ(c.p0_m, 1.0);
  EXPECT_EQ(c.v0_m_s, -0.5);
  EXPECT_EQ(c.actuator_noise_power, 2e-4);
  EXPECT_EQ(c.actuator_noise_step_us, 2000);
  EXPECT_EQ(c.sensor_noise_power, 0.05);
  EXPECT_EQ(c.sample_period_us, 40000);  // an integral float is accepted for an integer field
  EXPECT_EQ(c.noise_power_mode, NoisePowerMode::kVariance);
  EXPECT_EQ(c.substep_us, 500);
  EXPECT_EQ(c.seed, 9U);
  ASSERT_EQ(c.disturbance.steps.size(), 1U);
  EXPECT_EQ(c.disturbance.steps[0].t0_s, 5.0);
  EXPECT_EQ(c.disturbance.steps[0].amplitude, 10.0);
  ASSERT_EQ(c.disturbance.ramps.size(), 1U);
  EXPECT_EQ(c.disturbance.ramps[0].slope_per_s, -0.5);
  ASSERT_EQ(c.disturbance.sinusoids.size(), 1U);
  EXPECT_EQ(c.disturbance.sinusoids[0].freq_hz, 0.1);
  EXPECT_EQ(c.disturbance.sinusoids[0].phase_rad, 1.0);
}

TEST(PlantJsonConfig, MassErrorsNameTheField) {
  auto mass = [](const char* text) {
    return error_of([&] { mass_plant_config_from_json(json::parse(text)); });
  };
  EXPECT_EQ(mass(R"({"mass_kg": -50})"),
            "mass.mass_kg = -50 is outside the allowed range (0, inf)");
  EXPECT_EQ(mass(R"({"noise_power_mode": "watts"})"),
            "mass.noise_power_mode = \"watts\" is not one of: band_limited, variance");
  EXPECT_EQ(mass(R"({"sample_period_us": 400.5})"),
            "mass.sample_period_us = 400.5 must be an integer");
  EXPECT_EQ(mass(R"({"disturbance": {"steps": [{"t0_s": 1}, {"amplitude": "big"}]}})"),
            "mass.disturbance.steps[1].amplitude = \"big\" must be a number");
  EXPECT_NE(mass(R"({"disturbance": {"steps": [{"t0": 1}]}})")
                .find("mass.disturbance.steps[0].t0 is not a known setting"),
            std::string::npos);
  EXPECT_EQ(mass(R"({"disturbance": {"sinusoids": [{"freq_hz": -1}]}})"),
            "mass.disturbance.sinusoids[0].freq_hz = -1 is outside the allowed range [0, inf]");
}

TEST(PlantJsonConfig, RotaryReadsAndRejects) {
  const RotaryPlantConfig c = rotary_plant_config_from_json(json::parse(
      R"({"inertia_kg_m2": 0.012, "encoder_step_rad": 0.01, "timer_bits": 24,
          "timer_base_us": 10, "longest_wait_us": 0, "omega0_rad_s": 3})"));
  EXPECT_EQ(c.inertia_kg_m2, 0.012);
  EXPECT_EQ(c.encoder_step_rad, 0.01);
  EXPECT_EQ(c.timer_bits, 24);
  EXPECT_EQ(c.timer_base_us, 10);
  EXPECT_EQ(c.longest_wait_us, 0);
  EXPECT_EQ(c.omega0_rad_s, 3.0);
  auto rotary = [](const char* text) {
    return error_of([&] { rotary_plant_config_from_json(json::parse(text)); });
  };
  EXPECT_EQ(rotary(R"({"timer_bits": 40})"),
            "rotary.timer_bits = 40 is outside the allowed range [1, 32]");
  EXPECT_EQ(rotary(R"({"longest_wait_us": -5})"),
            "rotary.longest_wait_us = -5 is outside the allowed range [0, 3600000000]");
  EXPECT_EQ(rotary(R"({"encoder_step_rad": 0})"),
            "rotary.encoder_step_rad = 0 is outside the allowed range (0, inf)");
}

TEST(PlantJsonConfig, CommandBufferReadsAndRejects) {
  const CommandBufferConfig c = command_buffer_config_from_json(
      json::parse(R"({"nu": 2, "max_horizon": 5, "max_pending": 3, "safe_u": [0.5, -0.5]})"));
  EXPECT_EQ(c.nu, 2U);
  EXPECT_EQ(c.max_horizon, 5U);
  EXPECT_EQ(c.max_pending, 3U);
  EXPECT_EQ(c.safe_u, (std::vector<double>{0.5, -0.5}));
  auto cb = [](const char* text) {
    return error_of([&] { command_buffer_config_from_json(json::parse(text)); });
  };
  EXPECT_EQ(cb(R"({"nu": -1})"), "command_buffer.nu = -1 must not be negative");
  EXPECT_EQ(cb(R"({"safe_u": [1, "x"]})"), "command_buffer.safe_u[1] = \"x\" must be a number");
  EXPECT_EQ(cb(R"({"nu": 2, "safe_u": [1]})"),
            "command_buffer.safe_u = (size 1) must be empty or have size nu = 2");
}

TEST(PlantJsonConfig, CommandBufferEndOfHorizon) {
  const CommandBufferConfig def = command_buffer_config_from_json(json::parse("{}"));
  EXPECT_EQ(def.end_of_horizon, EndOfHorizon::kRamp);  // the documented default
  EXPECT_EQ(def.ramp_us, 200000);
  for (const char* name : {"hold", "ramp", "safe"}) {
    const CommandBufferConfig c =
        command_buffer_config_from_json(json{{"end_of_horizon", name}, {"ramp_us", 40000}});
    EXPECT_STREQ(to_string(c.end_of_horizon), name);
    EXPECT_EQ(c.ramp_us, 40000);
  }
  auto cb = [](const char* text) {
    return error_of([&] { command_buffer_config_from_json(json::parse(text)); });
  };
  EXPECT_EQ(cb(R"({"end_of_horizon": "stop"})"),
            "command_buffer.end_of_horizon = \"stop\" is not one of: hold, ramp, safe");
  EXPECT_EQ(cb(R"({"end_of_horizon": 1})"), "command_buffer.end_of_horizon = 1 must be a string");
  EXPECT_EQ(cb(R"({"ramp_us": -5})"),
            "command_buffer.ramp_us = -5 is outside the allowed range [0, 3600000000]");
  // JSON has no NaN; a fractional or non-numeric time is refused as not an integer.
  EXPECT_EQ(cb(R"({"ramp_us": 1.5})"), "command_buffer.ramp_us = 1.5 must be an integer");
  EXPECT_EQ(cb(R"({"ramp_us": "x"})"), "command_buffer.ramp_us = \"x\" must be an integer");
}

}  // namespace
}  // namespace aemc::plant
