// JSON -> ControllerConfig: a full valid declaration, and bad fields named with their values.
#include "aemc/proto/controller_config.h"

#include <gtest/gtest.h>

namespace aemc::proto {
namespace {

using nlohmann::json;

json Valid() {
  return json::parse(R"({
    "model": {"kind": "mass", "mass_kg": 50},
    "eso": {"kind": "static", "eigenvalues_rad_s": [-1, -1, -1]},
    "control": {"eigenvalues_rad_s": [[-0.8, 0.3], [-0.8, -0.3]], "u_min": [-500], "u_max": [500]},
    "reference": {"v_max": 1, "a_max": 0.5},
    "interval": {"max_interval_s": 5}
  })");
}

std::string Error(const json& j) {
  try {
    ParseControllerConfig(j, "plants[0].controller");
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(ControllerConfig, ParsesAFullDeclaration) {
  const control::ControllerConfig c = ParseControllerConfig(Valid(), "p");
  EXPECT_EQ(c.model.nc, 2);
  EXPECT_DOUBLE_EQ(c.model.Bc()(1, 0), 1.0 / 50.0);
  EXPECT_EQ(c.law.eigenvalues_rad_s[0], std::complex<double>(-0.8, 0.3));
  EXPECT_EQ(c.law.u_max(0), 500.0);
  EXPECT_EQ(c.reference.a_max, 0.5);
  EXPECT_EQ(c.eso.discretization, control::Discretization::kZoh);  // default
  EXPECT_EQ(c.estimate_for_command, control::CommandEstimate::kFiltered);  // default
  json j = Valid();
  j["estimate_for_command"] = "predictor";
  EXPECT_EQ(ParseControllerConfig(j, "p").estimate_for_command,
            control::CommandEstimate::kPredictor);
}

TEST(ControllerConfig, BadFieldsAreNamedWithTheirValue) {
  json j = Valid();
  j["model"]["mass_kg"] = -3;
  EXPECT_NE(Error(j).find("plants[0].controller.model.mass_kg: must be in (0"), std::string::npos)
      << Error(j);
  j = Valid();
  j["eso"]["kind"] = "magic";
  EXPECT_NE(Error(j).find("eso.kind: must be one of \"static\", \"dynamic\" (got \"magic\")"),
            std::string::npos)
      << Error(j);
  j = Valid();
  j["eso"]["gain_interval_max_s"] = -1;
  EXPECT_NE(Error(j).find("eso.gain_interval_max_s: must be in [0, 3600] (got -1)"),
            std::string::npos)
      << Error(j);
  j = Valid();
  j["estimate_for_command"] = "smoothed";
  EXPECT_NE(Error(j).find("plants[0].controller.estimate_for_command: must be one of "
                          "\"filtered\", \"predictor\" (got \"smoothed\")"),
            std::string::npos)
      << Error(j);
  j = Valid();
  j["eso"]["eigenvalues_rad_s"] = json::array({-1, -1});
  EXPECT_NE(Error(j).find("expected 3"), std::string::npos) << Error(j);
  j = Valid();
  j["control"]["eigenvalues_rad_s"][1] = "fast";
  EXPECT_NE(Error(j).find("control.eigenvalues_rad_s[1]: must be a number or a [re, im] pair"),
            std::string::npos)
      << Error(j);
  j = Valid();
  j["control"]["u_max"] = json::array({1, 2});
  EXPECT_NE(Error(j).find("control.u_max: must be an array of 1 numbers"), std::string::npos);
  j = Valid();
  j["reference"]["jerk"] = 3;
  EXPECT_NE(Error(j).find("reference.jerk: unknown field"), std::string::npos) << Error(j);
  j = Valid();
  j["history_capacity"] = 1.5;
  EXPECT_NE(Error(j).find("history_capacity: must be an integer (got 1.5)"), std::string::npos);
  j = Valid();
  j["model"] = json::parse(R"({"kind": "matrices", "nc": 2, "A": [[0, 1], [0, 0]],
                               "B": [[0], [1]], "C": [[1, 0]]})");
  // Two states and no disturbance state: the 3 ESO eigenvalues no longer fit.
  EXPECT_NE(Error(j).find("eso.eigenvalues_rad_s: has 3 eigenvalues, expected 2"),
            std::string::npos)
      << Error(j);
  j["model"]["B"] = json::parse("[[0], [1], [2]]");
  EXPECT_NE(Error(j).find("model: model: B is 3x1, expected 2x1"), std::string::npos) << Error(j);
}

TEST(ControllerConfig, ReadJsonFileNamesTheFile) {
  try {
    ReadJsonFile("/nonexistent/x.json");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/x.json: cannot open"), std::string::npos);
  }
}

}  // namespace
}  // namespace aemc::proto
