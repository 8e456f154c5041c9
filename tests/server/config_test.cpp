// Server configuration: the example files parse, defaults are as documented, and every error
// names its JSON path and the offending value (the metrics listen address and the cluster
// section too).
#include "aemc/server/config.h"

#include <gtest/gtest.h>

#include <fstream>
#include <string>
#include <utility>

#include "aemc/plant/json_config.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/controller_config.h"
#include "aemc/server/cli.h"
#include "server_test_util.h"

namespace aemc::server {
namespace {

using nlohmann::json;
using testing::ConfigJson;

using testing::ErrorOf;

TEST(ServerConfig, ExampleFilesParse) {
  const ServerConfig c = LoadServerConfig(AEMC_SOURCE_DIR "/config/server.json");
  ASSERT_EQ(c.plants.size(), 1u);
  EXPECT_EQ(c.plants[0].id, "cil1");
  EXPECT_DOUBLE_EQ(c.plants[0].controller.model.A(1, 2), 1.0 / 50.0);  // Table II: m = 50 kg
  EXPECT_EQ(c.plants[0].execution.mode, ExecutionConfig::Mode::kPeriodic);
  EXPECT_DOUBLE_EQ(c.plants[0].execution.period_s, 0.04);  // Table II: T_con = 40 ms
  const ServerConfig r = LoadServerConfig(AEMC_SOURCE_DIR "/config/server-rotary.json");
  EXPECT_EQ(r.plants[0].timing.mode, TimingConfig::Mode::kCounter);
  EXPECT_EQ(r.plants[0].timing.counter_bits, 16);  // Table I: 16-bit timer, 0.1 ms
  EXPECT_DOUBLE_EQ(r.plants[0].timing.tick_s, 1e-4);
}

// The rule does not travel on the wire (docs/protocol.md, "After the horizon"), so the shipped
// plant and server configs must agree on the plant's buffer: the safe command and the
// end-of-horizon rule, as each side parses them (defaults included).
TEST(ServerConfig, ShippedPlantAndServerConfigsAgreeOnTheBuffer) {
  const std::pair<const char*, const char*> pairs[] = {{"server.json", "plant-cil.json"},
                                                       {"server-rotary.json", "plant-rotary.json"}};
  for (const auto& [server_file, plant_file] : pairs) {
    const std::string dir = AEMC_SOURCE_DIR "/config/";
    const ServerConfig srv = LoadServerConfig(dir + server_file);
    const plant::CommandBufferConfig buf = plant::command_buffer_config_from_json(
        proto::ReadJsonFile(dir + plant_file).at("command_buffer"));
    const control::ControllerConfig& c = srv.plants[0].controller;
    ASSERT_EQ(buf.safe_u.size(), 1u) << plant_file;
    EXPECT_EQ(c.safe_command(0), buf.safe_u[0]) << server_file;
    const char* names[] = {"hold", "ramp", "safe"};  // control::EndOfHorizon in order
    EXPECT_STREQ(names[static_cast<int>(c.end_of_horizon)], plant::to_string(buf.end_of_horizon))
        << server_file;
    EXPECT_EQ(c.end_ramp_us, buf.ramp_us) << server_file;
  }
}

// The loss-aware gain settings: a gap minimum below T_c is refused naming the field and both
// values; out of range, the field and the value.
TEST(ServerConfig, LossAwareGainSettingsAreChecked) {
  json j = ConfigJson();
  j["plants"][0]["controller"]["eso"]["gain_interval_max_s"] = 0.04;
  j["plants"][0]["controller"]["eso"]["gain_gap_min_s"] = 0.1;
  EXPECT_EQ(ErrorOf(j), "(accepted)");
  j["plants"][0]["controller"]["eso"]["gain_gap_min_s"] = 0.02;
  EXPECT_NE(ErrorOf(j).find("eso.gain_gap_min_s = 0.02: must be 0 or >= "
                            "eso.gain_interval_max_s = 0.04"),
            std::string::npos)
      << ErrorOf(j);
  j["plants"][0]["controller"]["eso"]["gain_gap_min_s"] = -1;
  EXPECT_NE(ErrorOf(j).find("plants[0].controller.eso.gain_gap_min_s: must be in [0, 3600] "
                            "(got -1)"),
            std::string::npos)
      << ErrorOf(j);
}

// Issue 10 item 4: the design certificate refuses a controller whose frozen-interval closed
// loop is unstable somewhere in [min_interval_s, max_interval_s], naming the field, the
// interval and the radius; allow_uncertified runs it with a warning. The paper's Euler rotary
// design (config/rotary-paper-euler.json) is the bad one; its loop goes unstable near 28 ms.
TEST(ServerConfig, DesignCertificateRefusesAnUnstableDesign) {
  const ServerConfig ok = LoadServerConfig(AEMC_SOURCE_DIR "/config/server-rotary.json");
  EXPECT_FALSE(ok.plants[0].allow_uncertified);
  EXPECT_TRUE(ok.plants[0].uncertified_warning.empty());
  json j = ConfigJson();
  j["plants"][0]["controller"] = json::parse(R"({
    "model": {"kind": "rotary", "inertia_kg_m2": 0.01},
    "eso": {"kind": "dynamic", "discretization": "euler", "mapping": "euler", "gamma_max": 1.0,
            "eigenvalues_rad_s": [-25.0, -25.0, -25.0, -25.0]},
    "control": {"discretization": "euler", "mapping": "euler", "gamma_max": 1.0,
                "eigenvalues_rad_s": [-8.0, -8.0], "u_min": [-0.5], "u_max": [0.5]},
    "interval": {"min_interval_s": 1e-4, "max_interval_s": 1.0}
  })");
  const std::string err = ErrorOf(j);
  EXPECT_NE(err.find("plants[0].controller: closed loop unstable at T = 0.03162 s (spectral "
                     "radius 1.3"),
            std::string::npos)
      << err;
  EXPECT_NE(err.find("or set allow_uncertified"), std::string::npos) << err;
  // The same design inside its stable range passes.
  j["plants"][0]["controller"]["interval"]["max_interval_s"] = 0.02;
  EXPECT_EQ(ErrorOf(j), "(accepted)");
  j["plants"][0]["controller"]["interval"]["max_interval_s"] = 1.0;
  j["plants"][0]["allow_uncertified"] = true;
  const ServerConfig c = ParseServerConfig(j);
  EXPECT_TRUE(c.plants[0].allow_uncertified);
  EXPECT_NE(c.plants[0].uncertified_warning.find("plants[0].controller: closed loop unstable"),
            std::string::npos)
      << c.plants[0].uncertified_warning;
  j["plants"][0]["allow_uncertified"] = "yes";
  EXPECT_NE(ErrorOf(j).find("plants[0].allow_uncertified: must be true or false"),
            std::string::npos);
}

TEST(ServerConfig, Defaults) {
  json j = ConfigJson();
  j.erase("topic_prefix");
  j.erase("workers");
  j.erase("state_rate_hz");
  j.erase("counters_log_period_s");
  j["plants"][0].erase("timing");
  j["plants"][0].erase("execution");
  j["plants"][0].erase("command");
  j["plants"][0].erase("max_payload_bytes");
  const ServerConfig c = ParseServerConfig(j);
  EXPECT_FALSE(c.plants[0].allow_uncertified);
  EXPECT_EQ(c.topic_prefix, "aemc/v1");
  EXPECT_EQ(c.broker.uri, "tcp://127.0.0.1:1883");
  EXPECT_EQ(c.broker.client_id, "aemc-server-s1");
  EXPECT_EQ(c.workers, 1);
  EXPECT_DOUBLE_EQ(c.state_rate_hz, 5.0);
  EXPECT_DOUBLE_EQ(c.counters_log_period_s, 10.0);
  EXPECT_FALSE(c.watch_undeclared_plants);  // declared plants' topics only
  EXPECT_EQ(c.plants[0].timing.mode, TimingConfig::Mode::kStamp);
  EXPECT_EQ(c.plants[0].execution.mode, ExecutionConfig::Mode::kOnMeasurement);
  EXPECT_EQ(c.plants[0].command.valid_us, 1000000);
  EXPECT_EQ(c.plants[0].command.apply_margin_us, 0);
  EXPECT_EQ(c.plants[0].command.horizon_steps, 0);
  EXPECT_EQ(c.plants[0].command.stale_after_us, 400000);  // issue 10: 0.4 s
  EXPECT_EQ(c.plants[0].timing.clock_step_us, 250000);
  // The controller's model of the plant fallback: zeros unless configured.
  ASSERT_EQ(c.plants[0].controller.safe_command.size(), 1);
  EXPECT_EQ(c.plants[0].controller.safe_command(0), 0.0);
  EXPECT_EQ(c.plants[0].max_payload_bytes, 4096u);
  EXPECT_FALSE(c.broker.tls.has_value());
}

struct ErrorCase {
  const char* name;
  void (*edit)(json& j);
  const char* expected;  // substring of the message: path, problem, value
};

const ErrorCase kErrors[] = {
    {"unknown_top_level", [](json& j) { j["wrokers"] = 2; }, "wrokers: unknown field"},
    {"missing_server_id", [](json& j) { j.erase("server_id"); }, "server_id: required"},
    {"bad_server_id", [](json& j) { j["server_id"] = "a b"; },
     "server_id: must be 1 to 64 characters from [A-Za-z0-9_-] (got \"a b\")"},
    {"bad_prefix", [](json& j) { j["topic_prefix"] = "aemc/+/v1"; }, "topic_prefix:"},
    {"workers_zero", [](json& j) { j["workers"] = 0; }, "workers: must be in [1, 64] (got 0)"},
    {"watch_not_bool", [](json& j) { j["watch_undeclared_plants"] = 1; },
     "watch_undeclared_plants:"},
    {"state_rate_negative", [](json& j) { j["state_rate_hz"] = -1; },
     "state_rate_hz: must be in [0, 1000] (got -1)"},
    {"bad_uri", [](json& j) { j["broker"]["uri"] = "http://x"; }, "broker.uri: must be tcp://"},
    {"unknown_broker_field", [](json& j) { j["broker"]["port"] = 1883; },
     "broker.port: unknown field"},
    {"password_without_user", [](json& j) { j["broker"]["password_file"] = "/etc/x"; },
     "broker.password_file: needs a username"},
    {"tls_for_tcp", [](json& j) { j["broker"]["tls"] = json::object(); },
     "broker.tls: needs an ssl://"},
    {"tls_unknown",
     [](json& j) {
       j["broker"]["uri"] = "ssl://h:8883";
       j["broker"]["tls"] = {{"ca", "x"}};
     },
     "broker.tls.ca: unknown field"},
    {"reconnect_max_below_min",
     [](json& j) {
       j["broker"]["reconnect_min_s"] = 4;
       j["broker"]["reconnect_max_s"] = 2;
     },
     "broker.reconnect_max_s: must be in [4, 3600] (got 2)"},
    {"reconnect_min_zero", [](json& j) { j["broker"]["reconnect_min_s"] = 0; },
     "broker.reconnect_min_s: must be in [0.01, 3600] (got 0)"},
    {"keepalive_float", [](json& j) { j["broker"]["keepalive_s"] = 1.5; },
     "broker.keepalive_s: must be an integer (got 1.5)"},
    // The plant's broker members are not the server's (the parser is shared, mqtt/broker_config.h).
    {"plant_only_broker_field", [](json& j) { j["broker"]["connect_timeout_s"] = 5; },
     "broker.connect_timeout_s: unknown field"},
    {"plant_only_offline_buffer", [](json& j) { j["broker"]["offline_buffer"] = 8; },
     "broker.offline_buffer: unknown field"},
    {"no_plants", [](json& j) { j["plants"] = json::array(); },
     "plants: must be a non-empty array"},
    {"plant_without_id", [](json& j) { j["plants"][0].erase("id"); }, "plants[0].id: required"},
    {"duplicate_ids", [](json& j) { j["plants"].push_back(j["plants"][0]); },
     "plants[1].id: duplicate plant id \"p1\""},
    {"bad_plant_id", [](json& j) { j["plants"][0]["id"] = "p/1"; },
     "plants[0].id: must be 1 to 64 characters"},
    {"unknown_plant_field", [](json& j) { j["plants"][0]["colour"] = "red"; },
     "plants[0].colour: unknown field"},
    {"missing_controller", [](json& j) { j["plants"][0].erase("controller"); },
     "plants[0].controller: required"},
    {"bad_eigenvalues",
     [](json& j) { j["plants"][0]["controller"]["eso"]["eigenvalues_rad_s"] = json::array(); },
     "plants[0].controller.eso.eigenvalues_rad_s"},
    {"bad_mass", [](json& j) { j["plants"][0]["controller"]["model"]["mass_kg"] = -5; },
     "plants[0].controller.model.mass_kg: must be in (0, 1e+09] (got -5)"},
    {"timing_mode", [](json& j) { j["plants"][0]["timing"]["mode"] = "tick"; },
     "plants[0].timing.mode: must be one of \"stamp\", \"counter\" (got \"tick\")"},
    {"counter_bits",
     [](json& j) {
       j["plants"][0]["timing"] = {{"mode", "counter"}, {"counter_bits", 40}};
     },
     "plants[0].timing.counter_bits: must be in [1, 32] (got 40)"},
    {"tick_s_in_stamp_mode", [](json& j) { j["plants"][0]["timing"]["tick_s"] = 1e-4; },
     "plants[0].timing.tick_s: only used with \"mode\": \"counter\""},
    {"clock_step_negative", [](json& j) { j["plants"][0]["timing"]["clock_step_us"] = -1; },
     "plants[0].timing.clock_step_us: must be in [0, 3600000000] (got -1)"},
    {"clock_step_in_counter_mode",
     [](json& j) {
       j["plants"][0]["timing"] = {{"mode", "counter"}, {"clock_step_us", 250000}};
     },
     "plants[0].timing.clock_step_us: only used with \"mode\": \"stamp\""},
    {"clock_step_not_integer", [](json& j) { j["plants"][0]["timing"]["clock_step_us"] = "big"; },
     "plants[0].timing.clock_step_us"},
    {"stale_after_too_long",
     [](json& j) { j["plants"][0]["command"]["stale_after_us"] = 3600000001LL; },
     "plants[0].command.stale_after_us: must be in [0, 3600000000] (got 3600000001)"},
    {"execution_mode", [](json& j) { j["plants"][0]["execution"]["mode"] = "sometimes"; },
     "plants[0].execution.mode: must be one of"},
    {"periodic_without_period", [](json& j) { j["plants"][0]["execution"]["mode"] = "periodic"; },
     "plants[0].execution.period_s: required"},
    {"period_in_on_measurement", [](json& j) { j["plants"][0]["execution"]["period_s"] = 0.04; },
     "plants[0].execution.period_s: only used with"},
    {"period_zero",
     [](json& j) {
       j["plants"][0]["execution"] = {{"mode", "periodic"}, {"period_s", 0}};
     },
     "plants[0].execution.period_s: must be in (0, 10] (got 0)"},
    {"valid_us_zero", [](json& j) { j["plants"][0]["command"]["valid_us"] = 0; },
     "plants[0].command.valid_us: must be in [1, 3600000000] (got 0)"},
    {"margin_negative", [](json& j) { j["plants"][0]["command"]["apply_margin_us"] = -1; },
     "plants[0].command.apply_margin_us: must be in [0, 60000000] (got -1)"},
    // The controller plans at most control::kMaxHorizon = 32 steps.
    {"horizon_too_long", [](json& j) { j["plants"][0]["command"]["horizon_steps"] = 33; },
     "plants[0].command.horizon_steps: must be in [0, 32] (got 33)"},
    {"safe_u_wrong_size", [](json& j) { j["plants"][0]["command"]["safe_u"] = {1.0, 2.0}; },
     "plants[0].command.safe_u: must be an array of 1 finite numbers (got [1.0,2.0])"},
    {"safe_u_not_a_number", [](json& j) { j["plants"][0]["command"]["safe_u"] = {"x"}; },
     "plants[0].command.safe_u: must be an array of 1 finite numbers (got [\"x\"])"},
    {"safe_u_not_an_array", [](json& j) { j["plants"][0]["command"]["safe_u"] = 0.0; },
     "plants[0].command.safe_u: must be an array"},
    {"end_of_horizon_unknown",
     [](json& j) { j["plants"][0]["command"]["end_of_horizon"] = "stop"; },
     "plants[0].command.end_of_horizon: must be one of \"hold\", \"ramp\", \"safe\" (got "
     "\"stop\")"},
    {"end_of_horizon_not_a_string",
     [](json& j) { j["plants"][0]["command"]["end_of_horizon"] = 1; },
     "plants[0].command.end_of_horizon: must be a string (got 1)"},
    {"ramp_negative", [](json& j) { j["plants"][0]["command"]["ramp_us"] = -1; },
     "plants[0].command.ramp_us: must be in [0, 3600000000] (got -1)"},
    // JSON has no NaN: a fractional time is what a bad number looks like here.
    {"ramp_fractional", [](json& j) { j["plants"][0]["command"]["ramp_us"] = 0.5; },
     "plants[0].command.ramp_us: must be an integer (got 0.5)"},
    {"payload_limit", [](json& j) { j["plants"][0]["max_payload_bytes"] = 10; },
     "plants[0].max_payload_bytes: must be in [64, 1048576] (got 10)"},
    {"two_inputs",
     [](json& j) {
       j["plants"][0]["controller"]["model"] = {{"kind", "matrices"},
                                                {"nc", 2},
                                                {"A", {{0, 1, 0}, {0, 0, 1}, {0, 0, 0}}},
                                                {"B", {{0, 0}, {1, 1}, {0, 0}}},
                                                {"C", {{1, 0, 0}}}};
     },
     "plants[0].controller"},
};

// Two sensors: position (channel 0) and velocity (channel 1), with the fused design's
// eigenvalues (docs/config.md, "Sensor channels").
void TwoSensors(json& j) {
  j["plants"][0]["controller"]["eso"]["eigenvalues_rad_s"] = {-6.0, -6.0, -0.3};
  j["plants"][0]["sensors"] = {{{"c", {1.0, 0.0, 0.0}}, {"rate_hz", 5.0}, {"noise", 0.5}},
                               {{"c", {0.0, 1.0, 0.0}}, {"rate_hz", 50.0}, {"noise", 0.05}}};
}

const ErrorCase kSensorErrors[] = {
    {"sensor_rate_negative",
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"][1]["rate_hz"] = -5;
     },
     "plants[0].sensors[1].rate_hz: must be in (0, 1e+06] (got -5)"},
    {"sensor_noise_missing",
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"][0].erase("noise");
     },
     "plants[0].sensors[0].noise: required"},
    {"sensor_row_size",
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"][1]["c"] = {0.0, 1.0};
     },
     "plants[0].sensors[1].c: must be one row of C (3 finite numbers"},
    {"multi_row_sensor_row_size",  // a two-row sensor with a short second row
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"][1]["c"] = {{0.0, 1.0, 0.0}, {0.0, 1.0}};
     },
     "plants[0].sensors[1].c: must be one row of C (3 finite numbers over the model's states) or "
     "an array of rows"},
    {"multi_row_sensor_zero_row",
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"][0]["c"] = {{1.0, 0.0, 0.0}, {0.0, 0.0, 0.0}};
     },
     "plants[0].sensors[0].c: row 1 must not be all zero"},
    {"multi_row_sensors_too_many_rows",  // 2 + 3 rows: more than the 4 outputs
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"][0]["c"] = {{1.0, 0.0, 0.0}, {0.0, 1.0, 0.0}};
       j["plants"][0]["sensors"][1]["c"] = {{1.0, 0.0, 0.0}, {0.0, 1.0, 0.0}, {1.0, 1.0, 0.0}};
     },
     "plants[0].sensors[1].c: must be one row of C (3 finite numbers over the model's states) or "
     "an array of rows (a multi-row sensor), at most 4 rows over all sensors"},
    {"multi_row_sensor_beside_a_full_one",  // (p, v) rows beside a position sensor
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"][1]["c"] = {{1.0, 0.0, 0.0}, {0.0, 1.0, 0.0}};
     },
     "plants[0].sensors: the observer design refuses them: eso: sensor channel 1 has 2 rows "
     "and sees the same part of the state as channel(s) 0, 1"},
    {"sensor_unknown_field",
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"][1]["rate"] = 50;
     },
     "plants[0].sensors[1].rate: unknown field"},
    {"sensors_and_channel_rows",
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["controller"]["channel_rows"] = {0};
     },
     "plants[0].sensors: and controller.channel_rows both given"},
    {"sensor_counter_with_others",
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"][1]["timing"] = {{"mode", "counter"}};
     },
     "plants[0].sensors: [1].timing.mode = counter: not supported with several sensors"},
    {"sensor_bad_timing",
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"][0]["timing"] = {{"mode", "gps"}};
     },
     "plants[0].sensors[0].timing.mode"},
    {"velocity_sensor_alone",
     [](json& j) {
       TwoSensors(j);
       j["plants"][0]["sensors"].erase(0);
     },
     "plants[0].sensors: the observer design refuses them: eso: the model's (A, C) is not "
     "observable"},
    {"too_many_sensors",
     [](json& j) {
       TwoSensors(j);
       for (int k = 0; k < 3; ++k)
         j["plants"][0]["sensors"].push_back(j["plants"][0]["sensors"][0]);
     },
     "plants[0].sensors: must be an array of 1 to 4 sensor objects"},
};

