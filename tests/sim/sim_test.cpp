// aemc-sim: determinism, the two case studies' defining behaviour, counter wrap in the rotary
// scenario, and bad configurations and flags with errors that name the field.
#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <sstream>

#include "aemc/proto/controller_config.h"
#include "aemc/sim/cli.h"
#include "aemc/sim/runner.h"

namespace aemc::sim {
namespace {

const std::string kConfigDir = AEMC_CONFIG_DIR;

Scenario Load(const std::string& name) {
  return ParseScenario(proto::ReadJsonFile(kConfigDir + "/" + name), "scenario");
}

int RunCli(const std::vector<std::string>& args, std::string* out, std::string* err) {
  std::ostringstream o, e;
  std::vector<std::string> argv = {"aemc-sim"};
  argv.insert(argv.end(), args.begin(), args.end());
  const int rc = SimMain(argv, o, e);
  *out = o.str();
  *err = e.str();
  return rc;
}

TEST(Sim, SameSeedGivesIdenticalSummary) {
  Scenario s = Load("cil.json");
  s.duration_s = 20;
  s.uplink.loss.kind = plant::LossKind::kBernoulli;
  s.uplink.loss.p = 0.2;
  s.downlink.jitter.kind = plant::JitterKind::kUniform;
  s.downlink.jitter.max_s = 0.01;
  RunOptions opt;
  opt.seed = 42;
  const std::string a = sim::Run(s, "async-emc", opt).summary.ToJson().dump();
  const std::string b = sim::Run(s, "async-emc", opt).summary.ToJson().dump();
  EXPECT_EQ(a, b);
  opt.seed = 43;
  const std::string c = sim::Run(s, "async-emc", opt).summary.ToJson().dump();
  EXPECT_NE(a, c);  // the seed reaches the impairments and noise
}

// Cloud-in-the-loop at Table II (0.83 s delay, 40 ms): the delay-compensated loop is stable and
// tracks; the same design without prediction to the apply time is not (the delay's phase lag
// at the 0.8 rad/s crossover is 38 degrees on top of the design's). Bounds: the simulator's
// own figure for this scenario is 0.87 m RMS (docs/results.md); the noise floor of the
// 1.58 m sensor noise makes anything under 1.5 m a tracking loop.
TEST(Sim, CloudInTheLoopAsyncEmcTracksAndUncompensatedDoesNot) {
  const Scenario s = Load("cil.json");
  RunOptions opt;
  const Summary emc = sim::Run(s, "async-emc", opt).summary;
  EXPECT_TRUE(emc.stable);
  EXPECT_LT(emc.tracking_rms, 1.5);
  EXPECT_NEAR(emc.loop_delay_s, 0.83, 0.083);  // learned from the echoes, within 10 %
  const Summary nocomp = sim::Run(s, "async-emc-nocomp", opt).summary;
  EXPECT_FALSE(nocomp.stable);
  EXPECT_GT(nocomp.tracking_rms, 3.0 * emc.tracking_rms);
}

// Table I: the 16-bit 0.1 ms stamp wraps every 6.5536 s; a 10 s run crosses it and every
// encoder event must be accepted (no stamp or interval rejection, no resync), while the angle
// estimate stays well inside one encoder step.
TEST(Sim, RotaryCounterWrapIsHandled) {
  const Scenario s = Load("rotary.json");
  ASSERT_GT(s.duration_s, 6.6);
  RunOptions opt;
  opt.keep_trace = true;
  const RunResult r = sim::Run(s, "async-emc", opt);
  std::map<std::string, std::uint64_t> c(r.summary.controller_counters.begin(),
                                         r.summary.controller_counters.end());
  EXPECT_EQ(c["accepted"], r.summary.samples);
  EXPECT_EQ(c["rejected_stamp"], 0u);
  EXPECT_EQ(c["rejected_interval_long"], 0u);
  EXPECT_EQ(c["resyncs"], 0u);
  EXPECT_TRUE(r.summary.stable);
  EXPECT_LT(r.summary.estimation_rms_ratio, 0.25);
  // The ESO eigenvalues follow T_i: the longest intervals (standstill) give the poles
  // nearest the clamp limit |gamma| = 1, i.e. lambda closest to 0 (Fig. 3).
  double lam_long = 1, lam_short = 0;
  for (const TraceRow& row : r.trace) {
    if (row.T_i_s > 0.04) lam_long = std::min(lam_long, row.eso_eig_re);
    if (row.T_i_s > 0 && row.T_i_s < 0.003) lam_short = std::max(lam_short, row.eso_eig_re);
  }
  EXPECT_LT(lam_long, 0.05);
  EXPECT_GT(lam_short, 0.9);
}

TEST(Sim, CompareRunsEveryControllerOnTheSameImpairments) {
  std::string out, err;
  const int rc = RunCli({"--config", kConfigDir + "/cil.json", "--compare", "--quiet",
                         "--duration", "10", "--loss", "0.1"},
                        &out, &err);
  ASSERT_EQ(rc, 0) << err;
  for (const auto& name : ControllerNames()) EXPECT_NE(out.find(name), std::string::npos);
}

TEST(Sim, BadFlagsAndConfigsNameTheField) {
  std::string out, err;
  EXPECT_EQ(RunCli({"--config", kConfigDir + "/cil.json", "--controller", "bang-bang"}, &out,
                   &err),
            3);
  EXPECT_NE(err.find("unknown controller \"bang-bang\""), std::string::npos) << err;
  EXPECT_EQ(RunCli({"--config", kConfigDir + "/cil.json", "--loss", "1.5"}, &out, &err), 2);
  EXPECT_NE(err.find("--loss"), std::string::npos) << err;
  EXPECT_EQ(RunCli({"--config", kConfigDir + "/cil.json", "--uplink-delay", "-1"}, &out, &err),
            2);
  EXPECT_NE(err.find("--uplink-delay"), std::string::npos) << err;
  EXPECT_EQ(RunCli({"--config", "/nonexistent/cil.json"}, &out, &err), 3);
  EXPECT_NE(err.find("/nonexistent/cil.json: cannot open"), std::string::npos) << err;
  EXPECT_EQ(RunCli({}, &out, &err), 2);
  EXPECT_NE(err.find("--config"), std::string::npos) << err;

  // In-file errors: negative delay, loss outside [0, 1], unknown field.
  auto bad = [&](const std::string& edit_from, const std::string& edit_to) {
    std::ifstream in(kConfigDir + "/cil.json");
    std::stringstream ss;
    ss << in.rdbuf();
    std::string text = ss.str();
    const auto pos = text.find(edit_from);
    EXPECT_NE(pos, std::string::npos) << edit_from;
    text.replace(pos, edit_from.size(), edit_to);
    const std::string path = ::testing::TempDir() + "/bad_cil.json";
    std::ofstream(path) << text;
    RunCli({"--config", path, "--quiet"}, &out, &err);
    return err;
  };
  EXPECT_NE(bad("\"delay_s\": 0.415", "\"delay_s\": -0.415").find("scenario.uplink.delay_s"),
            std::string::npos)
      << err;
  EXPECT_NE(bad("\"delay_s\": 0.415", "\"delay_s\": 0.415, \"loss\": {\"kind\": \"bernoulli\", "
                                      "\"p\": 2}")
                .find("scenario.uplink.loss.p"),
            std::string::npos)
      << err;
  EXPECT_NE(bad("\"duration_s\"", "\"duration\": 1, \"duration_s\"").find("scenario.duration"),
            std::string::npos)
      << err;
  EXPECT_NE(bad("\"control_bandwidth_rad_s\": 0.8", "\"control_bandwidth_rad_s\": -0.8")
                .find("scenario.design.control_bandwidth_rad_s"),
            std::string::npos)
      << err;
  EXPECT_NE(bad("\"eso\": \"static\"",
                "\"eso\": \"static\", \"estimate_for_command\": \"late\"")
                .find("scenario.design.estimate_for_command: must be one of \"filtered\", "
                      "\"predictor\" (got \"late\")"),
            std::string::npos)
      << err;
  EXPECT_EQ(RunCli({"--config", kConfigDir + "/cil.json", "--estimate-for-command", "late"},
                   &out, &err),
            2);
  EXPECT_NE(err.find("--estimate-for-command"), std::string::npos) << err;
}

}  // namespace
}  // namespace aemc::sim

