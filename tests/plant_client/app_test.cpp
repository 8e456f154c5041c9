// aemc-plant's logic with an in-process fake transport: config parsing and its errors, the
// command line's exit codes, pacing on the steady clock, command decoding and rejection, the
// command buffer seen through the echo, impairments, traces and the summary.
#include "aemc/plant_app/app.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <fstream>
#include <functional>
#include <sstream>
#include <thread>

#include "aemc/plant/json_config.h"
#include "aemc/plant_app/cli.h"
#include "aemc/plant_app/config.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/controller_config.h"
#include "cmd_payload.h"
#include "fake_transport.h"

namespace aemc::plant_app {
namespace {

using nlohmann::json;
using std::chrono::milliseconds;
using testing::FakeTransport;
using testing::Published;
using Clock = std::chrono::steady_clock;

const char kMeasTopic[] = "aemc/v1/plant/cil1/meas";
const char kCmdTopic[] = "aemc/v1/plant/cil1/cmd";
const char kTargetTopic[] = "aemc/v1/plant/cil1/target";
const char kStatusTopic[] = "aemc/v1/plant/cil1/status";
constexpr std::int64_t kOffset = 987654321;  // plant_clock_offset_us of config/plant-cil.json

std::string Source(const std::string& rel) { return std::string(AEMC_SOURCE_DIR) + "/" + rel; }

// config/plant-cil.json without the network delay (short runs), quiet logs.
json BaseJson() {
  json j = proto::ReadJsonFile(Source("config/plant-cil.json"));
  j["uplink"]["delay_s"] = 0.0;
  j["downlink"]["delay_s"] = 0.0;
  j["duration_s"] = 0.5;
  j["broker"]["connect_wait_s"] = 0;
  j["logging"]["counters_period_s"] = 0;
  return j;
}

// Nearest-rank percentile q (0 < q <= 1) of |values|.
double PercentileAbs(std::vector<double> v, double q) {
  for (double& x : v) x = std::abs(x);
  std::sort(v.begin(), v.end());
  if (v.empty()) return 0.0;
  const auto rank = static_cast<std::size_t>(std::ceil(q * static_cast<double>(v.size())));
  return v[std::max<std::size_t>(rank, 1) - 1];
}

// The pacing verdict on the deviations (ms) of handling times from their schedule. Stated
// tolerance: median within 1 ms and the 95th percentile within 5 ms (p99 and max are printed).
// Unloaded, this machine gives p50 ~0.2 ms, p99 0.2-1.5 ms, max <= 3 ms; with every core busy
// (ctest -j2 next to compilers) a process is stalled now and then for several ms and p99 reached
// 5.4 ms once with the pacing itself correct, hence p95 for the tail. A loop that ran free,
// ignored the pace, drifted or woke coarsely (polling) fails on the median: its deviations are
// systematic, not a few outliers. The mass schedules space events 10 ms of wall time apart
// over ~200 events, so that one stall spoils one or two.
void ExpectOnSchedule(const std::vector<double>& dev_ms, double tail = 0.95) {
  const double p50 = PercentileAbs(dev_ms, 0.5), pt = PercentileAbs(dev_ms, tail),
               p99 = PercentileAbs(dev_ms, 0.99), mx = PercentileAbs(dev_ms, 1.0);
  std::printf(
      "pacing: %zu events, |deviation| p50 %.3f ms, p%.0f %.3f ms, p99 %.3f ms, max %.3f ms\n",
      dev_ms.size(), p50, tail * 100, pt, p99, mx);
  EXPECT_LT(p50, 1.0);
  EXPECT_LT(pt, 5.0) << "p50 " << p50 << " ms, max " << mx << " ms";
}

std::vector<std::pair<proto::Meas, Clock::time_point>> Measurements(
    const FakeTransport& t, const std::string& topic = kMeasTopic) {
  std::vector<std::pair<proto::Meas, Clock::time_point>> out;
  proto::Limits limits;  // y of 1 row, or of a multi-row sensor's rows
  limits.ny = control::kMaxOutputs;
  limits.ny_min = 1;
  for (const Published& p : t.On(topic)) {
    auto d = proto::decode_meas(p.message.payload, limits);
    EXPECT_TRUE(d.ok()) << p.message.payload;
    if (d.ok()) out.emplace_back(d.value(), p.at);
  }
  return out;
}

using testing::Cmd;

// One PlantApp run on a thread, with a fake transport and the samples recorded.
class Harness {
 public:
  explicit Harness(const PlantAppConfig& config, RunOptions options = {}) {
    options.on_sample = [this](const SampleRecord& r) {
      std::lock_guard<std::mutex> lock(mu_);
      samples_.push_back(r);
    };
    app_ = std::make_unique<PlantApp>(config, transport, std::move(options));
  }
  ~Harness() {
    if (thread_.joinable()) {
      app_->RequestStop();
      thread_.join();
    }
  }
  void Start() {
    thread_ = std::thread([this] { summary_ = app_->Run(); });
  }
  Summary Join() {
    thread_.join();
    return summary_;
  }
  void Stop() { app_->RequestStop(); }
  // Waits for the first measurement and returns its plant clock stamp.
  std::int64_t FirstStamp() {
    EXPECT_TRUE(transport.WaitUntil(
        [](const std::vector<Published>& v) {
          return std::any_of(v.begin(), v.end(),
                             [](const Published& p) { return p.message.topic == kMeasTopic; });
        },
        milliseconds(3000)));
    auto m = Measurements(transport);
    return m.empty() ? 0 : m.front().first.t_us.value_or(0);
  }
  std::vector<SampleRecord> samples() {
    std::lock_guard<std::mutex> lock(mu_);
    return samples_;
  }

  FakeTransport transport;