// config/server-cluster.json (docker-compose's cluster profile): config/server.json's plant with
// a cluster section on the compose etcd and checkpoints on; it loads as a cluster config.
TEST(ServerConfig, ClusterExampleLoadsWithEtcdAndCheckpoints) {
  const ServerConfig c = LoadServerConfig(AEMC_SOURCE_DIR "/config/server-cluster.json");
  ASSERT_TRUE(c.cluster.has_value());
  EXPECT_EQ(c.cluster->etcd_endpoints, (std::vector<std::string>{"http://etcd:2379"}));
  EXPECT_GT(c.checkpoint.rate_hz, 0.0);
  const ServerConfig single = LoadServerConfig(AEMC_SOURCE_DIR "/config/server.json");
  ASSERT_EQ(c.plants.size(), single.plants.size());
  EXPECT_EQ(c.plants[0].id, single.plants[0].id);
}

// config/server-fused.json: case study 3's design, the same as config/cil-fused.json's (read
// here as JSON: the channels, their rows, rates, noise and the eigenvalues).
TEST(ServerConfig, FusedExampleDeclaresTwoSensors) {
  const ServerConfig c = LoadServerConfig(AEMC_SOURCE_DIR "/config/server-fused.json");
  const PlantConfig& p = c.plants.at(0);
  ASSERT_EQ(p.controller.channel_rows, (std::vector<int>{0, 1}));
  ASSERT_EQ(p.controller.model.ny, 2);
  EXPECT_EQ(p.controller.model.C(0, 0), 1.0);
  EXPECT_EQ(p.controller.model.C(1, 1), 1.0);
  EXPECT_EQ(p.controller.model.C(1, 0), 0.0);
  ASSERT_EQ(p.channel_timing.size(), 2u);
  EXPECT_EQ(p.channel_timing[1].mode, TimingConfig::Mode::kStamp);
  const json sim = proto::ReadJsonFile(AEMC_SOURCE_DIR "/config/cil-fused.json");
  ASSERT_EQ(sim.at("sensors").size(), 2u);
  for (std::size_t i = 0; i < 2; ++i) {
    const json& s = sim.at("sensors")[i];
    const double sd = s.at("noise_sd").get<double>(), rate = s.at("rate_hz").get<double>();
    EXPECT_DOUBLE_EQ(p.sensor_rate_hz[i], rate);
    EXPECT_DOUBLE_EQ(p.sensor_noise[i], sd);
    EXPECT_DOUBLE_EQ(p.controller.channel_noise_density[i], sd * sd / rate);
    for (int k = 0; k < 3; ++k) {
      EXPECT_EQ(p.controller.model.C(static_cast<int>(i), k),
                s.at("c")[static_cast<std::size_t>(k)].get<double>());
    }
  }
  const json& eig = sim.at("design").at("observer_eigenvalues_rad_s");
  ASSERT_EQ(p.controller.eso.eigenvalues_rad_s.size(), eig.size());
  for (std::size_t i = 0; i < eig.size(); ++i) {
    EXPECT_EQ(p.controller.eso.eigenvalues_rad_s[i].real(), eig[i].get<double>());
  }
  // One sensor declared through "sensors" is today's plant: the same controller as without.
  json one = ConfigJson();
  one["plants"][0]["sensors"] = {{{"rate_hz", 25.0}, {"noise", 0.3}}};
  const ServerConfig a = ParseServerConfig(ConfigJson()), b = ParseServerConfig(one);
  EXPECT_EQ(b.plants[0].controller.channel_rows, a.plants[0].controller.channel_rows);
  EXPECT_EQ(b.plants[0].controller.model.C, a.plants[0].controller.model.C);
  EXPECT_EQ(b.plants[0].timing.mode, a.plants[0].timing.mode);
}

