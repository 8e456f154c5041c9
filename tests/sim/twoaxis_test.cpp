// aemc-sim on the "matrices" plant kind: config/sim-2axis.json (the two-axis plant of
// config/server-2axis.json) tracks both references within both input limits, and scenarios
// with a bad "matrices" section are refused naming the field.
#include <gtest/gtest.h>

#include <cmath>
#include <sstream>
#include <stdexcept>
#include <string>

#include "aemc/proto/controller_config.h"
#include "aemc/sim/cli.h"
#include "aemc/sim/runner.h"

namespace aemc::sim {
namespace {

const std::string kConfigDir = AEMC_CONFIG_DIR;

nlohmann::json Json() { return proto::ReadJsonFile(kConfigDir + "/sim-2axis.json"); }

// Targets p1 = 1 m, p2 = -0.5 m at 1 s, a 1 N step on cart 1 at 10 s; the window starts 25 s
// after the targets (26 s), once that step is rejected. Bounds: seeds 1 to 8 give RMS 0.40 to
// 0.79 mm and max 0.9 to 2.1 mm per axis (aemc-sim --config config/sim-2axis.json --seed S;
// the sensor's sigma is 1 mm), so RMS < 2 mm and max < 5 mm hold with a margin of more than 2
// and still fail for a loop that has not settled (the same run at 16 s: 13 and 32 mm RMS).
// Input 2 (|u2| <= 4 N) saturates in the transient (119 samples at its limit for seed 1).
TEST(TwoAxisSim, TracksBothReferencesWithinBothInputLimits) {
  const Scenario s = ParseScenario(Json(), "scenario");
  RunOptions opt;
  opt.seed = 1;
  const Summary sum = sim::Run(s, "async-emc", opt).summary;
  ASSERT_EQ(sum.axes.size(), 2u);
  for (std::size_t a = 0; a < 2; ++a) {
    SCOPED_TRACE("axis " + std::to_string(a));
    EXPECT_LT(sum.axes[a].tracking_rms, 0.002);
    EXPECT_LT(sum.axes[a].tracking_max, 0.005);
    EXPECT_LE(sum.axes[a].u_max_abs, sum.axes[a].u_max + 1e-9);
    EXPECT_GT(sum.axes[a].u_max_abs, 0.0);  // both inputs were used
  }
  EXPECT_EQ(sum.axes[0].u_max, 8.0);  // config/server-2axis.json control.u_max
  EXPECT_EQ(sum.axes[1].u_max, 4.0);
  EXPECT_GT(sum.axes[1].limit_samples, 0u);  // the limit was reached, and held
  EXPECT_EQ(sum.axes[1].u_max_abs, 4.0);
  EXPECT_EQ(sum.commands_outside_limits, 0u);
  EXPECT_EQ(sum.inputs_outside_limits, 0u);
  EXPECT_EQ(sum.commands_sent, 900u);  // one per measurement: 20 Hz for 45 s
  EXPECT_TRUE(sum.stable);
}

// Limits tight enough to saturate (1 N and 0.5 N: the 1 N disturbance on cart 1 alone needs
// about 1 N on input 1): the inputs sit at their limits for a while, and still no command or
// value in force leaves them.
TEST(TwoAxisSim, TightLimitsSaturateButAreNeverExceeded) {
  nlohmann::json j = Json();
  j["controller"]["control"]["u_min"] = {-1.0, -0.5};
  j["controller"]["control"]["u_max"] = {1.0, 0.5};
  const Scenario s = ParseScenario(j, "scenario");
  RunOptions opt;
  opt.seed = 1;
  const Summary sum = sim::Run(s, "async-emc", opt).summary;
  ASSERT_EQ(sum.axes.size(), 2u);
  EXPECT_GT(sum.axes[0].limit_samples + sum.axes[1].limit_samples, 0u);
  EXPECT_LE(sum.axes[0].u_max_abs, 1.0 + 1e-9);
  EXPECT_LE(sum.axes[1].u_max_abs, 0.5 + 1e-9);
  EXPECT_EQ(sum.commands_outside_limits, 0u);
  EXPECT_EQ(sum.inputs_outside_limits, 0u);
}

std::string ErrorOf(const nlohmann::json& j) {
  try {
    ParseScenario(j, "scenario");
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(TwoAxisSim, BadMatricesScenariosNameTheField) {
  struct Case {
    const char* what;
    nlohmann::json j;
    const char* expect;
  };
  std::vector<Case> cases;
  nlohmann::json j = Json();
  j["plant"]["matrices"]["A"][1] = {0.0, 1.0, 0.0};
  cases.push_back({"ragged A", j, "scenario.plant.matrices.A: row 1 must have 4 entries"});
  j = Json();
  j["plant"]["matrices"]["B"].erase(0);
  cases.push_back({"B rows", j, "scenario.plant.matrices.B: must have n = 4 rows"});
  j = Json();
  j.erase("controller");
  cases.push_back({"no controller", j, "scenario.controller: required for plant.kind"});
  j = Json();
  j["design"] = {{"model_gain", 10.0}};
  cases.push_back({"design given", j, "scenario.design: not for plant.kind"});
  j = Json();
  j["sensors"][0]["c"] = {1.0, 0.0, 0.0};
  cases.push_back({"sensor row size", j, "scenario.sensors[0].c: must be 4 finite numbers"});
  j = Json();
  j.erase("sensors");
  cases.push_back({"no sensors", j, "scenario.sensors: required for plant.kind"});
  j = Json();
  j["sensors"].push_back(j["sensors"][0]);
  cases.push_back({"more sensors than channels", j, "scenario.sensors: has 2 sensors for the 1"});
  j = Json();
  j["plant"]["performance_rows"] = {{1.0, 0.0}};
  cases.push_back({"performance row size", j, "scenario.plant.performance_rows: must be 1 to 3"});
  j = Json();
  j["targets"][0]["r"] = {1.0, 2.0, 3.0};
  cases.push_back({"target axes", j, "scenario.targets[0].r: an array needs"});
  j = Json();
  j["targets"][0]["r"] = 1.0;
  cases.push_back({"one target for two axes", j, "scenario.targets[0].r: must be an array of 2"});
  j = Json();
  j["plant"]["matrices"]["B"] = {{0.0}, {0.1}, {0.0}, {0.01}};
  cases.push_back({"inputs differ", j, "scenario.controller: model.B has 2 inputs, the plant 1"});
  j = Json();
  j["plant"]["kind"] = "mass";
  cases.push_back({"matrices on a mass", j, "scenario.plant.matrices"});
  for (const Case& c : cases) {
    const std::string err = ErrorOf(c.j);
    EXPECT_NE(err.find(c.expect), std::string::npos) << c.what << ": got \"" << err << "\"";
  }
}

// The design's flags do not apply to an explicit controller: refused, not silently ignored.
TEST(TwoAxisSim, DesignFlagsAreRefused) {
  for (const std::string flag : {"--control-bandwidth", "--observer-bandwidth"}) {
    std::ostringstream out, err;
    const int rc = SimMain(
        {"aemc-sim", "--config", kConfigDir + "/sim-2axis.json", "--quiet", flag, "2.0"}, out, err);
    EXPECT_EQ(rc, 3) << flag;
    EXPECT_NE(err.str().find(flag + ": not for plant.kind \"matrices\""), std::string::npos)
        << err.str();
  }
}

}  // namespace
}  // namespace aemc::sim