 private:
  std::unique_ptr<PlantApp> app_;
  std::thread thread_;
  Summary summary_;
  std::mutex mu_;
  std::vector<SampleRecord> samples_;
};

std::vector<std::vector<std::string>> ReadCsv(const std::string& file) {
  std::ifstream in(file);
  std::vector<std::vector<std::string>> rows;
  std::string line;
  while (std::getline(in, line)) {
    std::vector<std::string> cells;
    std::stringstream ss(line);
    std::string cell;
    while (std::getline(ss, cell, ',')) cells.push_back(cell);
    if (!line.empty() && line.back() == ',') cells.emplace_back();
    rows.push_back(cells);
  }
  return rows;
}

std::string TempPath(const std::string& name) {
  const char* dir = std::getenv("TMPDIR");
  return std::string(dir ? dir : "/tmp") + "/plantapp_" + std::to_string(::getpid()) + "_" + name;
}

// ---------------------------------------------------------------------------------------------
// Configuration

TEST(PlantAppConfig, ExampleConfigsParseWithTheSimulatorsTableIIValues) {
  const PlantAppConfig c = LoadPlantAppConfig(Source("config/plant-cil.json"));
  EXPECT_EQ(c.plant_id, "cil1");
  EXPECT_EQ(c.kind, PlantKind::kMass);
  // The same plant, link and buffer values as the simulator's scenario config/cil.json.
  const json sim = proto::ReadJsonFile(Source("config/cil.json"));
  const json& sm = sim["plant"]["mass"];
  EXPECT_EQ(c.mass.mass_kg, sm["mass_kg"].get<double>());
  EXPECT_EQ(c.mass.mass_kg, 50.0);
  EXPECT_EQ(c.mass.actuator_noise_power, sm["actuator_noise_power"].get<double>());
  EXPECT_EQ(c.mass.sensor_noise_power, sm["sensor_noise_power"].get<double>());
  EXPECT_EQ(c.mass.noise_power_mode, plant::NoisePowerMode::kBandLimited);
  ASSERT_EQ(c.mass.disturbance.steps.size(), 1u);
  EXPECT_EQ(c.mass.disturbance.steps[0].t0_s, 30.0);
  EXPECT_EQ(c.mass.disturbance.steps[0].amplitude, 20.0);
  EXPECT_EQ(c.sampling.period_us, sim["sampling"]["period_us"].get<std::int64_t>());
  EXPECT_EQ(c.sampling.period_us, 40000);
  EXPECT_EQ(c.mass.sample_period_us, 40000);
  EXPECT_EQ(c.uplink.delay_s, sim["uplink"]["delay_s"].get<double>());
  EXPECT_EQ(c.downlink.delay_s, sim["downlink"]["delay_s"].get<double>());
  EXPECT_DOUBLE_EQ(c.uplink.delay_s + c.downlink.delay_s, 0.83);
  EXPECT_EQ(c.command_buffer.max_pending, sim["command_buffer"]["max_pending"].get<std::size_t>());
  EXPECT_EQ(c.command_buffer.max_pending, 64u);
  EXPECT_EQ(c.plant_clock_offset_us, sim["plant_clock_offset_us"].get<std::int64_t>());
  EXPECT_EQ(c.broker.client_id, "aemc-plant-cil1");

  const PlantAppConfig r = LoadPlantAppConfig(Source("config/plant-rotary.json"));
  const json rs = proto::ReadJsonFile(Source("config/rotary.json"))["plant"]["rotary"];
  EXPECT_EQ(r.kind, PlantKind::kRotary);
  EXPECT_EQ(r.plant_id, "rotary1");
  EXPECT_EQ(r.rotary.inertia_kg_m2, rs["inertia_kg_m2"].get<double>());
  EXPECT_EQ(r.rotary.encoder_step_rad, rs["encoder_step_rad"].get<double>());
  EXPECT_EQ(r.rotary.timer_bits, 16);
  EXPECT_EQ(r.rotary.timer_base_us, 100);
  EXPECT_EQ(r.rotary.longest_wait_us, rs["longest_wait_us"].get<std::int64_t>());
}

struct ErrorCase {
  std::function<void(json&)> mutate;
  std::string expected;  // substring of the error
};

// Each case's mutation of base() must make ParsePlantAppConfig throw an error containing
// `expected` (base() itself must parse).
void ExpectParseErrors(const std::function<json()>& base, const std::vector<ErrorCase>& cases) {
  ASSERT_NO_THROW(ParsePlantAppConfig(base()));
  for (const ErrorCase& c : cases) {
    json j = base();
    c.mutate(j);
    try {
      ParsePlantAppConfig(j);
      ADD_FAILURE() << "accepted; expected an error containing: " << c.expected;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(c.expected), std::string::npos)
          << "error: " << e.what() << "\nexpected to contain: " << c.expected;
    }
  }
}

TEST(PlantAppConfig, ErrorsNameTheFieldAndTheValue) {
  const std::vector<ErrorCase> cases = {
      {[](json& j) { j["colour"] = "red"; }, "colour: unknown field"},
      {[](json& j) { j["plant_id"] = "bad id"; }, "plant_id: must be 1 to 64 characters"},
      {[](json& j) { j["topic_prefix"] = "a/+/b"; }, "topic_prefix"},
      {[](json& j) { j["broker"]["uri"] = "http://x"; }, "broker.uri: must be tcp://"},
      {[](json& j) { j["broker"]["keepalive_s"] = 0; },
       "broker.keepalive_s: must be in [1, 65535] (got 0)"},
      {[](json& j) { j["broker"]["tls"] = json::object(); }, "broker.tls: needs an ssl://"},
      {[](json& j) { j["broker"]["extra"] = 1; }, "broker.extra: unknown field"},
      {[](json& j) { j["broker"]["offline_buffer"] = -1; },
       "broker.offline_buffer: must be in [0, 100000] (got -1)"},
      {[](json& j) { j["broker"]["offline_flush_wait_s"] = 61; },
       "broker.offline_flush_wait_s: must be in [0, 60] (got 61)"},
      {[](json& j) { j["broker"]["reconnect_min_s"] = 0.001; },
       "broker.reconnect_min_s: must be in [0.01, 3600] (got 0.001)"},
      {[](json& j) { j.erase("plant"); }, "plant: required object is missing"},
      {[](json& j) { j["plant"]["kind"] = "tank"; },
       "plant.kind: must be one of \"mass\", \"rotary\", \"matrices\" (got \"tank\")"},
      {[](json& j) { j["plant"]["rotary"] = json::object(); },
       "plant.rotary: given for \"kind\": \"mass\""},
      {[](json& j) { j["plant"]["mass"]["mass_kg"] = -1.0; }, "plant.mass.mass_kg"},
      {[](json& j) { j["plant"]["mass"]["sample_period_us"] = 1000; },
       "plant.mass.sample_period_us: is set by sampling.period_us"},
      {[](json& j) { j["plant"]["mass"]["wheels"] = 4; }, "plant.mass.wheels"},
      {[](json& j) { j["sampling"]["period_us"] = 0; },
       "sampling.period_us: must be in [100, 3600000000] (got 0)"},
      {[](json& j) { j["sampling"]["jitter_us"] = -5; }, "sampling.jitter_us"},
      {[](json& j) {
         j["uplink"]["loss"] = {{"kind", "bernoulli"}, {"p", 1.5}};
       },
       "uplink.loss.p"},
      {[](json& j) { j["downlink"]["delay_s"] = -0.1; }, "downlink.delay_s"},
      {[](json& j) { j["downlink"]["trace"] = true; }, "downlink.trace: is set by --trace-csv"},
      {[](json& j) {
         j["command_buffer"]["nu"] = 2;
         j["command_buffer"]["safe_u"] = json::array();
       },
       "command_buffer.nu: must be 1"},
      {[](json& j) { j["command_buffer"]["safe_u"] = json::array({"a"}); },
       "command_buffer.safe_u"},
      {[](json& j) { j["command_buffer"]["max_horizon"] = 33; },
       "command_buffer.max_horizon: must be at most 32"},
      {[](json& j) { j["plant_clock_offset_us"] = -1; }, "plant_clock_offset_us"},
      {[](json& j) { j["duration_s"] = "long"; }, "duration_s: must be a number (got \"long\")"},
      {[](json& j) { j["seed"] = 1.5; }, "seed: must be an integer (got 1.5)"},
      {[](json& j) { j["pacing"]["pace"] = 0; }, "pacing.pace: must be in (0, 1000] (got 0)"},
      {[](json& j) { j["pacing"]["overrun_tolerance_us"] = 0; }, "pacing.overrun_tolerance_us"},
      {[](json& j) { j["metrics"]["settle_after_s"] = -1; }, "metrics.settle_after_s"},
      {[](json& j) { j["logging"]["verbose"] = true; }, "logging.verbose: unknown field"},
      {[](json& j) { j["console"]["status_period_s"] = 0; }, "console.status_period_s"},
  };
  ExpectParseErrors(BaseJson, cases);
  // The rotary plant samples on encoder edges: a sampling block is an error there.
  json r = proto::ReadJsonFile(Source("config/plant-rotary.json"));
  r["sampling"] = {{"period_us", 1000}};
  try {
    ParsePlantAppConfig(r);
    ADD_FAILURE() << "sampling accepted for the rotary plant";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("sampling: only for"), std::string::npos) << e.what();
  }
}