void PrintTo(const ErrorCase& c, std::ostream* os) { *os << c.name; }

class ServerConfigError : public ::testing::TestWithParam<ErrorCase> {};

TEST_P(ServerConfigError, NamesTheFieldAndValue) {
  json j = ConfigJson();
  GetParam().edit(j);
  EXPECT_NE(ErrorOf(j).find(GetParam().expected), std::string::npos)
      << "got: " << ErrorOf(j) << "\nwant: " << GetParam().expected;
}

INSTANTIATE_TEST_SUITE_P(Fields, ServerConfigError, ::testing::ValuesIn(kErrors),
                         [](const ::testing::TestParamInfo<ErrorCase>& i) { return i.param.name; });
INSTANTIATE_TEST_SUITE_P(Sensors, ServerConfigError, ::testing::ValuesIn(kSensorErrors),
                         [](const ::testing::TestParamInfo<ErrorCase>& i) { return i.param.name; });

TEST(ServerConfig, EndOfHorizonRuleAndItsDefault) {
  // The default is the plant's default (plant::CommandBufferConfig): ramp over 200 ms.
  const ServerConfig def = ParseServerConfig(ConfigJson());
  EXPECT_EQ(def.plants[0].controller.end_of_horizon, control::EndOfHorizon::kRamp);
  EXPECT_EQ(def.plants[0].controller.end_ramp_us, 200000);
  const std::pair<const char*, control::EndOfHorizon> rules[] = {
      {"hold", control::EndOfHorizon::kHold},
      {"ramp", control::EndOfHorizon::kRamp},
      {"safe", control::EndOfHorizon::kSafe}};
  for (const auto& [name, rule] : rules) {
    json j = ConfigJson();
    j["plants"][0]["command"]["end_of_horizon"] = name;
    j["plants"][0]["command"]["ramp_us"] = 80000;
    const ServerConfig c = ParseServerConfig(j);
    EXPECT_EQ(c.plants[0].controller.end_of_horizon, rule) << name;
    EXPECT_EQ(c.plants[0].controller.end_ramp_us, 80000) << name;
  }
}

