// aemc-sim: determinism, the two case studies' defining behaviour, counter wrap in the rotary
// scenario, and bad configurations and flags with errors that name the field.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <sstream>
#include <stdexcept>
#include <string>

#include "aemc/plant/link.h"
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

// Issue 10 item 7: with Table II + 10 ms uniform jitter + 20 % bursty loss (Gilbert-Elliott,
// mean burst 4) on both links, tracking RMS after settling stays within 1.3x of the
// unimpaired run of the same seed, for seed 1 and summed over seeds 1-5 (the realisations
// aemc-sim --seed S and aemc-plant --seed S share). The bound is the requirement; the
// shipped loss-aware gains (eso.gain_interval_max_s = the 40 ms period) are what meet it, so
// the same runs with them off must exceed it (1.62x for seed 1, docs/results.md).
TEST(Sim, BurstyLossCostsAtMostThirtyPercentOfTracking) {
  const Scenario clean = Load("cil.json");
  ASSERT_GT(clean.design.gain_interval_max_s, 0.0);
  Scenario impaired = clean;
  plant::SetBurstLoss(&impaired.uplink, 0.2, 4.0);
  plant::SetBurstLoss(&impaired.downlink, 0.2, 4.0);
  plant::SetUniformJitter(&impaired.uplink, 0.01);
  plant::SetUniformJitter(&impaired.downlink, 0.01);
  Scenario impaired_off = impaired, clean_off = clean;
  impaired_off.design.gain_interval_max_s = clean_off.design.gain_interval_max_s = 0.0;
  double sum_clean = 0, sum_impaired = 0, sum_clean_off = 0, sum_impaired_off = 0;
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    RunOptions opt;
    opt.seed = seed;
    const double c = sim::Run(clean, "async-emc", opt).summary.tracking_rms;
    const double i = sim::Run(impaired, "async-emc", opt).summary.tracking_rms;
    const double c_off = sim::Run(clean_off, "async-emc", opt).summary.tracking_rms;
    const double i_off = sim::Run(impaired_off, "async-emc", opt).summary.tracking_rms;
    EXPECT_DOUBLE_EQ(c, c_off) << "seed " << seed << ": no interval exceeds 40 ms unimpaired";
    if (seed == 1) {
      EXPECT_LE(i / c, 1.3) << "seed 1: " << i << " m impaired vs " << c << " m";
      EXPECT_GT(i_off / c_off, 1.3) << "seed 1 without the loss-aware gains";
    }
    sum_clean += c;
    sum_impaired += i;
    sum_clean_off += c_off;
    sum_impaired_off += i_off;
  }
  EXPECT_LE(sum_impaired / sum_clean, 1.3);
  EXPECT_GT(sum_impaired_off / sum_clean_off, 1.3);
}

// The loss-aware gains must not cost under independent (Bernoulli) loss, where most gaps are
// one lost sample: eso.gain_gap_min_s (0.1 s) keeps the paper's gains there. Bound: within
// 3 % of the gains off, summed over seeds 1-5 at 10 % loss on both links (the simulator gives
// -0.2 %); the same loss-aware gains on every gap (gain_gap_min_s 0) cost +23 % over seeds
// 1-10 (docs/results.md), which this would catch.
TEST(Sim, LossAwareGainsDoNotCostUnderIndependentLoss) {
  Scenario on = Load("cil.json");
  ASSERT_GT(on.design.gain_gap_min_s, on.design.gain_interval_max_s);
  for (plant::LinkConfig* l : {&on.uplink, &on.downlink}) {
    l->loss.kind = plant::LossKind::kBernoulli;
    l->loss.p = 0.1;
  }
  Scenario off = on, every_gap = on;
  off.design.gain_interval_max_s = off.design.gain_gap_min_s = 0.0;
  every_gap.design.gain_gap_min_s = 0.0;
  double sum_on = 0, sum_off = 0, sum_every = 0;
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    RunOptions opt;
    opt.seed = seed;
    sum_on += sim::Run(on, "async-emc", opt).summary.tracking_rms;
    sum_off += sim::Run(off, "async-emc", opt).summary.tracking_rms;
    sum_every += sim::Run(every_gap, "async-emc", opt).summary.tracking_rms;
  }
  EXPECT_LE(sum_on / sum_off, 1.03);
  EXPECT_GT(sum_every / sum_off, 1.1);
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
  // The ESO eigenvalues follow T_i (Fig. 3): with the exact mapping lambda = exp(s T_i), so
  // the longest intervals (standstill) put them nearest 0 and short ones near 1.
  double lam_long = 1, lam_short = 0;
  for (const TraceRow& row : r.trace) {
    if (row.T_i_s > 0.04) lam_long = std::min(lam_long, row.eso_eig_re);
    if (row.T_i_s > 0 && row.T_i_s < 0.003) lam_short = std::max(lam_short, row.eso_eig_re);
  }
  const double pole = -s.design.observer_bandwidth_rad_s;
  EXPECT_LT(lam_long, std::exp(pole * 0.04) + 1e-9);
  EXPECT_GT(lam_long, 0.0);
  EXPECT_GT(lam_short, std::exp(pole * 0.003) - 1e-9);
}