// config/plant-cil-fused.json is case study 3's plant: config/cil-fused.json's plant, link and
// sensors, read by the same reader as aemc-sim's (plant::sensor_specs_from_json).
TEST(PlantAppConfig, FusedPlantConfigIsTheSimulatorsCaseStudyThree) {
  const PlantAppConfig c = LoadPlantAppConfig(Source("config/plant-cil-fused.json"));
  const json sim = proto::ReadJsonFile(Source("config/cil-fused.json"));
  EXPECT_EQ(c.plant_id, "fused1");
  EXPECT_EQ(c.mass.p0_m, sim["plant"]["mass"]["p0_m"].get<double>());
  EXPECT_EQ(c.mass.seed, sim["plant"]["mass"]["seed"].get<std::uint64_t>());
  EXPECT_EQ(c.sampling.period_us, sim["sampling"]["period_us"].get<std::int64_t>());
  EXPECT_EQ(c.uplink.delay_s, sim["uplink"]["delay_s"].get<double>());
  EXPECT_EQ(c.downlink.delay_s, sim["downlink"]["delay_s"].get<double>());
  EXPECT_EQ(c.plant_clock_offset_us, sim["plant_clock_offset_us"].get<std::int64_t>());
  const plant::LinkConfig up = plant::link_config_from_json(sim["uplink"], "uplink");
  const auto want = plant::sensor_specs_from_json(sim["sensors"], "sensors", up, 4);
  ASSERT_EQ(c.sensors.size(), 2u);
  ASSERT_EQ(want.size(), 2u);
  for (std::size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(c.sensors[i].c, want[i].c) << i;
    EXPECT_EQ(c.sensors[i].period_us, want[i].period_us) << i;
    EXPECT_EQ(c.sensors[i].jitter_us, want[i].jitter_us) << i;
    EXPECT_EQ(c.sensors[i].phase_us, want[i].phase_us) << i;
    EXPECT_EQ(c.sensors[i].noise_sd, want[i].noise_sd) << i;
    EXPECT_EQ(c.sensors[i].seed, want[i].seed) << i;
    EXPECT_EQ(c.sensors[i].uplink.delay_s, want[i].uplink.delay_s) << i;
    EXPECT_EQ(c.sensors[i].uplink.seed, want[i].uplink.seed) << i;
  }
  // Case study 3's numbers (docs/results.md): 5 Hz position (sd 0.5 m), 50 Hz velocity (0.05).
  EXPECT_EQ(c.sensors[0].period_us, 200'000);
  EXPECT_EQ(c.sensors[1].period_us, 20'000);
  EXPECT_EQ(c.sensors[1].c, (std::vector<double>{0.0, 1.0, 0.0}));
}

TEST(PlantAppConfig, SensorErrorsNameTheSensorTheFieldAndTheValue) {
  auto two = [] {
    json j = BaseJson();
    j["sensors"] = json::array(
        {{{"c", {1.0, 0.0, 0.0}}, {"rate_hz", 5.0}}, {{"c", {0.0, 1.0, 0.0}}, {"rate_hz", 50.0}}});
    return j;
  };
  const std::vector<ErrorCase> cases = {
      {[](json& j) { j["sensors"][1]["rate_hz"] = -5; },
       "sensors[1].rate_hz: must be in (0, 1e+06] (got -5)"},
      {[](json& j) { j["sensors"][0].erase("rate_hz"); }, "sensors[0].rate_hz"},
      {[](json& j) { j["sensors"][1]["rate_hz"] = 20000; },
       "sensors[1].rate_hz: must give a period of at least 100 us (got 20000)"},
      {[](json& j) {
         j["sensors"][0]["c"] = {1.0, 0.0};
       },
       "sensors[0].c: must be 3 finite numbers over (position, velocity, disturbance) (got "
       "[1.0,0.0])"},
      {[](json& j) {
         j["sensors"][1]["c"] = {0.0, 0.0, 0.0};
       },
       "sensors[1].c: must not be all zero"},
      {[](json& j) {
         j["sensors"][1]["c"] = {0.0, 1.0, 1.0};
       },
       "sensors[1].c: the simulated"},
      {[](json& j) { j["sensors"][1]["noise_sd"] = -0.1; },
       "sensors[1].noise_sd: must be in [0, 1e+09] (got -0.1)"},
      {[](json& j) { j["sensors"][0]["jitter_us"] = -1; }, "sensors[0].jitter_us"},
      {[](json& j) { j["sensors"][1]["phase_us"] = 0.5; },
       "sensors[1].phase_us: must be an integer (got 0.5)"},
      {[](json& j) { j["sensors"][1]["nosie_sd"] = 1; }, "sensors[1].nosie_sd: unknown field"},
      {[](json& j) {
         j["sensors"][1]["uplink"] = {{"loss", {{"kind", "bernoulli"}, {"p", 2}}}};
       },
       "sensors[1].uplink.loss.p"},
      {[](json& j) {
         j["sensors"][0]["uplink"] = {{"trace", true}};
       },
       "sensors[0].uplink.trace: is set by --trace-csv"},
      {[](json& j) { j["sensors"] = json::array(); },
       "sensors: must be an array of 1 to 4 sensor objects (got 0)"},
      {[](json& j) { j["sensors"] = 3; },
       "sensors: must be an array of 1 to 4 sensor objects (got 3)"},
  };
  ExpectParseErrors(two, cases);
  ExpectParseErrors([] { return proto::ReadJsonFile(Source("config/plant-rotary.json")); },
                    {{[&](json& r) { r["sensors"] = two()["sensors"]; }, "sensors: not for"}});
  // The uplink options reach every sensor's uplink, and their errors name the sensor.
  PlantAppConfig c = ParsePlantAppConfig(two());
  Overrides o;
  o.uplink_delay_s = 0.25;
  o.loss = 0.1;
  ApplyOverrides(o, &c);
  for (const plant::SensorSpec& sp : c.sensors) {
    EXPECT_EQ(sp.uplink.delay_s, 0.25);
    EXPECT_EQ(sp.uplink.loss.kind, plant::LossKind::kBernoulli);
  }
  o = Overrides{};
  o.uplink_delay_s = -1.0;
  try {
    ApplyOverrides(o, &c);
    ADD_FAILURE() << "a negative uplink delay accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("uplink.delay_s"), std::string::npos) << e.what();
  }
}

TEST(PlantAppConfig, OverridesReplaceTheFileValuesAndAreChecked) {
  PlantAppConfig c = ParsePlantAppConfig(BaseJson());
  Overrides o;
  o.plant_id = "p7";
  o.broker = "tcp://127.0.0.1:1999";
  o.uplink_delay_s = 0.2;
  o.burst_loss = 0.2;
  o.burst_length = 5.0;
  o.jitter_s = 0.01;
  o.pace = 2.0;
  ApplyOverrides(o, &c);
  EXPECT_EQ(c.plant_id, "p7");
  EXPECT_EQ(c.broker.client_id, "aemc-plant-p7");  // the default follows the id
  EXPECT_EQ(c.broker.uri, "tcp://127.0.0.1:1999");
  EXPECT_EQ(c.uplink.delay_s, 0.2);
  EXPECT_EQ(c.pacing.pace, 2.0);
  EXPECT_EQ(c.uplink.loss.kind, plant::LossKind::kGilbertElliott);
  EXPECT_EQ(c.downlink.loss.kind, plant::LossKind::kGilbertElliott);
  // Mean loss of the Gilbert model (loss only in Bad) = P(Bad) = p_gb / (p_gb + p_bg) = 0.2.
  EXPECT_NEAR(c.uplink.loss.mean_loss_rate(), 0.2, 1e-12);
  EXPECT_NEAR(c.uplink.loss.mean_bad_run(), 5.0, 1e-12);
  EXPECT_EQ(c.downlink.jitter.kind, plant::JitterKind::kUniform);
  EXPECT_EQ(c.downlink.jitter.max_s, 0.01);

  Overrides bad;
  bad.plant_id = "no/slash";
  EXPECT_THROW(ApplyOverrides(bad, &c), std::invalid_argument);
  Overrides bad_uri;
  bad_uri.broker = "127.0.0.1:1883";
  try {
    ApplyOverrides(bad_uri, &c);
    ADD_FAILURE();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("--broker"), std::string::npos) << e.what();
  }
}

TEST(PlantAppConfig, ClockStepsParseSortAndNameTheFlagAndValueWhenBad) {
  const ClockStep a = ParseClockStep("5:3");
  EXPECT_EQ(a.at_us, 5'000'000);
  EXPECT_EQ(a.delta_us, 3'000'000);
  const ClockStep b = ParseClockStep("12.5:-10");
  EXPECT_EQ(b.at_us, 12'500'000);
  EXPECT_EQ(b.delta_us, -10'000'000);
  EXPECT_EQ(ParseClockStep("0:3600").delta_us, 3'600'000'000);

  for (const char* bad : {"", "5", "5:", ":3", "x:3", "5:y", "5:3s", "-1:3", "5:0", "5:nan",
                          "5:inf", "5:2e6", "5:1e-7"}) {
    try {
      ParseClockStep(bad);
      ADD_FAILURE() << "accepted \"" << bad << "\"";
    } catch (const std::invalid_argument& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find("--clock-step"), std::string::npos) << what;
      EXPECT_NE(what.find(std::string("\"") + bad + "\""), std::string::npos) << what;
    }
  }

  PlantAppConfig c = ParsePlantAppConfig(BaseJson());
  Overrides o;
  o.clock_steps = {"9:-3", "4:3"};
  ApplyOverrides(o, &c);
  ASSERT_EQ(c.clock_steps.size(), 2u);
  EXPECT_EQ(c.clock_steps[0].at_us, 4'000'000);  // in time order
  EXPECT_EQ(c.clock_steps[1].delta_us, -3'000'000);

  PlantAppConfig r = LoadPlantAppConfig(Source("config/plant-rotary.json"));
  try {
    ApplyOverrides(o, &r);
    ADD_FAILURE() << "--clock-step accepted for the rotary plant";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("--clock-step: only for the mass plant"),
              std::string::npos)
        << e.what();
  }

  std::ostringstream out, err;
  const std::string cil = Source("config/plant-cil.json");
  EXPECT_EQ(PlantMain({"aemc-plant", "--config", cil, "--clock-step", "5:zero"}, out, err),
            kExitUsage);
  EXPECT_NE(err.str().find("--clock-step"), std::string::npos) << err.str();
  EXPECT_NE(err.str().find("5:zero"), std::string::npos) << err.str();
}