TEST(ServerConfig, SafeCommandAndTheLongestHorizon) {
  json j = ConfigJson();
  j["plants"][0]["command"]["safe_u"] = {-12.5};
  j["plants"][0]["command"]["horizon_steps"] = 32;
  const ServerConfig c = ParseServerConfig(j);
  ASSERT_EQ(c.plants[0].controller.safe_command.size(), 1);
  EXPECT_EQ(c.plants[0].controller.safe_command(0), -12.5);
  EXPECT_EQ(c.plants[0].command.horizon_steps, 32);
}

TEST(ServerConfig, FileErrorsNameTheFile) {
  try {
    LoadServerConfig("/nonexistent/server.json");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/server.json"), std::string::npos);
  }
}

TEST(ServerConfig, ClientOptionsCarryWillCredentialsAndTls) {
  const std::string pw = ::testing::TempDir() + "/aemc_pw.txt";
  std::ofstream(pw) << "s3cret\n";
  json j = ConfigJson();
  j["broker"] = {
      {"uri", "ssl://broker.example:8883"}, {"username", "aemc"},   {"password_file", pw},
      {"tls", {{"verify", false}}},         {"reconnect_min_s", 2}, {"reconnect_max_s", 30}};
  const mqtt::ClientOptions o = MakeClientOptions(ParseServerConfig(j));
  EXPECT_EQ(o.uri, "ssl://broker.example:8883");
  EXPECT_EQ(o.username, "aemc");
  EXPECT_EQ(o.password, "s3cret");  // trailing newline dropped
  ASSERT_TRUE(o.tls.has_value());
  EXPECT_FALSE(o.tls->verify);
  EXPECT_EQ(o.reconnect_min_s, 2);
  EXPECT_EQ(o.reconnect_max_s, 30);
  ASSERT_TRUE(o.will.has_value());
  EXPECT_EQ(o.will->topic, "aemc/v1/server/s1/status");
  EXPECT_TRUE(o.will->retained);
  EXPECT_EQ(o.will->qos, 1);
  auto st = proto::decode_status(o.will->payload);
  ASSERT_TRUE(st.ok());
  EXPECT_EQ(st.value().state, proto::Status::State::kOffline);

  j["broker"]["password_file"] = "/nonexistent/pw";
  try {
    MakeClientOptions(ParseServerConfig(j));
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("broker.password_file: cannot read"), std::string::npos)
        << e.what();
  }
  // An ssl:// uri without a tls object gets TLS with verification.
  json k = ConfigJson();
  k["broker"] = {{"uri", "mqtts://broker.example:8883"}};
  const ServerConfig c = ParseServerConfig(k);
  ASSERT_TRUE(c.broker.tls.has_value());
  EXPECT_TRUE(c.broker.tls->verify);
}

