// The "matrices" plant kind (aemc::plant_linear): exactness against closed forms, input checks,
// and the config reader's errors naming the field at fault.
#include "aemc/plant/linear.h"

#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>

#include "aemc/plant/sensors.h"

namespace aemc::plant {
namespace {

using nlohmann::json;

LinearPlantConfig DoubleIntegrator() {
  LinearPlantConfig c;
  c.A = {{0.0, 1.0}, {0.0, 0.0}};
  c.B = {{0.0}, {0.5}};  // a 2 kg mass: v' = u / 2
  return c;
}

// Closed form of a constant force on a mass: p = a t^2 / 2, v = a t with a = u / m.
TEST(LinearPlant, ConstantInputOnAMassMatchesTheClosedForm) {
  LinearPlant p(DoubleIntegrator());
  ASSERT_TRUE(p.set_input({4.0}));  // a = 2 m/s^2
  ASSERT_TRUE(p.advance_to(3'000'000));
  EXPECT_NEAR(p.state()[0], 0.5 * 2.0 * 9.0, 1e-9);
  EXPECT_NEAR(p.state()[1], 2.0 * 3.0, 1e-9);
}

// x'' = -w^2 x from x(0) = 1: x(t) = cos(w t), x'(t) = -w sin(w t).
TEST(LinearPlant, OscillatorMatchesCosine) {
  LinearPlantConfig c;
  const double w = 2.0;
  c.A = {{0.0, 1.0}, {-w * w, 0.0}};
  c.B = {{0.0}, {1.0}};
  c.x0 = {1.0, 0.0};
  LinearPlant p(c);
  for (std::int64_t t = 0; t <= 5'000'000; t += 37'000) {
    ASSERT_TRUE(p.advance_to(t));
    const double ts = static_cast<double>(t) * 1e-6;
    ASSERT_NEAR(p.state()[0], std::cos(w * ts), 1e-9) << "t = " << ts;
    ASSERT_NEAR(p.state()[1], -w * std::sin(w * ts), 1e-9) << "t = " << ts;
  }
  EXPECT_FALSE(p.advance_to(1'000'000));  // time never runs backwards
}

// A disturbance step of 3 N through E = (0, 1/m) from 1 s on: p(t) = a (t - 1)^2 / 2 after it.
TEST(LinearPlant, DisturbanceStepEntersThroughE) {
  LinearPlantConfig c = DoubleIntegrator();
  c.E = {0.0, 0.5};
  c.disturbance.steps.push_back({1.0, 3.0});
  LinearPlant p(c);
  ASSERT_TRUE(p.advance_to(3'000'000));
  EXPECT_NEAR(p.state()[0], 0.5 * 1.5 * 4.0, 1e-9);
  EXPECT_NEAR(p.state()[1], 1.5 * 2.0, 1e-9);
}

// Splitting an interval at arbitrary points must not change an exact integration.
TEST(LinearPlant, ResultDoesNotDependOnTheStepping) {
  LinearPlantConfig c;
  c.A = {{0, 1, 0, 0}, {-0.2, 0, 0.2, 0}, {0, 0, 0, 1}, {0.1, 0, -0.1, 0}};
  c.B = {{0, 0}, {0.1, 0.02}, {0, 0}, {0.01, 0.05}};
  LinearPlant a(c), b(c);
  a.set_input({2.0, -1.0});
  b.set_input({2.0, -1.0});
  a.advance_to(7'000'000);
  for (std::int64_t t = 0; t <= 7'000'000; t += 1'237) b.advance_to(t);
  b.advance_to(7'000'000);
  for (int k = 0; k < 4; ++k) EXPECT_NEAR(a.state()[k], b.state()[k], 1e-9) << k;
}

TEST(LinearPlant, RefusesInputsOfTheWrongSizeOrNotFinite) {
  LinearPlant p(DoubleIntegrator());
  ASSERT_TRUE(p.set_input({1.0}));
  EXPECT_FALSE(p.set_input({1.0, 2.0}));
  EXPECT_FALSE(p.set_input({std::nan("")}));
  EXPECT_EQ(p.input()[0], 1.0);  // the previous input is kept
}

// Held actuator noise: same seed same path, another seed another; sd 0 leaves it noiseless.
TEST(LinearPlant, ActuatorNoiseIsSeeded) {
  LinearPlantConfig c = DoubleIntegrator();
  c.actuator_noise_sd = {1.0};
  LinearPlant a(c), b(c);
  c.seed = 2;
  LinearPlant d(c);
  a.advance_to(1'000'000);
  b.advance_to(1'000'000);
  d.advance_to(1'000'000);
  EXPECT_EQ(a.state()[0], b.state()[0]);
  EXPECT_NE(a.state()[0], d.state()[0]);
  EXPECT_NE(a.state()[0], 0.0);
}

std::string ErrorOf(const json& j) {
  try {
    linear_plant_config_from_json(j, "plant.matrices");
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

json Good() { return json{{"A", {{0, 1}, {0, 0}}}, {"B", {{0}, {1}}}}; }

TEST(LinearPlantConfigJson, ReadsAGoodConfig) {
  json j = Good();
  j["E"] = {0, 1};
  j["x0"] = {1, 0};
  j["actuator_noise_sd"] = {0.1};
  j["disturbance"] = {{"steps", {{{"t0_s", 1.0}, {"amplitude", 2.0}}}}};
  const LinearPlantConfig c = linear_plant_config_from_json(j);
  EXPECT_EQ(c.n(), 2);
  EXPECT_EQ(c.nu(), 1);
  EXPECT_EQ(c.x0[0], 1.0);
  EXPECT_EQ(c.disturbance.steps.size(), 1u);
}

TEST(LinearPlantConfigJson, BadConfigsNameTheField) {
  struct Case {
    const char* what;
    json j;
    const char* expect;
  };
  std::vector<Case> cases;
  json j = Good();
  j["A"] = {{0, 1, 0}, {0, 0, 0}};
  cases.push_back({"A not square", j, "plant.matrices.A: must be square (got 2 x 3)"});
  j = Good();
  j["A"] = {{0, 1}, {0}};
  cases.push_back({"ragged A", j, "plant.matrices.A: row 1 must have 2 entries"});
  j = Good();
  j["B"] = {{0}, {1}, {2}};
  cases.push_back({"B rows", j, "plant.matrices.B: must have n = 2 rows, one per state (got 3)"});
  j = Good();
  j["B"] = {{0, 0, 0, 0}, {1, 1, 1, 1}};
  cases.push_back({"nu > 3", j, "plant.matrices.B: must have 1 to 3 columns"});
  j = Good();
  j["A"] = json::array();
  for (int r = 0; r < 8; ++r) j["A"].push_back(std::vector<double>(8, 0.0));
  j["B"] = std::vector<std::vector<double>>(8, {1.0});
  cases.push_back({"n > 7", j, "plant.matrices.A: must have at most 7 states (got n = 8)"});
  j = Good();
  j["E"] = {0, 1, 2};
  cases.push_back({"E size", j, "plant.matrices.E: must be an array of 2 numbers"});
  j = Good();
  j["x0"] = {0};
  cases.push_back({"x0 size", j, "plant.matrices.x0: must be an array of 2 numbers"});
  j = Good();
  j["actuator_noise_sd"] = {-1.0};
  cases.push_back({"negative noise", j, "plant.matrices.actuator_noise_sd[0]: must be finite"});
  j = Good();
  j["disturbance"] = {{"steps", {{{"t0_s", 1.0}, {"amplitude", 2.0}}}}};
  cases.push_back({"disturbance without E", j, "plant.matrices.disturbance: needs the"});
  j = Good();
  j["A"] = {{0, "x"}, {0, 0}};
  cases.push_back({"not a number", j, "plant.matrices.A: entry [0][1] must be a number"});
  j = Good();
  j.erase("B");
  cases.push_back({"B missing", j, "plant.matrices.B: required matrix"});
  j = Good();
  j["C"] = {{1, 0}};
  cases.push_back({"unknown key", j, "plant.matrices.C"});
  for (const Case& c : cases) {
    const std::string err = ErrorOf(c.j);
    EXPECT_NE(err.find(c.expect), std::string::npos) << c.what << ": got \"" << err << "\"";
  }
}

TEST(LinearSensors, RowsMustHaveOneEntryPerState) {
  const LinkConfig up;
  const json good = json::array({{{"c", {0, 0, 1, 0}}, {"rate_hz", 20.0}}});
  const auto specs = sensor_specs_from_json(good, "sensors", up, 4, 4);
  ASSERT_EQ(specs.size(), 1u);
  Rng rng(1);
  EXPECT_EQ(sensor_reading(specs[0], std::vector<double>{1, 2, 3, 4}, rng), 3.0);  // noise_sd 0
  auto err = [&](const json& v) {
    try {
      sensor_specs_from_json(v, "sensors", up, 4, 4);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_NE(err(json::array({{{"c", {1, 0}}, {"rate_hz", 20.0}}}))
                .find("sensors[0].c: must be 4 finite numbers, one per state"),
            std::string::npos);
  EXPECT_NE(err(json::array({{{"rate_hz", 20.0}}})).find("sensors[0].c: required"),
            std::string::npos);
  EXPECT_NE(err(json::array({{{"c", {0, 0, 0, 0}}, {"rate_hz", 20.0}}}))
                .find("sensors[0].c: must not be all zero"),
            std::string::npos);
}

}  // namespace
}  // namespace aemc::plant