namespace aemc::sim {
namespace {

// The e2e bound is derived from the simulator, so the daemon must run the simulator's design:
// config/server.json's cil1 controller and server settings equal what config/cil.json derives.
TEST(Sim, ServerConfigRunsTheSimulatedDesign) {
  const Scenario s = Load("cil.json");
  const control::ControllerConfig sim = EmcConfig(s);
  const nlohmann::json server = proto::ReadJsonFile(kConfigDir + "/server.json");
  const nlohmann::json& plant = server.at("plants").at(0);
  ASSERT_EQ(plant.at("id"), "cil1");
  const control::ControllerConfig srv =
      proto::ParseControllerConfig(plant.at("controller"), "server.plants[0].controller");
  EXPECT_EQ(srv.model.B(1, 0), sim.model.B(1, 0));
  EXPECT_EQ(srv.eso.kind, sim.eso.kind);
  EXPECT_EQ(srv.eso.discretization, sim.eso.discretization);
  EXPECT_EQ(srv.eso.mapping.kind, sim.eso.mapping.kind);
  EXPECT_EQ(srv.eso.eigenvalues_rad_s, sim.eso.eigenvalues_rad_s);
  EXPECT_EQ(srv.eso.gain_interval_max_s, sim.eso.gain_interval_max_s);
  EXPECT_EQ(srv.estimate_for_command, sim.estimate_for_command);
  EXPECT_EQ(srv.law.eigenvalues_rad_s, sim.law.eigenvalues_rad_s);
  EXPECT_EQ(srv.law.u_max, sim.law.u_max);
  EXPECT_EQ(srv.law.u_min, sim.law.u_min);
  EXPECT_EQ(srv.reference.v_max, sim.reference.v_max);
  EXPECT_EQ(srv.reference.a_max, sim.reference.a_max);
  EXPECT_EQ(srv.interval.max_interval_s, sim.interval.max_interval_s);
  EXPECT_EQ(plant.at("execution").at("mode"), s.server.periodic ? "periodic" : "on_measurement");
  EXPECT_DOUBLE_EQ(plant.at("execution").at("period_s").get<double>(), s.server.period_s);
  EXPECT_EQ(plant.at("command").at("valid_us").get<std::int64_t>(), s.server.valid_us);
  EXPECT_EQ(plant.at("command").at("apply_margin_us").get<std::int64_t>(),
            s.server.apply_margin_us);
  EXPECT_EQ(plant.at("command").at("horizon_steps").get<int>(), s.server.horizon_steps);
}

}  // namespace
}  // namespace aemc::sim

namespace aemc::sim {
namespace {

// ... and the plant client runs the simulated plant and network (Table II as in cil.json).
TEST(Sim, PlantConfigRunsTheSimulatedPlantAndNetwork) {
  const nlohmann::json sim = proto::ReadJsonFile(kConfigDir + "/cil.json");
  const nlohmann::json plant = proto::ReadJsonFile(kConfigDir + "/plant-cil.json");
  for (const char* key : {"plant", "sampling", "uplink", "downlink", "plant_clock_offset_us"}) {
    EXPECT_EQ(plant.at(key), sim.at(key)) << key;
  }
  EXPECT_EQ(plant.at("command_buffer").at("max_pending"), sim.at("command_buffer").at("max_pending"));
  EXPECT_EQ(plant.at("metrics").at("settle_after_s"), sim.at("metrics").at("settle_after_s"));
}

}  // namespace
}  // namespace aemc::sim