// Issue 10 item 4: the shipped rotary design tracks a velocity step at 0.5, 1, 2 and 20 rad/s
// (with the -0.05 N m disturbance step at 6 s). Band, after settle_after_s: the mean rate
// (angle travelled over the window / its length, which the encoder resolves to one step over
// 7.5 s) within 1 % of the target, and the rate error RMS at the samples under 0.3 rad/s or
// 5 % of the target, whichever is larger. The 0.3 rad/s floor is the encoder's: at 0.5 rad/s
// a tick comes every 105 ms, the 50 ms timeouts in between repeat a stale angle, and one
// timeout sample resolves the rate only to delta-theta / 50 ms = 1 rad/s; the loop settles in
// a limit cycle around the target (measured 0.20 rad/s RMS at 0.5, 0.075 at 1, 0.11 at 2,
// 0.08 at 20).
TEST(Sim, RotaryTracksLowAndHighSpeeds) {
  for (const double r : {0.5, 1.0, 2.0, 20.0}) {
    Scenario s = Load("rotary.json");
    s.targets = {TargetStep{0.5, r, {}}};
    RunOptions opt;
    opt.keep_trace = true;
    const RunResult run = sim::Run(s, "async-emc", opt);
    EXPECT_TRUE(run.summary.stable) << r;
    EXPECT_LT(run.summary.tracking_rms, std::max(0.3, 0.05 * r)) << r;
    const double t0 = 0.5 + s.metrics.settle_after_s;
    const TraceRow* first = nullptr;
    for (const TraceRow& row : run.trace) {
      if (row.t_s >= t0) {
        first = &row;
        break;
      }
    }
    ASSERT_NE(first, nullptr);
    const TraceRow& last = run.trace.back();
    const double mean_rate = (last.y_true - first->y_true) / (last.t_s - first->t_s);
    EXPECT_NEAR(mean_rate, r, 0.01 * r) << r;
  }
}

// ... while the paper's forward-Euler design is refused (the frozen-interval loop is unstable
// from about 28 ms, below the encoder's 50 ms longest wait), and, run anyway with
// allow_uncertified as config/rotary-paper-euler.json ships, diverges at 0.5 and 1 rad/s.
TEST(Sim, RotaryPaperEulerDesignIsRefusedAndDiverges) {
  nlohmann::json j = proto::ReadJsonFile(kConfigDir + "/rotary-paper-euler.json");
  ASSERT_TRUE(j.at("design").at("allow_uncertified").get<bool>());
  j["design"].erase("allow_uncertified");
  try {
    ParseScenario(j, "scenario");
    ADD_FAILURE() << "the paper's Euler design was accepted";
  } catch (const std::invalid_argument& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("scenario.design: closed loop unstable at T = 0.03162 s (spectral "
                        "radius 1.2"),
              std::string::npos)
        << what;
    EXPECT_NE(what.find("or set allow_uncertified"), std::string::npos) << what;
  }
  std::string out, err;
  EXPECT_EQ(RunCli({"--config", kConfigDir + "/rotary-paper-euler.json", "--quiet",
                    "--duration", "1"},
                   &out, &err),
            0)
      << err;
  EXPECT_NE(err.find("aemc-sim: warning: scenario.design: closed loop unstable"),
            std::string::npos)
      << err;
  for (const double r : {0.5, 1.0}) {
    Scenario s = Load("rotary-paper-euler.json");
    s.targets = {TargetStep{0.5, r, {}}};
    const Summary sum = sim::Run(s, "async-emc", RunOptions{}).summary;
    EXPECT_FALSE(sum.stable) << r;
  }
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
  EXPECT_EQ(RunCli({"--config", kConfigDir + "/cil.json", "--gain-gap-min", "-0.1"}, &out, &err),
            2);
  EXPECT_NE(err.find("--gain-gap-min"), std::string::npos) << err;
  // A gap minimum below the scenario's T_c (0.04 s): refused by the ESO, naming both fields.
  EXPECT_NE(RunCli({"--config", kConfigDir + "/cil.json", "--gain-gap-min", "0.02", "--quiet"},
                   &out, &err),
            0);
  EXPECT_NE(err.find("eso.gain_gap_min_s = 0.02: must be 0 or >= eso.gain_interval_max_s = 0.04"),
            std::string::npos)
      << err;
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
// The fields a server plant config and a simulator scenario must agree on for the observer.
void ExpectSameModelAndObserver(const control::ControllerConfig& srv,
                                const control::ControllerConfig& sim) {
  EXPECT_EQ(srv.model.B(1, 0), sim.model.B(1, 0));
  EXPECT_EQ(srv.eso.kind, sim.eso.kind);
  EXPECT_EQ(srv.eso.discretization, sim.eso.discretization);
  EXPECT_EQ(srv.eso.mapping.kind, sim.eso.mapping.kind);
  EXPECT_EQ(srv.eso.eigenvalues_rad_s, sim.eso.eigenvalues_rad_s);
}