TEST(PlantAppConfig, ClientOptionsCarryTheOfflineWillAndTheStatusIsRetained) {
  const PlantAppConfig c = ParsePlantAppConfig(BaseJson());
  const mqtt::ClientOptions o = MakeClientOptions(c);
  ASSERT_TRUE(o.will.has_value());
  EXPECT_EQ(o.will->topic, kStatusTopic);
  EXPECT_TRUE(o.will->retained);
  EXPECT_EQ(o.will->qos, 1);
  auto s = proto::decode_status(o.will->payload);
  ASSERT_TRUE(s.ok()) << o.will->payload;
  EXPECT_EQ(s.value().state, proto::Status::State::kOffline);
  EXPECT_EQ(o.client_id, "aemc-plant-cil1");
  EXPECT_EQ(o.keepalive_s, 10);
}

// ---------------------------------------------------------------------------------------------
// Command line

TEST(PlantAppCli, ExitCodesForUsageConfigHelpAndVersion) {
  std::ostringstream out, err;
  EXPECT_EQ(PlantMain({"aemc-plant", "--help"}, out, err), kExitOk);
  EXPECT_NE(out.str().find("--uplink-delay"), std::string::npos);
  out.str("");
  EXPECT_EQ(PlantMain({"aemc-plant", "--version"}, out, err), kExitOk);
  EXPECT_NE(out.str().find(std::string("aemc-plant ") + Version()), std::string::npos) << out.str();

  const std::string cil = Source("config/plant-cil.json");
  EXPECT_EQ(PlantMain({"aemc-plant"}, out, err), kExitUsage);  // --config is required
  EXPECT_EQ(PlantMain({"aemc-plant", "--config", cil, "--frobnicate"}, out, err), kExitUsage);
  EXPECT_EQ(PlantMain({"aemc-plant", "--config", cil, "--pace", "0"}, out, err), kExitUsage);
  EXPECT_EQ(PlantMain({"aemc-plant", "--config", cil, "--loss", "1.5"}, out, err), kExitUsage);
  EXPECT_EQ(PlantMain({"aemc-plant", "--config", cil, "--log-level", "loud"}, out, err),
            kExitUsage);
  err.str("");
  EXPECT_EQ(PlantMain({"aemc-plant", "--config", cil, "--plant-id", "a b"}, out, err), kExitUsage);
  EXPECT_NE(err.str().find("--plant-id"), std::string::npos) << err.str();
  EXPECT_EQ(PlantMain({"aemc-plant", "--config", cil, "--summary-json", "/nonexistent/dir/s.json"},
                      out, err),
            kExitUsage);

  err.str("");
  EXPECT_EQ(PlantMain({"aemc-plant", "--config", "/nonexistent/plant.json"}, out, err),
            kExitConfig);
  EXPECT_NE(err.str().find("/nonexistent/plant.json"), std::string::npos) << err.str();

  const std::string bad = TempPath("bad.json");
  json j = BaseJson();
  j["plant"]["mass"]["mass_kg"] = 0.0;
  std::ofstream(bad) << j.dump();
  err.str("");
  EXPECT_EQ(PlantMain({"aemc-plant", "--config", bad}, out, err), kExitConfig);
  EXPECT_NE(err.str().find("plant.mass.mass_kg"), std::string::npos) << err.str();
  EXPECT_NE(err.str().find(bad), std::string::npos) << err.str();
  std::ofstream(bad) << "{\"plant_id\": ";
  EXPECT_EQ(PlantMain({"aemc-plant", "--config", bad}, out, err), kExitConfig);
  std::remove(bad.c_str());
}

// ---------------------------------------------------------------------------------------------
// Pacing. Tolerance: a sample is published within 5 ms (99th percentile) of its scheduled
// wall time start + t / pace; typical wake-up latency is well under 1 ms, the bound leaves room
// for a loaded CI machine. A loop that ran free (as fast as possible) or drifted would publish
// the 0.5 s of samples in microseconds, or late by tens of ms, and fail.

TEST(PlantAppPacing, SamplesFollowTheSteadyClockAtPace1) {
  json j = BaseJson();
  j["duration_s"] = 2.0;
  j["sampling"]["period_us"] = 10000;
  Harness h(ParsePlantAppConfig(j));
  h.Start();
  const Summary s = h.Join();
  const auto meas = Measurements(h.transport);
  // Samples at t = 0, 10, ..., 2000 ms (the end time is included).
  ASSERT_EQ(meas.size(), 201u);
  EXPECT_EQ(s.samples, 201u);
  EXPECT_EQ(s.published, 201u);
  std::vector<double> dev_ms;
  for (std::size_t i = 0; i < meas.size(); ++i) {
    const proto::Meas& m = meas[i].first;
    EXPECT_EQ(m.seq, i + 1);
    ASSERT_TRUE(m.t_us.has_value());
    EXPECT_EQ(*m.t_us, kOffset + static_cast<std::int64_t>(i) * 10000);
    const auto scheduled = s.start + std::chrono::microseconds(*m.t_us - kOffset);
    dev_ms.push_back(std::chrono::duration<double, std::milli>(meas[i].second - scheduled).count());
  }
  ExpectOnSchedule(dev_ms);  // publish time vs schedule
  EXPECT_GE(s.wall_s, 1.999);
  EXPECT_LT(s.wall_s, 2.3);
  EXPECT_EQ(s.stopped_by, "duration");
  EXPECT_DOUBLE_EQ(s.duration_s, 2.0);
  EXPECT_EQ(s.ti_sampled.n, 200u);
  EXPECT_NEAR(s.ti_sampled.mean_s, 0.01, 1e-15);
  EXPECT_EQ(s.ti_sampled.std_s, 0.0);
  EXPECT_EQ(s.pacing.events, 402u);  // 201 samples and their 201 publishes
}

TEST(PlantAppPacing, PaceScalesPlantTimeAgainstWallTime) {
  json j = BaseJson();
  j["duration_s"] = 8.0;
  j["pacing"]["pace"] = 4.0;  // 40 ms samples every 10 ms of wall time
  Harness h(ParsePlantAppConfig(j));
  h.Start();
  const Summary s = h.Join();
  const auto meas = Measurements(h.transport);
  ASSERT_EQ(meas.size(), 201u);  // 0..8000 ms of plant time
  std::vector<double> dev_ms;
  for (const auto& [m, at] : meas) {
    const auto scheduled = s.start + std::chrono::microseconds((*m.t_us - kOffset) / 4);
    dev_ms.push_back(std::chrono::duration<double, std::milli>(at - scheduled).count());
  }
  ExpectOnSchedule(dev_ms);
  EXPECT_GE(s.wall_s, 1.999);  // 8 s of plant time at pace 4
  EXPECT_LT(s.wall_s, 2.3);
}

TEST(PlantAppPacing, OverrunIsCountedAndTheScheduleKept) {
  Harness h(ParsePlantAppConfig(BaseJson()));
  // The 5th publish (the sample at 160 ms) stalls the loop for 100 ms: the samples due at
  // 200 and 240 ms are handled about 60 and 20 ms late.
  h.transport.set_publish_hook([](std::size_t n) {
    if (n == 6) std::this_thread::sleep_for(milliseconds(100));  // 1st message is the status
  });
  h.Start();
  const Summary s = h.Join();
  EXPECT_GE(s.pacing.overruns, 1u);
  EXPECT_GE(s.pacing.max_lateness_ms, 40.0);
  EXPECT_LT(s.pacing.max_lateness_ms, 200.0);
  const auto meas = Measurements(h.transport);
  ASSERT_EQ(meas.size(), 13u) << "late samples are still taken, none skipped";
  for (std::size_t i = 1; i < meas.size(); ++i) {
    EXPECT_EQ(*meas[i].first.t_us - *meas[i - 1].first.t_us, 40000) << "at " << i;
  }
}