TEST(ServerConfig, ClientOptionsValidation) {
  mqtt::ClientOptions o;
  o.client_id = "x";
  EXPECT_NO_THROW(o.Validate());
  o.reconnect_min_s = 0;
  EXPECT_THROW(o.Validate(), std::invalid_argument);
  o.reconnect_min_s = 0.1;
  o.uri = "ssl://h:8883";
  EXPECT_THROW(o.Validate(), std::invalid_argument);  // TLS uri needs tls options
  o.tls = mqtt::TlsOptions{};
  EXPECT_NO_THROW(o.Validate());
  o.client_id.clear();
  EXPECT_THROW(o.Validate(), std::invalid_argument);
  EXPECT_TRUE(mqtt::IsValidBrokerUri("tcp://127.0.0.1:1883"));
  EXPECT_TRUE(mqtt::IsValidBrokerUri("wss://h/mqtt"));
  EXPECT_FALSE(mqtt::IsValidBrokerUri("tcp://"));
  EXPECT_FALSE(mqtt::IsValidBrokerUri("127.0.0.1:1883"));
  EXPECT_FALSE(mqtt::IsValidBrokerUri("tcp://a b:1"));
}

TEST(MetricsConfig, ListenAddressParsedAndBadOnesNamed) {
  json j = ConfigJson();
  EXPECT_FALSE(ParseServerConfig(j).metrics.has_value());  // off when absent
  j["metrics"] = {{"listen", "127.0.0.1:9464"}};
  const ServerConfig c = ParseServerConfig(j);
  ASSERT_TRUE(c.metrics.has_value());
  EXPECT_EQ(c.metrics->address.host, "127.0.0.1");
  EXPECT_EQ(c.metrics->address.port, 9464);
  EXPECT_EQ(c.metrics->address.civetweb(), "127.0.0.1:9464");
  EXPECT_EQ(c.metrics->field, "metrics.listen");

  ListenAddress a;
  ASSERT_TRUE(ParseListenAddress("[::1]:80", &a));
  EXPECT_TRUE(a.ipv6);
  EXPECT_EQ(a.civetweb(), "[::1]:80");
  ASSERT_TRUE(ParseListenAddress("localhost:65535", &a));
  EXPECT_EQ(a.civetweb(), "127.0.0.1:65535");
  for (const char* bad :
       {"9464", ":9464", "127.0.0.1:", "127.0.0.1:0", "127.0.0.1:65536", "127.0.0.1:94x",
        "example.com:80", "::1:80", "[::1]", "1.2.3:80", "127.0.0.1:-1", "127.0.0.1:009464"}) {
    ListenAddress untouched;
    untouched.port = 7;
    EXPECT_FALSE(ParseListenAddress(bad, &untouched)) << bad;
    EXPECT_EQ(untouched.port, 7) << bad;
    j["metrics"] = {{"listen", bad}};
    const std::string e = ErrorOf(j);
    EXPECT_NE(e.find("metrics.listen: must be HOST:PORT"), std::string::npos) << e;
    EXPECT_NE(e.find(std::string("(got \"") + bad + "\")"), std::string::npos) << e;
  }
  j["metrics"] = {{"listen", 9464}};
  EXPECT_NE(ErrorOf(j).find("metrics.listen"), std::string::npos) << ErrorOf(j);
  j["metrics"] = json::object();
  EXPECT_NE(ErrorOf(j).find("metrics.listen: required"), std::string::npos) << ErrorOf(j);
  j["metrics"] = {{"listen", "127.0.0.1:9464"}, {"path", "/m"}};
  EXPECT_NE(ErrorOf(j).find("metrics.path"), std::string::npos) << ErrorOf(j);
}