TEST(Sim, ServerConfigRunsTheSimulatedDesign) {
  const Scenario s = Load("cil.json");
  const control::ControllerConfig sim = EmcConfig(s);
  const nlohmann::json server = proto::ReadJsonFile(kConfigDir + "/server.json");
  const nlohmann::json& plant = server.at("plants").at(0);
  ASSERT_EQ(plant.at("id"), "cil1");
  const control::ControllerConfig srv =
      proto::ParseControllerConfig(plant.at("controller"), "server.plants[0].controller");
  ExpectSameModelAndObserver(srv, sim);
  EXPECT_EQ(srv.eso.gain_interval_max_s, sim.eso.gain_interval_max_s);
  EXPECT_EQ(srv.eso.gain_gap_min_s, sim.eso.gain_gap_min_s);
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

// config/server-rotary.json runs the certified design of config/rotary.json (issue 10 item 4:
// both shipped the paper's Euler-mapped dynamic ESO before; its interval limits are its own).
TEST(Sim, ServerRotaryConfigRunsTheSimulatedDesign) {
  const control::ControllerConfig sim = EmcConfig(Load("rotary.json"));
  const nlohmann::json server = proto::ReadJsonFile(kConfigDir + "/server-rotary.json");
  const control::ControllerConfig srv = proto::ParseControllerConfig(
      server.at("plants").at(0).at("controller"), "server.plants[0].controller");
  ExpectSameModelAndObserver(srv, sim);
  EXPECT_EQ(srv.law.discretization, sim.law.discretization);
  EXPECT_EQ(srv.law.mapping.kind, sim.law.mapping.kind);
  EXPECT_EQ(srv.law.eigenvalues_rad_s, sim.law.eigenvalues_rad_s);
  EXPECT_EQ(srv.law.u_max, sim.law.u_max);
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

namespace aemc::sim {
namespace {

// Case study 3 (docs/results.md): the 50 kg mass over the Table II link with a 5 Hz position
// sensor (sigma 0.5 m) and a 50 Hz velocity sensor (sigma 0.05 m/s), the plant starting 1 m
// from where an estimator without a position fix would put it. The bounds are comparisons
// between the runs (same seeds, same plant, link and targets), no stored figures:
//  - fused beats position-only on position estimation, tracking and velocity estimation;
//  - velocity-only cannot observe the position: its estimate keeps the 1 m initial error
//    (config p0_m = 1, so more than 0.8 m RMS), and fused beats it on position and tracking;
//  - on the velocity the design gives the velocity channel the (v, d) block and the position
//    channel none of it (docs/config.md, "Sensor channels"), so fused equals velocity-only up to
//    the interleaved position steps: within 5 %.
TEST(Sim, CaseStudyThreeFusedBeatsEitherSensorAlone) {
  const Scenario fused = Load("cil-fused.json");
  const Scenario pos = Load("cil-fused-position-only.json");
  const Scenario vel = Load("cil-fused-velocity-only.json");
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    RunOptions opt;
    opt.seed = seed;
    const Summary f = sim::Run(fused, "async-emc", opt).summary;
    const Summary p = sim::Run(pos, "async-emc", opt).summary;
    const Summary v = sim::Run(vel, "async-emc", opt).summary;
    SCOPED_TRACE("seed " + std::to_string(seed));
    ASSERT_TRUE(f.stable && p.stable);
    EXPECT_LT(f.estimation_rms, p.estimation_rms);
    EXPECT_LT(f.tracking_rms, p.tracking_rms);
    EXPECT_LT(f.rate_estimation_rms, p.rate_estimation_rms);
    EXPECT_GT(v.estimation_rms, 0.8);
    EXPECT_LT(f.estimation_rms, v.estimation_rms);
    EXPECT_LT(f.tracking_rms, v.tracking_rms);
    EXPECT_LT(f.rate_estimation_rms, 1.05 * v.rate_estimation_rms);
    // Every measurement of every channel is accounted for.
    ASSERT_EQ(f.channel_counters.size(), 2u);
    for (const auto& ch : f.channel_counters) {
      std::uint64_t received = 0, processed = 0;
      for (const auto& [k, n] : ch) {
        if (k == "received") received = n;
        if (k == "processed") processed = n;
      }
      EXPECT_GT(received, 0u);
      EXPECT_EQ(processed, received);
    }
    for (const auto& [k, n] : v.channel_counters.at(0)) {
      if (k == "received") {
        EXPECT_EQ(n, 0u);  // every position sample lost on its uplink
      }
    }
  }
}

TEST(Sim, SensorsAreSeededAndTheirFieldsChecked) {
  const Scenario s = Load("cil-fused.json");
  RunOptions opt;
  opt.seed = 5;
  const std::string a = sim::Run(s, "async-emc", opt).summary.ToJson().dump();
  EXPECT_EQ(a, sim::Run(s, "async-emc", opt).summary.ToJson().dump());
  opt.seed = 6;
  EXPECT_NE(a, sim::Run(s, "async-emc", opt).summary.ToJson().dump());
  const nlohmann::json base = proto::ReadJsonFile(kConfigDir + "/cil-fused.json");
  auto error = [&](const std::function<void(nlohmann::json&)>& edit) {
    nlohmann::json j = base;
    edit(j);
    try {
      ParseScenario(j, "scenario");
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("(accepted)");
  };
  EXPECT_NE(error([](nlohmann::json& j) {
              j["sensors"][1]["rate_hz"] = -5;
            }).find("scenario.sensors[1].rate_hz"),
            std::string::npos);
  EXPECT_NE(error([](nlohmann::json& j) {
              j["sensors"][0]["c"] = {1, 0};
            }).find("scenario.sensors[0].c: must be 3 finite numbers"),
            std::string::npos);
  EXPECT_NE(error([](nlohmann::json& j) { j["sensors"].erase(0); }).find("is not observable"),
            std::string::npos);
  EXPECT_NE(error([](nlohmann::json& j) {
              j["sensors"][1]["nosie_sd"] = 1;
            }).find("scenario.sensors[1].nosie_sd: unknown field"),
            std::string::npos);
  EXPECT_THROW(MakeController("pid", s), std::invalid_argument);
}

// A multi-row sensor in aemc-sim: case study 3's plant and link with one sensor reading
// position and velocity (c an array of two rows, y of size 2, one noise sample per row), against
// the same sensor with its position row alone (same rate, noise, seeds). Both track; the second
// row is a direct velocity measurement (sigma 0.05 m/s at 25 Hz), so the velocity estimate is
// better than the one inferred from the positions alone; every sample is processed (no y-size
// refusal); and a row of the wrong length is refused naming the sensor, the field and the row.
TEST(Sim, MultiRowSensorRunsAndItsVelocityRowHelps) {
  nlohmann::json base = proto::ReadJsonFile(kConfigDir + "/cil-fused.json");
  base["duration_s"] = 30.0;
  base["sensors"] = nlohmann::json::array({{{"c", {{1.0, 0.0, 0.0}, {0.0, 1.0, 0.0}}},
                                            {"rate_hz", 25.0},
                                            {"noise_sd", 0.05},
                                            {"seed", 21}}});
  nlohmann::json one_row = base;
  one_row["sensors"][0]["c"] = {1.0, 0.0, 0.0};
  const Scenario pv = ParseScenario(base, "scenario");
  const Scenario p = ParseScenario(one_row, "scenario");
  ASSERT_EQ(EmcConfig(pv).channel_sizes, (std::vector<int>{2}));
  EXPECT_EQ(EmcConfig(pv).model.ny, 2);
  EXPECT_TRUE(EmcConfig(p).channel_sizes.empty());  // one row: the one-sensor plant as before
  RunOptions opt;
  opt.seed = 1;
  const Summary a = sim::Run(pv, "async-emc", opt).summary;
  const Summary b = sim::Run(p, "async-emc", opt).summary;
  ASSERT_TRUE(a.stable && b.stable);
  EXPECT_LT(a.rate_estimation_rms, b.rate_estimation_rms);
  ASSERT_EQ(a.channel_counters.size(), 1u);
  std::uint64_t received = 0, processed = 0;
  for (const auto& [k, n] : a.channel_counters[0]) {
    if (k == "received") received = n;
    if (k == "processed") processed = n;
  }
  EXPECT_GT(received, 500u);  // 25 Hz for 30 s, less the link's losses
  EXPECT_EQ(processed, received);
  nlohmann::json bad = base;
  bad["sensors"][0]["c"][1] = {0.0, 1.0};
  try {
    ParseScenario(bad, "scenario");
    ADD_FAILURE() << "accepted a short row";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("scenario.sensors[0].c: row 1 must be 3 finite numbers"),
              std::string::npos)
        << e.what();
  }
}

}  // namespace
}  // namespace aemc::sim