TEST(PlantAppClock, ClockStepsMoveTheStampsFromTheSampleAtTheirTime) {
  PlantAppConfig c = ParsePlantAppConfig(BaseJson());  // 40 ms samples, 0.5 s
  Overrides o;
  o.clock_steps = {"0.4:-10", "0.2:3"};
  ApplyOverrides(o, &c);
  Harness h(c);
  h.Start();
  const Summary s = h.Join();
  const auto meas = Measurements(h.transport);
  ASSERT_EQ(meas.size(), 13u);  // 0..480 ms
  for (std::size_t i = 0; i < meas.size(); ++i) {
    const std::int64_t t = static_cast<std::int64_t>(i) * 40000;
    const std::int64_t step = t < 200000 ? 0 : t < 400000 ? 3'000'000 : -7'000'000;
    EXPECT_EQ(*meas[i].first.t_us, kOffset + t + step) << "sample " << i;
  }
  const auto samples = h.samples();
  ASSERT_EQ(samples.size(), 13u);
  EXPECT_EQ(samples[5].clock_us, kOffset + 200000 + 3'000'000);
  EXPECT_EQ(samples[12].clock_us, kOffset + 480000 - 7'000'000);
  EXPECT_EQ(s.applied_after_validity, 0u);
}

// ---------------------------------------------------------------------------------------------
// Commands

TEST(PlantAppCommands, BadCommandsAreRejectedWithTheirReasonWhileThePlantKeepsSampling) {
  json j = BaseJson();
  j["duration_s"] = 0.6;
  Harness h(ParsePlantAppConfig(j));
  h.Start();
  const std::int64_t t0 = h.FirstStamp();
  const std::string ok = Cmd(1, t0 + 100000, 1.0, 100000);
  const std::vector<std::pair<std::string, std::string>> bad = {
      {"not json at all", "malformed_json"},
      {R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[NaN],"valid_us":1000})",
       "malformed_json"},
      {R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1e999],"valid_us":1000})",
       "non_finite"},
      {R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.0,2.0],"valid_us":1000})",
       "wrong_size"},
      {R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[],"valid_us":1000})",
       "wrong_size"},
      {R"({"v":2,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.0],"valid_us":1000})",
       "wrong_version"},
      {R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.0]})", "missing_field"},
      {R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.0],"valid_us":0})",
       "out_of_range"},
      {R"({"v":1,"seq":"1","in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.0],"valid_us":10})",
       "wrong_type"},
      {R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.0],"valid_us":10,"z":1})",
       "unknown_field"},
      {"[1,2]", "not_object"},
      {std::string(5000, ' ') + ok, "too_large"},
  };
  for (const auto& [payload, reason] : bad) h.transport.Inject(kCmdTopic, payload);
  h.transport.Inject(kCmdTopic, ok, /*retained=*/true);
  h.transport.Inject("aemc/v1/plant/other/cmd", ok);
  h.transport.Inject("aemc/v1/plant/cil1/bogus", ok);
  const Summary s = h.Join();

  std::map<std::string, std::uint64_t> expected;
  for (const auto& [payload, reason] : bad) ++expected[reason];
  expected["retained"] = 1;
  expected["wrong_topic"] = 2;
  for (const auto& [reason, n] : expected) {
    EXPECT_EQ(s.commands.rejected.at(reason), n) << reason;
  }
  EXPECT_EQ(s.commands.rejected_total, bad.size() + 3);
  EXPECT_EQ(s.commands.received, bad.size() + 3);
  EXPECT_EQ(s.commands.decoded, 0u);
  EXPECT_EQ(s.commands.accepted, 0u);
  EXPECT_EQ(s.downlink.submitted, 0u);
  // The plant kept sampling on its schedule: 0..600 ms, no gap, no echo.
  const auto meas = Measurements(h.transport);
  ASSERT_EQ(meas.size(), 16u);
  for (std::size_t i = 0; i < meas.size(); ++i) {
    EXPECT_EQ(meas[i].first.seq, i + 1);
    EXPECT_EQ(*meas[i].first.t_us, t0 + static_cast<std::int64_t>(i) * 40000);
    EXPECT_FALSE(meas[i].first.applied.has_value());
  }
  EXPECT_EQ(s.fallback.count, 0u);
  EXPECT_TRUE(s.fallback.at_end);
  const json js = s.ToJson();
  EXPECT_EQ(js["commands"]["rejected"]["wrong_size"], 2);
}

TEST(PlantAppCommands, AppliedAtApplyTimeEchoedThenStaleExpiredAndFallback) {
  json j = BaseJson();
  j["duration_s"] = 1.0;
  const std::string trace = TempPath("apply.csv");
  RunOptions opt;
  opt.trace_csv = trace;
  Harness h(ParsePlantAppConfig(j), opt);
  h.Start();
  const std::int64_t t0 = h.FirstStamp();
  const std::int64_t apply = t0 + 300000, valid = 300000;
  h.transport.Inject(kCmdTopic, Cmd(1, apply, 5.0, valid));
  // Once it is in force: the same seq again (stale) and a newer one already past its validity.
  ASSERT_TRUE(h.transport.WaitUntil(
      [](const std::vector<Published>& v) {
        for (const Published& p : v) {
          if (p.message.topic != kMeasTopic) continue;
          auto m = proto::decode_meas(p.message.payload, proto::Limits{});
          if (m.ok() && m.value().applied) return true;
        }
        return false;
      },
      milliseconds(3000)));
  h.transport.Inject(kCmdTopic, Cmd(1, apply, 7.0, valid));
  h.transport.Inject(kCmdTopic, Cmd(2, t0 + 1000, 9.0, 1000));
  const Summary s = h.Join();

  const auto meas = Measurements(h.transport);
  ASSERT_EQ(meas.size(), 26u);
  int before = 0, during = 0, after = 0;
  for (const auto& [m, at] : meas) {
    const std::int64_t t = *m.t_us;
    if (t < apply) {
      EXPECT_FALSE(m.applied.has_value()) << t;
      ++before;
    } else if (t < apply + valid) {
      ASSERT_TRUE(m.applied.has_value()) << t;
      EXPECT_EQ(m.applied->seq, 1u);
      EXPECT_EQ(m.applied->t_us, apply) << "took effect exactly at apply_at_us";
      ++during;
    } else {
      EXPECT_FALSE(m.applied.has_value()) << "fallback: no command in force at " << t;
      ++after;
    }
  }
  // Samples every 40 ms from 0 to 1000 ms (the end time is included).
  EXPECT_EQ(before, 8);  // 0..280 ms
  EXPECT_EQ(during, 7);  // 320..560 ms
  EXPECT_EQ(after, 11);  // 600..1000 ms
  EXPECT_EQ(s.commands.accepted, 1u);
  EXPECT_EQ(s.commands.stale, 1u);
  EXPECT_EQ(s.commands.expired, 1u);
  EXPECT_EQ(s.commands.took_effect, 1u);
  EXPECT_EQ(s.commands.late_applied, 0u);
  EXPECT_EQ(s.fallback.count, 1u);
  EXPECT_NEAR(s.fallback.total_s, 0.4, 1e-9);    // 600 ms .. 1000 ms
  EXPECT_NEAR(s.fallback.waiting_s, 0.3, 1e-9);  // before the first command
  EXPECT_TRUE(s.fallback.at_end);
  EXPECT_EQ(s.applied_after_validity, 0u);

  // The trace: u = 5 exactly while the command is in force, the safe 0 before and after.
  const auto rows = ReadCsv(trace);
  ASSERT_EQ(rows.size(), 27u);
  EXPECT_EQ(rows[0][0], "t_us");
  EXPECT_EQ(rows[0][6], "u");
  for (std::size_t i = 1; i < rows.size(); ++i) {
    const std::int64_t clock = std::stoll(rows[i][1]);
    const double u = std::stod(rows[i][6]);
    EXPECT_EQ(u, clock >= apply && clock < apply + valid ? 5.0 : 0.0) << clock;
    EXPECT_EQ(rows[i][9], clock >= apply && clock < apply + valid ? "0" : "1");
  }
  const auto down = ReadCsv(trace + ".downlink.csv");
  EXPECT_EQ(down.size(), 4u);  // header + three commands through the downlink
  for (const char* suffix : {"", ".uplink.csv", ".downlink.csv", ".publish.csv"}) {
    std::remove((trace + suffix).c_str());
  }
}