void ExpectCluster(const cluster::OwnershipConfig& got, const cluster::OwnershipConfig& want) {
  EXPECT_EQ(got.etcd_endpoints, want.etcd_endpoints);
  EXPECT_EQ(got.instance_id, want.instance_id);
  EXPECT_EQ(got.key_prefix, want.key_prefix);
  EXPECT_EQ(got.shards, want.shards);
  EXPECT_EQ(got.lease_ttl_s, want.lease_ttl_s);
  EXPECT_DOUBLE_EQ(got.publish_margin_s, want.publish_margin_s);
  EXPECT_EQ(got.request_timeout_ms, want.request_timeout_ms);
  EXPECT_EQ(got.poll_interval_ms, want.poll_interval_ms);
}

TEST(ClusterConfig, AbsentMeansOneInstanceAndDefaultsAreDocumented) {
  json j = ConfigJson();
  EXPECT_FALSE(ParseServerConfig(j).cluster.has_value());
  j["cluster"] = {{"etcd_endpoints", {"http://127.0.0.1:2379"}}};
  const ServerConfig c = ParseServerConfig(j);
  ASSERT_TRUE(c.cluster.has_value());
  // docs/config-server.md: instance_id defaults to server_id, the rest as in that table.
  ExpectCluster(*c.cluster,
                {{"http://127.0.0.1:2379"}, c.server_id, "/aemc/", 64, 2, 0.5, 500, 200});
  j["cluster"] = {{"etcd_endpoints", {"http://10.0.0.1:2379", "http://10.0.0.2:2379"}},
                  {"instance_id", "a-1"},
                  {"key_prefix", "/x/"},
                  {"shards", 8},
                  {"lease_ttl_s", 5},
                  {"publish_margin_s", 1.0},
                  {"request_timeout_ms", 300},
                  {"poll_interval_ms", 100}};
  const ServerConfig d = ParseServerConfig(j);
  ASSERT_TRUE(d.cluster.has_value());
  ExpectCluster(
      *d.cluster,
      {{"http://10.0.0.1:2379", "http://10.0.0.2:2379"}, "a-1", "/x/", 8, 5, 1.0, 300, 100});
}

TEST(ClusterConfig, BadFieldsAreNamedWithTheirValue) {
  const std::pair<json, std::string> cases[] = {
      {json::object(), "cluster.etcd_endpoints: required"},
      {{{"etcd_endpoints", "http://127.0.0.1:2379"}}, "cluster.etcd_endpoints: must be an array"},
      {{{"etcd_endpoints", json::array()}}, "cluster.etcd_endpoints = []"},
      {{{"etcd_endpoints", {7}}}, "cluster.etcd_endpoints[0]: must be a string (got 7)"},
      {{{"etcd_endpoints", {"https://e:2379"}}}, "cluster.etcd_endpoints[0] = \"https://e:2379\""},
      {{{"etcd_endpoints", {"http://e:2379"}}, {"instance_id", "a b"}},
       "cluster.instance_id = \"a b\""},
      {{{"etcd_endpoints", {"http://e:2379"}}, {"shards", 0}}, "cluster.shards = 0"},
      {{{"etcd_endpoints", {"http://e:2379"}}, {"shards", 70000}}, "cluster.shards = 70000"},
      {{{"etcd_endpoints", {"http://e:2379"}}, {"shards", 1.5}}, "cluster.shards"},
      {{{"etcd_endpoints", {"http://e:2379"}}, {"lease_ttl_s", 0}}, "cluster.lease_ttl_s = 0"},
      {{{"etcd_endpoints", {"http://e:2379"}}, {"publish_margin_s", 1.5}},
       "cluster.publish_margin_s = 1.5"},
      {{{"etcd_endpoints", {"http://e:2379"}}, {"poll_interval_ms", 5}},
       "cluster.poll_interval_ms = 5"},
      {{{"etcd_endpoints", {"http://e:2379"}}, {"key_prefix", "aemc"}},
       "cluster.key_prefix = \"aemc\""},
      {{{"etcd_endpoints", {"http://e:2379"}}, {"ttl", 2}}, "cluster.ttl"},
      {json::array(), "cluster"},
  };
  for (const auto& [section, want] : cases) {
    json j = ConfigJson();
    j["cluster"] = section;
    const std::string e = ErrorOf(j);
    EXPECT_NE(e.find(want), std::string::npos) << section.dump() << " -> " << e;
  }
}