// One command, apply + 200 ms, u = 1, horizon {2, 3} 80 ms apart, valid 400 ms, safe -1,
// under the plant config's end-of-horizon rule (none: the default); `after` gives the value
// from the horizon's end (3 * 80 ms = 240 ms) until the expiry, by time since apply_at.
void ExpectHorizonThenSafe(const json& rule, const std::function<double(std::int64_t)>& after) {
  json j = BaseJson();
  j["duration_s"] = 0.8;
  j["command_buffer"]["safe_u"] = json::array({-1.0});
  j["command_buffer"].update(rule);
  Harness h(ParsePlantAppConfig(j));
  h.Start();
  const std::int64_t t0 = h.FirstStamp();
  const std::int64_t apply = t0 + 200000;
  h.transport.Inject(kCmdTopic, Cmd(1, apply, 1.0, 400000, proto::Horizon{80000, {{2.0}, {3.0}}}));
  const Summary s = h.Join();
  int checked = 0;
  for (const SampleRecord& r : h.samples()) {
    const std::int64_t dt = r.clock_us - apply;
    const double expected = dt < 0        ? -1.0
                            : dt < 80000  ? 1.0
                            : dt < 160000 ? 2.0
                            : dt < 240000 ? 3.0
                            : dt < 400000 ? after(dt)
                                          : -1.0;
    EXPECT_EQ(r.u, expected) << "at " << dt << " us after apply_at, rule " << rule.dump();
    EXPECT_EQ(r.has_applied, dt >= 0 && dt < 400000);  // the rule is not a fallback
    ++checked;
  }
  EXPECT_EQ(checked, 21);
  EXPECT_EQ(s.commands.horizon_steps_used, 2u);
  EXPECT_EQ(s.fallback.count, 1u);
  EXPECT_EQ(s.applied_after_validity, 0u);
}

TEST(PlantAppCommands, HorizonEntriesTakeOverThenTheSafeCommand) {
  // The default rule, a 200 ms ramp (docs/protocol.md "After the horizon"): step m applies
  // 3 + (-1 - 3) * min(1, m 80 / 200), the buffer's formula: 1.4 on [240, 320) ms, -0.2 on
  // [320, 400) ms; the safe command from step 3 (400 ms) coincides with the expiry.
  auto ramp = [](double m) { return 3.0 + (-1.0 - 3.0) * (m * 80000.0 / 200000.0); };
  ExpectHorizonThenSafe(json::object(),
                        [&](std::int64_t dt) { return dt < 320000 ? ramp(1) : ramp(2); });
  // The configured rule reaches the buffer: hold keeps the last entry 3 until the expiry.
  ExpectHorizonThenSafe({{"end_of_horizon", "hold"}}, [](std::int64_t) { return 3.0; });
}

TEST(PlantAppCommands, DownlinkDelayActsBeforeTheBuffer) {
  json j = BaseJson();
  j["duration_s"] = 0.8;
  j["downlink"]["delay_s"] = 0.2;
  Harness h(ParsePlantAppConfig(j));
  h.Start();
  h.FirstStamp();
  const auto sent = Clock::now();
  h.transport.Inject(kCmdTopic, Cmd(1, 0, 2.0, 1000000));  // apply on arrival
  const Summary s = h.Join();
  std::optional<proto::Applied> echo;
  for (const auto& [m, at] : Measurements(h.transport)) {
    if (m.applied) echo = m.applied;
  }
  ASSERT_TRUE(echo.has_value());
  const double received_ms = std::chrono::duration<double, std::milli>(sent - s.start).count();
  const double applied_ms = static_cast<double>(echo->t_us - kOffset) * 1e-3;
  EXPECT_NEAR(applied_ms - received_ms, 200.0, 5.0) << "applied at arrival + downlink delay";
  EXPECT_EQ(s.downlink.submitted, 1u);
  EXPECT_EQ(s.downlink.delivered, 1u);
}

// ---------------------------------------------------------------------------------------------
// Uplink impairments, transport failures, status

TEST(PlantAppUplink, LossAndDuplicationHappenBeforePublishingAndAreTraced) {
  {
    json j = BaseJson();
    j["uplink"]["loss"] = {{"kind", "bernoulli"}, {"p", 1.0}};
    const std::string trace = TempPath("loss.csv");
    RunOptions opt;
    opt.trace_csv = trace;
    Harness h(ParsePlantAppConfig(j), opt);
    h.Start();
    const Summary s = h.Join();
    EXPECT_EQ(s.samples, 13u);
    EXPECT_EQ(s.published, 0u);
    EXPECT_TRUE(Measurements(h.transport).empty());
    EXPECT_EQ(s.uplink.dropped.at("loss_bernoulli"), 13u);
    EXPECT_EQ(s.uplink.dropped_total, 13u);
    const auto up = ReadCsv(trace + ".uplink.csv");
    ASSERT_EQ(up.size(), 14u);
    for (std::size_t i = 1; i < up.size(); ++i) {
      EXPECT_EQ(up[i][0], std::to_string(i)) << "packet id = measurement seq";
      EXPECT_EQ(up[i][2], "1");
      EXPECT_EQ(up[i][3], "loss_bernoulli");
    }
    for (const char* suffix : {"", ".uplink.csv", ".downlink.csv", ".publish.csv"}) {
      std::remove((trace + suffix).c_str());
    }
  }
  {
    json j = BaseJson();
    j["uplink"]["duplicate_probability"] = 1.0;
    j["uplink"]["delay_s"] = 0.1;
    Harness h(ParsePlantAppConfig(j));
    h.Start();
    const Summary s = h.Join();
    // Samples at 0..480 ms, deliveries 100 ms later: those of 0..400 ms came due.
    EXPECT_EQ(s.samples, 13u);
    EXPECT_EQ(s.published, 22u);
    EXPECT_EQ(s.published_duplicates, 11u);
    EXPECT_EQ(s.uplink.pending_at_end, 4u);
    const auto meas = Measurements(h.transport);
    ASSERT_EQ(meas.size(), 22u);
    EXPECT_EQ(meas[0].first, meas[1].first) << "the copy is the same measurement";
  }
}