TEST(ClusterConfig, FlagsOverrideTheSectionOrMakeOne) {
  ServerConfig c = ParseServerConfig(ConfigJson());
  ApplyClusterFlags({}, "", &c);
  EXPECT_FALSE(c.cluster.has_value());  // nothing given: single instance
  ServerConfig untouched = c;
  EXPECT_THROW(ApplyClusterFlags({}, "b", &untouched), std::invalid_argument);
  EXPECT_FALSE(untouched.cluster.has_value());
  ApplyClusterFlags({"http://127.0.0.1:1", "http://127.0.0.1:2"}, "", &c);
  ASSERT_TRUE(c.cluster.has_value());
  EXPECT_EQ(c.cluster->etcd_endpoints.size(), 2u);
  EXPECT_EQ(c.cluster->instance_id, c.server_id);
  ApplyClusterFlags({}, "b-2", &c);
  EXPECT_EQ(c.cluster->instance_id, "b-2");
  try {
    ApplyClusterFlags({"ftp://x"}, "", &c);
    ADD_FAILURE() << "accepted ftp://x";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("cluster.etcd_endpoints[0] = \"ftp://x\""),
              std::string::npos)
        << e.what();
  }
  EXPECT_EQ(c.cluster->etcd_endpoints.size(), 2u);  // left as it was
}

}  // namespace
}  // namespace aemc::server