// Two sensors (10 Hz position from 0, 50 Hz velocity from 7 ms, noise-free, no jitter) over
// 0.45 s: position at 0..400 ms (5), velocity at 7, 27, ..., 447 ms (23), each published with
// its ch and read from the true state; the velocity sensor's own uplink loses everything.
TEST(PlantAppSensors, EachSensorSamplesAtItsRateReadsItsRowAndUsesItsOwnUplink) {
  json j = BaseJson();
  j["duration_s"] = 0.45;
  j["sensors"] = json::array({{{"c", {1.0, 0.0, 0.0}}, {"rate_hz", 10.0}},
                              {{"c", {0.0, 1.0, 0.0}}, {"rate_hz", 50.0}, {"phase_us", 7000}}});
  for (const bool lossy : {false, true}) {
    if (lossy) j["sensors"][1]["uplink"] = {{"loss", {{"kind", "bernoulli"}, {"p", 1.0}}}};
    Harness h(ParsePlantAppConfig(j));
    h.Start();
    const Summary s = h.Join();
    ASSERT_EQ(s.channels.size(), 2u);
    EXPECT_EQ(s.samples, 28u);
    EXPECT_EQ(s.channels[0].samples, 5u);
    EXPECT_EQ(s.channels[1].samples, 23u);
    EXPECT_EQ(s.channels[0].published, 5u);
    EXPECT_EQ(s.channels[1].published, lossy ? 0u : 23u);
    EXPECT_EQ(s.channels[1].uplink.dropped_total, lossy ? 23u : 0u);
    EXPECT_EQ(s.channels[0].uplink.dropped_total, 0u);
    EXPECT_EQ(s.uplink.dropped_total, lossy ? 23u : 0u);
    EXPECT_EQ(s.published, s.channels[0].published + s.channels[1].published);
    EXPECT_EQ(s.uplink.submitted, 28u);
    std::array<std::size_t, 2> on_wire{0, 0};
    std::int64_t prev = -1;
    for (const auto& [m, at] : Measurements(h.transport)) {
      ASSERT_LT(m.ch, 2u);
      ++on_wire[m.ch];
      const std::int64_t t = m.t_us.value_or(0) - kOffset;
      EXPECT_EQ(t % (m.ch == 0 ? 100'000 : 20'000), m.ch == 0 ? 0 : 7'000) << t;
      EXPECT_GT(t, prev) << "stamp order across the channels";
      prev = t;
    }
    EXPECT_EQ(on_wire[0], s.channels[0].published);
    EXPECT_EQ(on_wire[1], s.channels[1].published);
    for (const SampleRecord& r : h.samples()) {
      EXPECT_EQ(r.y, r.ch == 0 ? r.position : r.velocity) << "ch " << r.ch << " at " << r.t_us;
    }
    const json sj = s.ToJson();
    ASSERT_TRUE(sj.contains("channels"));
    EXPECT_EQ(sj["channels"][1]["samples"], 23);
  }
  // A single-sensor plant has no per-channel block.
  Harness h(ParsePlantAppConfig(BaseJson()));
  h.Start();
  const Summary s = h.Join();
  EXPECT_TRUE(s.channels.empty());
  EXPECT_FALSE(s.ToJson().contains("channels"));
}

// A multi-row sensor (c an array of rows: position and velocity, 10 Hz, noise-free) over
// 0.25 s: 3 samples (0, 100, 200 ms), each published as one measurement whose y has both rows,
// read from the true state, with ch 0.
TEST(PlantAppSensors, MultiRowSensorPublishesOneYPerRow) {
  json j = BaseJson();
  j["duration_s"] = 0.25;
  j["sensors"] = json::array({{{"c", {{1.0, 0.0, 0.0}, {0.0, 1.0, 0.0}}}, {"rate_hz", 10.0}}});
  const PlantAppConfig c = ParsePlantAppConfig(j);
  ASSERT_EQ(c.sensors.size(), 1u);
  EXPECT_EQ(c.sensors[0].more_rows, (std::vector<std::vector<double>>{{0.0, 1.0, 0.0}}));
  Harness h(c);
  h.Start();
  const Summary s = h.Join();
  EXPECT_EQ(s.samples, 3u);
  const auto on_wire = Measurements(h.transport);
  ASSERT_EQ(on_wire.size(), 3u);
  const std::vector<SampleRecord> rec = h.samples();
  ASSERT_EQ(rec.size(), 3u);
  for (std::size_t k = 0; k < 3; ++k) {
    const proto::Meas& m = on_wire[k].first;
    EXPECT_EQ(m.ch, 0u);
    ASSERT_EQ(m.y.size(), 2u);
    EXPECT_EQ(m.y[0], rec[k].position) << k;
    EXPECT_EQ(m.y[1], rec[k].velocity) << k;
  }
  ExpectParseErrors(
      [] { return BaseJson(); },
      {{[](json& b) {
          b["sensors"] = json::array({{{"c", {{1.0, 0.0, 0.0}, {0.0, 1.0}}}, {"rate_hz", 10.0}}});
        },
        "sensors[0].c: row 1 must be 3 finite numbers"}});
}

// config/plant-2axis.json: the "matrices" kind with aemc-sim's plant of config/sim-2axis.json
// (the same reader and model, plant/linear), two inputs, its sensor's row over the 4 states.
json TwoAxisJson() {
  json j = proto::ReadJsonFile(Source("config/plant-2axis.json"));
  j["duration_s"] = 0.45;
  j["broker"]["connect_wait_s"] = 0;
  return j;
}

TEST(PlantAppMatrices, TwoAxisConfigIsTheSimulatorsPlant) {
  const PlantAppConfig c = ParsePlantAppConfig(TwoAxisJson());
  EXPECT_EQ(c.kind, PlantKind::kMatrices);
  EXPECT_EQ(c.matrices.n(), 4);
  EXPECT_EQ(c.matrices.nu(), 2);
  EXPECT_EQ(c.command_buffer.nu, 2u);
  const json sim = proto::ReadJsonFile(Source("config/sim-2axis.json"));
  const plant::LinearPlantConfig want =
      plant::linear_plant_config_from_json(sim["plant"]["matrices"], "matrices");
  EXPECT_EQ(c.matrices.A, want.A);
  EXPECT_EQ(c.matrices.B, want.B);
  EXPECT_EQ(c.matrices.E, want.E);
  ASSERT_EQ(c.sensors.size(), 1u);
  EXPECT_EQ(c.sensors[0].c, (std::vector<double>{1.0, 0.0, 0.0, 0.0}));
}

TEST(PlantAppMatrices, ErrorsNameTheFieldAndTheValue) {
  const std::vector<ErrorCase> cases = {
      {[](json& j) {
         j["plant"]["matrices"]["A"][1] = {0.0, 1.0};
       },
       "plant.matrices.A: row 1 must have 4 entries"},
      {[](json& j) {
         j["plant"]["matrices"]["A"] = {{0.0, 1.0, 0.0}, {0.0, 0.0, 0.0}};
       },
       "plant.matrices.A: must be square (got 2 x 3)"},
      {[](json& j) { j["plant"]["matrices"]["B"].erase(0); },
       "plant.matrices.B: must have n = 4 rows, one per state (got 3)"},
      {[](json& j) { j["plant"].erase("matrices"); }, "plant.matrices: required"},
      {[](json& j) { j["plant"]["mass"] = json::object(); }, "plant.mass: given for"},
      {[](json& j) {
         j["sensors"][0]["c"] = {1.0, 0.0, 0.0};
       },
       "sensors[0].c: must be 4 finite numbers, one per state of the plant (got [1.0,0.0,0.0])"},
      {[](json& j) { j.erase("sensors"); }, "sensors: required for"},
      {[](json& j) {
         j["sampling"] = {{"period_us", 40000}};
       },
       "sampling: only for"},
      {[](json& j) {
         j["command_buffer"]["nu"] = 1;
         j["command_buffer"]["safe_u"] = {0.0};
       },
       "command_buffer.nu: must be 2, the plant's inputs (got 1)"},
      {[](json& j) { j["command_buffer"]["safe_u"] = {0.0}; }, "command_buffer.safe_u"},
  };
  ExpectParseErrors(TwoAxisJson, cases);
}

// A short run with no server: the sensor samples at 20 Hz and reads x[0] (no noise here), the
// plant rests at x0 = 0 under u = 0, and the summary carries the final state and the inputs.
TEST(PlantAppMatrices, RunSamplesItsSensorAndReportsTheState) {
  json j = TwoAxisJson();
  j["sensors"][0]["noise_sd"] = 0.0;
  Harness h(ParsePlantAppConfig(j));
  h.Start();
  const Summary s = h.Join();
  EXPECT_EQ(s.samples, 10u);  // t = 0, 50, ..., 450 ms
  ASSERT_EQ(s.final_state.size(), 4u);
  ASSERT_EQ(s.u_max_abs.size(), 2u);
  EXPECT_EQ(s.u_max_abs[0], 0.0);
  for (const SampleRecord& r : h.samples()) EXPECT_EQ(r.y, r.position);
  const json sj = s.ToJson();
  EXPECT_EQ(sj["plant_kind"], "matrices");
  EXPECT_EQ(sj["matrices"]["final_state"].size(), 4u);
}

// A whole run (13 samples) without a broker, `offline_buffer` measurements kept.
Summary RunNeverConnected(std::size_t offline_buffer) {
  json j = BaseJson();
  j["broker"]["offline_buffer"] = offline_buffer;
  Harness h(ParsePlantAppConfig(j));
  h.transport.set_connect_on_start(false);
  h.Start();
  return h.Join();
}

TEST(PlantAppTransport, NotConnectedDropsAreCountedAndThePlantRuns) {
  const Summary s = RunNeverConnected(0);  // nothing kept
  EXPECT_EQ(s.samples, 13u);
  EXPECT_EQ(s.published, 0u);
  EXPECT_EQ(s.uplink.dropped.at("not_connected"), 13u);
  EXPECT_EQ(s.uplink.dropped_total, 13u);
  EXPECT_EQ(s.connects, 0u);
}

// 13 samples (0.5 s at 40 ms), the broker unreachable for the first ~0.2 s: the samples of the
// outage are kept and published once the connection is back (0.1 s later: no command comes),
// before any newer one, so the server gets every seq once and in stamp order.
TEST(PlantAppTransport, MeasurementsKeptWhileDisconnectedGoOutInStampOrderOnReconnect) {
  json j = BaseJson();
  j["broker"]["offline_flush_wait_s"] = 0.1;  // no server here to send a command
  Harness h(ParsePlantAppConfig(j));
  h.transport.set_connect_on_start(false);
  h.Start();
  std::this_thread::sleep_for(milliseconds(200));
  h.transport.SetConnected(true);
  const Summary s = h.Join();
  EXPECT_EQ(s.samples, 13u);
  EXPECT_EQ(s.published, 13u);
  EXPECT_EQ(s.uplink.dropped_total, 0u);
  EXPECT_GE(s.uplink.offline_buffered, 3u);
  EXPECT_EQ(s.uplink.offline_sent, s.uplink.offline_buffered);
  EXPECT_EQ(s.uplink.offline_at_end, 0u);
  const auto m = Measurements(h.transport);
  ASSERT_EQ(m.size(), 13u);
  for (std::size_t i = 0; i < m.size(); ++i) {
    EXPECT_EQ(m[i].first.seq, i + 1) << "published out of order";
    if (i > 0) {
      EXPECT_GT(m[i].first.t_us.value_or(0), m[i - 1].first.t_us.value_or(0));
    }
  }
}

// Never connected, 4 kept: the 9 oldest are dropped as not_connected, the 4 newest are still
// kept when the run ends.
TEST(PlantAppTransport, TheOfflineBufferIsBoundedAndDropsTheOldest) {
  const Summary s = RunNeverConnected(4);
  EXPECT_EQ(s.samples, 13u);
  EXPECT_EQ(s.published, 0u);
  EXPECT_EQ(s.uplink.offline_buffered, 13u);
  EXPECT_EQ(s.uplink.dropped.at("not_connected"), 9u);
  EXPECT_EQ(s.uplink.offline_at_end, 4u);
}

TEST(PlantAppTransport, OnlineStatusSubscriptionsAndOfflineOnStop) {
  json j = BaseJson();
  j["duration_s"] = 0;  // until stopped
  Harness h(ParsePlantAppConfig(j));
  h.Start();
  h.FirstStamp();
  std::this_thread::sleep_for(milliseconds(100));
  h.Stop();
  const Summary s = h.Join();
  EXPECT_EQ(s.stopped_by, "stop");
  EXPECT_GT(s.samples, 2u);
  EXPECT_EQ(s.connects, 1u);
  const auto subs = h.transport.Subscriptions();
  EXPECT_NE(std::find(subs.begin(), subs.end(), std::make_pair(std::string(kCmdTopic), 0)),
            subs.end());
  EXPECT_NE(std::find(subs.begin(), subs.end(), std::make_pair(std::string(kTargetTopic), 1)),
            subs.end());
  ASSERT_TRUE(h.transport.online().has_value());
  EXPECT_EQ(h.transport.online()->topic, kStatusTopic);
  EXPECT_TRUE(h.transport.online()->retained);
  EXPECT_EQ(proto::decode_status(h.transport.online()->payload).value().state,
            proto::Status::State::kOnline);
  ASSERT_TRUE(h.transport.stopped());
  ASSERT_TRUE(h.transport.final_message().has_value());
  EXPECT_EQ(h.transport.final_message()->topic, kStatusTopic);
  EXPECT_TRUE(h.transport.final_message()->retained);
  EXPECT_EQ(proto::decode_status(h.transport.final_message()->payload).value().state,
            proto::Status::State::kOffline);
  const auto all = h.transport.Messages();
  EXPECT_EQ(all.back().message.topic, kStatusTopic) << "offline is the last message";
}

// ---------------------------------------------------------------------------------------------
// Target and tracking error

TEST(PlantAppTarget, TrackingErrorIsTakenAgainstTheTargetAfterSettling) {
  json j = BaseJson();
  j["duration_s"] = 0.8;
  j["metrics"]["settle_after_s"] = 0.2;
  Harness h(ParsePlantAppConfig(j));
  h.Start();
  h.FirstStamp();
  proto::Target t;
  t.r = 0.5;
  h.transport.Inject(kTargetTopic, proto::encode(t), /*retained=*/true);
  h.transport.Inject(kTargetTopic, "{\"v\":1}");  // no r: rejected
  const Summary s = h.Join();
  EXPECT_EQ(s.targets.received, 2u);
  EXPECT_EQ(s.targets.rejected, 1u);
  EXPECT_EQ(s.targets.changes, 1u);
  ASSERT_TRUE(s.tracking.has_target);
  EXPECT_EQ(s.tracking.target, 0.5);
  // Recompute from the true positions of the samples in the window.
  double sum2 = 0, mx = 0;
  std::uint64_t n = 0;
  const std::int64_t from =
      static_cast<std::int64_t>(std::llround(s.tracking.last_change_s * 1e6)) + 200000;
  for (const SampleRecord& r : h.samples()) {
    if (r.t_us < from) continue;
    const double e = r.position - 0.5;
    sum2 += e * e;
    mx = std::max(mx, std::abs(e));
    ++n;
  }
  ASSERT_GT(n, 5u);
  EXPECT_EQ(s.tracking.samples, n);
  EXPECT_NEAR(s.tracking.rms, std::sqrt(sum2 / static_cast<double>(n)), 1e-12);
  EXPECT_NEAR(s.tracking.max, mx, 1e-12);
  EXPECT_NEAR(s.tracking.rms, 0.5, 0.01) << "the plant stays near 0 without commands";
  const json js = s.ToJson();
  for (const char* key : {"samples", "published", "uplink", "downlink", "commands", "fallback",
                          "applied_after_validity", "pacing", "tracking", "T_i", "targets"}) {
    EXPECT_TRUE(js.contains(key)) << key;
  }
}

// ---------------------------------------------------------------------------------------------
// The rotary plant: encoder events with the raw 16-bit counter

TEST(PlantAppRotary, EncoderEventsCarryTheRawCounterAndFollowTheClock) {
  json j = proto::ReadJsonFile(Source("config/plant-rotary.json"));
  j["duration_s"] = 0.6;
  j["broker"]["connect_wait_s"] = 0;
  j["logging"]["counters_period_s"] = 0;
  Harness h(ParsePlantAppConfig(j));
  h.Start();
  h.transport.WaitUntil([](const std::vector<Published>& v) { return v.size() >= 2; },
                        milliseconds(3000));
  h.transport.Inject("aemc/v1/plant/rotary1/cmd", Cmd(1, 0, 0.5, 2000000));
  const Summary s = h.Join();
  const auto meas = Measurements(h.transport, "aemc/v1/plant/rotary1/meas");
  const auto recs = h.samples();
  ASSERT_EQ(meas.size(), recs.size());
  ASSERT_GT(meas.size(), 140u);
  std::vector<double> dev_ms;
  int edges = 0;
  for (std::size_t i = 0; i < meas.size(); ++i) {
    const proto::Meas& m = meas[i].first;
    EXPECT_FALSE(m.t_us.has_value());
    ASSERT_TRUE(m.ticks.has_value());
    // Raw counter = floor(t / 100 us) mod 2^16 at the event.
    EXPECT_EQ(*m.ticks, static_cast<std::uint32_t>((recs[i].t_us / 100) % 65536));
    const double steps = m.y[0] / 0.0524;
    EXPECT_NEAR(steps, std::round(steps), 1e-9) << "y is a whole number of encoder steps";
    if (i > 0 && m.y[0] != meas[i - 1].first.y[0]) ++edges;
    dev_ms.push_back(std::chrono::duration<double, std::milli>(
                         meas[i].second - (s.start + std::chrono::microseconds(recs[i].t_us)))
                         .count());
  }
  // 0.5 N m on 0.01 kg m^2 from about t = 0: theta = 25 t^2, about 9 rad = 172 steps by 0.6 s
  // (fewer by the time to the command); standstill before it gives timeout events.
  EXPECT_GE(edges, 140);
  EXPECT_LE(edges, 173);
  // Edges come ever closer (about 2 ms apart at the end), so a stall delays many of them: the
  // tail is checked at the 90th percentile here; the median shows the edge prediction works.
  ExpectOnSchedule(dev_ms, 0.9);
  EXPECT_EQ(s.commands.accepted, 1u);
  EXPECT_EQ(s.applied_after_validity, 0u);
}

}  // namespace
}  // namespace aemc::plant_app
