// JSON -> PlantAppConfig and the command-line overrides; every error names its path and value.
#include "aemc/plant_app/config.h"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

#include "aemc/control/types.h"
#include "aemc/plant/json_config.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/controller_config.h"
#include "aemc/proto/topics.h"

#ifndef AEMC_VERSION
#error "AEMC_VERSION must be defined by the build"
#endif

namespace aemc::plant_app {

using nlohmann::json;
using proto::JsonFields;

const char* Version() noexcept { return AEMC_VERSION; }

const char* to_string(PlantKind kind) noexcept {
  switch (kind) {
    case PlantKind::kMass:
      return "mass";
    case PlantKind::kRotary:
      return "rotary";
    case PlantKind::kMatrices:
      return "matrices";
  }
  return "?";
}

namespace {

std::string Quote(const std::string& s) { return json(s).dump(); }

// Keys the shared plant readers accept but aemc-plant sets itself.
void RejectKeys(const json& j, const std::string& path,
                std::initializer_list<std::pair<const char*, const char*>> keys) {
  if (!j.is_object()) return;  // the reader reports it
  for (const auto& [key, why] : keys) {
    if (j.contains(key)) throw std::invalid_argument(path + "." + key + ": " + why);
  }
}

PlantAppConfig Parse(const json& j) {
  JsonFields f(j, "");
  PlantAppConfig c;
  c.plant_id = f.String("plant_id", c.plant_id);
  if (!proto::is_valid_id(c.plant_id)) {
    f.Fail("plant_id",
           "must be 1 to 64 characters from [A-Za-z0-9_-] (got " + Quote(c.plant_id) + ")");
  }
  c.topic_prefix = f.String("topic_prefix", c.topic_prefix);
  if (!proto::is_valid_prefix(c.topic_prefix)) {
    f.Fail("topic_prefix",
           "must be '/'-separated levels of [A-Za-z0-9_.-] (got " + Quote(c.topic_prefix) + ")");
  }
  c.broker = plant_sdk::ParseBrokerConfig(f.Object("broker"), "aemc-plant-" + c.plant_id);

  {
    if (!f.Has("plant")) f.Fail("plant", "required object is missing");
    JsonFields p = f.Object("plant");
    if (!p.Has("kind")) p.Fail("kind", "required: \"mass\", \"rotary\" or \"matrices\"");
    const std::string kind = p.String("kind", "", {"mass", "rotary", "matrices"});
    c.kind = kind == "mass"     ? PlantKind::kMass
             : kind == "rotary" ? PlantKind::kRotary
                                : PlantKind::kMatrices;
    const char* mine = to_string(c.kind);
    for (const char* other : {"mass", "rotary", "matrices"}) {
      if (std::string(other) != mine && p.Has(other)) {
        p.Fail(other, std::string("given for \"kind\": \"") + mine + "\" (it would be ignored)");
      }
    }
    if (c.kind == PlantKind::kMatrices && !p.Has(mine)) {
      p.Fail(mine, "required for \"kind\": \"matrices\" (A, B, ...)");
    }
    if (p.Has(mine)) {
      const json& pj = p.Raw(mine);
      if (c.kind == PlantKind::kMatrices) {
        c.matrices = plant::linear_plant_config_from_json(pj, p.Path(mine));
      } else if (c.kind == PlantKind::kMass) {
        RejectKeys(pj, p.Path(mine), {{"sample_period_us", "is set by sampling.period_us"}});
        c.mass = plant::mass_plant_config_from_json(pj, p.Path(mine));
      } else {
        c.rotary = plant::rotary_plant_config_from_json(pj, p.Path(mine));
      }
    }
    p.RejectUnknown();
  }
  if (c.kind == PlantKind::kMass) {
    JsonFields s = f.Object("sampling");
    c.sampling.period_us = s.Integer("period_us", c.sampling.period_us, 100, 3'600'000'000);
    c.sampling.jitter_us = s.Integer("jitter_us", 0, 0, 3'600'000'000);
    c.sampling.seed = static_cast<std::uint64_t>(s.Integer("seed", 1, 0, INT64_MAX));
    s.RejectUnknown();
    c.mass.sample_period_us = c.sampling.period_us;
  } else if (f.Has("sampling")) {
    f.Fail("sampling", c.kind == PlantKind::kRotary
                           ? "only for \"plant.kind\": \"mass\"; the rotary plant samples on "
                             "encoder edges (plant.rotary.longest_wait_us bounds the wait)"
                           : "only for \"plant.kind\": \"mass\"; a \"matrices\" plant's "
                             "sensors have their own rate_hz");
  }
  for (const char* dir : {"uplink", "downlink"}) {
    plant::LinkConfig& l = std::string(dir) == "uplink" ? c.uplink : c.downlink;
    if (!f.Has(dir)) continue;
    const json& lj = f.Raw(dir);
    RejectKeys(lj, f.Path(dir), {{"trace", "is set by --trace-csv"}});
    l = plant::link_config_from_json(lj, f.Path(dir));
  }
  if (f.Has("sensors")) {
    if (c.kind == PlantKind::kRotary) f.Fail("sensors", "not for \"plant.kind\": \"rotary\"");
    const json& sj = f.Raw("sensors");
    if (sj.is_array()) {
      for (std::size_t i = 0; i < sj.size(); ++i) {
        if (sj[i].is_object() && sj[i].contains("uplink")) {
          RejectKeys(sj[i]["uplink"], f.Path("sensors") + "[" + std::to_string(i) + "].uplink",
                     {{"trace", "is set by --trace-csv"}});
        }
      }
    }
    c.sensors = plant::sensor_specs_from_json(
        sj, f.Path("sensors"), c.uplink, static_cast<std::size_t>(control::kMaxOutputs),
        c.kind == PlantKind::kMatrices ? static_cast<std::size_t>(c.matrices.n()) : 0);
  } else if (c.kind == PlantKind::kMatrices) {
    f.Fail("sensors", "required for \"plant.kind\": \"matrices\" (a row c over its state each)");
  }
  if (f.Has("command_buffer")) {
    c.command_buffer =
        plant::command_buffer_config_from_json(f.Raw("command_buffer"), f.Path("command_buffer"));
  }
  const std::size_t nu =
      c.kind == PlantKind::kMatrices ? static_cast<std::size_t>(c.matrices.nu()) : 1;
  if (c.kind == PlantKind::kMatrices &&
      !(f.Has("command_buffer") && f.Raw("command_buffer").contains("nu"))) {
    c.command_buffer.nu = nu;
  }
  if (c.command_buffer.nu != nu) {
    throw std::invalid_argument(f.Path("command_buffer") + ".nu: must be " + std::to_string(nu) +
                                ", the plant's inputs (got " + std::to_string(c.command_buffer.nu) +
                                ")");
  }
  if (c.command_buffer.max_horizon > proto::Limits{}.max_horizon) {
    throw std::invalid_argument(f.Path("command_buffer") + ".max_horizon: must be at most " +
                                std::to_string(proto::Limits{}.max_horizon) +
                                ", the protocol's limit (got " +
                                std::to_string(c.command_buffer.max_horizon) + ")");
  }
  c.plant_clock_offset_us = f.Integer("plant_clock_offset_us", 0, 0, INT64_C(1) << 52);
  c.duration_s = f.Number("duration_s", 0.0, 0.0, 1e7);
  c.seed = static_cast<std::uint64_t>(f.Integer("seed", 1, 0, INT64_MAX));
  {
    JsonFields p = f.Object("pacing");
    c.pacing.pace = p.Number("pace", 1.0, 0.0, 1000.0, true);
    c.pacing.overrun_tolerance_us =
        p.Integer("overrun_tolerance_us", c.pacing.overrun_tolerance_us, 1, 10'000'000);
    p.RejectUnknown();
  }
  {
    JsonFields m = f.Object("metrics");
    c.settle_after_s = m.Number("settle_after_s", c.settle_after_s, 0.0, 1e7);
    m.RejectUnknown();
  }
  {
    JsonFields l = f.Object("logging");
    c.reject_log_interval_s =
        l.Number("reject_log_interval_s", c.reject_log_interval_s, 0.0, 3600.0);
    c.counters_log_period_s = l.Number("counters_period_s", c.counters_log_period_s, 0.0, 86400.0);
    l.RejectUnknown();
  }
  {
    JsonFields s = f.Object("console");
    c.status_period_s = s.Number("status_period_s", c.status_period_s, 0.02, 60.0);
    s.RejectUnknown();
  }
  f.RejectUnknown();
  c.Validate();
  return c;
}

}  // namespace

void PlantAppConfig::Validate() const {
  auto fail = [](const std::string& s) { throw std::invalid_argument(s); };
  if (!proto::is_valid_id(plant_id)) {
    fail("plant_id: must be 1 to 64 characters from [A-Za-z0-9_-] (got " + Quote(plant_id) + ")");
  }
  plant_sdk::ValidateBrokerConfig(broker);
  if (!(pacing.pace > 0.0) || !(pacing.pace <= 1000.0)) {
    std::ostringstream os;
    os << "pacing.pace: must be in (0, 1000] (got " << pacing.pace << ")";
    fail(os.str());
  }
  if (!(duration_s >= 0.0) || !(duration_s <= 1e7)) {
    std::ostringstream os;
    os << "duration_s: must be in [0, 1e7] (got " << duration_s << ")";
    fail(os.str());
  }
  if (kind == PlantKind::kMass) {
    mass.validate("plant.mass");
    if (mass.sample_period_us != sampling.period_us) {
      fail("plant.mass.sample_period_us: must equal sampling.period_us");
    }
  } else if (kind == PlantKind::kRotary) {
    rotary.validate("plant.rotary");
  } else {
    matrices.validate("plant.matrices");
    if (sensors.empty()) fail("sensors: required for plant.kind \"matrices\"");
  }
  uplink.validate("uplink");
  if (!sensors.empty() && kind == PlantKind::kRotary)
    fail("sensors: not for plant.kind \"rotary\"");
  for (std::size_t i = 0; i < sensors.size(); ++i) {
    sensors[i].uplink.validate("sensors[" + std::to_string(i) + "].uplink");
  }
  downlink.validate("downlink");
  command_buffer.validate("command_buffer");
}

PlantAppConfig ParsePlantAppConfig(const json& j) {
  try {
    return Parse(j);
  } catch (const std::invalid_argument& e) {
    // The root's JsonFields path is empty, so top-level paths start with '.'.
    const std::string what = e.what();
    if (!what.empty() && what.front() == '.') throw std::invalid_argument(what.substr(1));
    throw;
  }
}

PlantAppConfig LoadPlantAppConfig(const std::string& file) {
  const json j = proto::ReadJsonFile(file);
  try {
    return ParsePlantAppConfig(j);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(file + ": " + e.what());
  }
}

ClockStep ParseClockStep(const std::string& text) {
  auto fail = [&](const char* what) {
    throw std::invalid_argument(std::string("--clock-step: ") + what + " (got " + Quote(text) +
                                ")");
  };
  const std::size_t colon = text.find(':');
  if (colon == std::string::npos || colon == 0 || colon + 1 == text.size()) {
    fail("must be T_S:DELTA_S, plant seconds and the step in seconds");
  }
  auto number = [&](const std::string& part) {
    std::size_t used = 0;
    double v = 0.0;
    try {
      v = std::stod(part, &used);
    } catch (const std::exception&) {
      fail("T_S and DELTA_S must be numbers");
    }
    if (used != part.size() || !std::isfinite(v)) fail("T_S and DELTA_S must be finite numbers");
    return v;
  };
  const double at_s = number(text.substr(0, colon));
  const double delta_s = number(text.substr(colon + 1));
  if (!(at_s >= 0.0) || !(at_s <= 1e7)) fail("T_S must be in [0, 1e7] s");
  if (delta_s == 0.0 || !(std::abs(delta_s) <= 1e6)) {
    fail("DELTA_S must be non-zero and within +-1e6 s");
  }
  ClockStep s;
  s.at_us = static_cast<std::int64_t>(std::llround(at_s * 1e6));
  s.delta_us = static_cast<std::int64_t>(std::llround(delta_s * 1e6));
  if (s.delta_us == 0) fail("DELTA_S must be at least 1 us");
  return s;
}

void ApplyOverrides(const Overrides& o, PlantAppConfig* c) {
  auto wrap = [](const char* option, const auto& fn) {
    try {
      fn();
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument(std::string(option) + ": " + e.what());
    }
  };
  if (o.plant_id) {
    const bool default_client = c->broker.client_id == "aemc-plant-" + c->plant_id;
    c->plant_id = *o.plant_id;
    if (!proto::is_valid_id(c->plant_id)) {
      throw std::invalid_argument(
          "--plant-id: must be 1 to 64 characters from [A-Za-z0-9_-] "
          "(got " +
          Quote(c->plant_id) + ")");
    }
    if (default_client) c->broker.client_id = "aemc-plant-" + c->plant_id;
  }
  if (o.client_id) c->broker.client_id = *o.client_id;
  if (o.broker) {
    if (!mqtt::IsValidBrokerUri(*o.broker)) {
      throw std::invalid_argument(
          "--broker: must be tcp://, mqtt://, ssl://, mqtts://, ws:// or "
          "wss:// and a host (got " +
          Quote(*o.broker) + ")");
    }
    c->broker.uri = *o.broker;
    if (mqtt::IsTlsUri(*o.broker) && !c->broker.tls) c->broker.tls = TlsConfig{};
    if (!mqtt::IsTlsUri(*o.broker) && c->broker.tls) c->broker.tls.reset();
  }
  if (o.duration_s) c->duration_s = *o.duration_s;
  if (o.pace) c->pacing.pace = *o.pace;
  if (o.seed) c->seed = *o.seed;
  // The uplink options set the uplink of every sensor too.
  std::vector<plant::LinkConfig*> ups{&c->uplink};
  for (plant::SensorSpec& sp : c->sensors) ups.push_back(&sp.uplink);
  for (plant::LinkConfig* up : ups) {
    if (o.uplink_delay_s) up->delay_s = *o.uplink_delay_s;
    if (o.loss) plant::SetBernoulliLoss(up, *o.loss);
    if (o.burst_loss && o.burst_length >= 1.0) {
      plant::SetBurstLoss(up, *o.burst_loss, o.burst_length);
    }
    if (o.jitter_s) plant::SetUniformJitter(up, *o.jitter_s);
  }
  if (o.downlink_delay_s) c->downlink.delay_s = *o.downlink_delay_s;
  if (o.loss) plant::SetBernoulliLoss(&c->downlink, *o.loss);
  if (o.burst_loss) {
    if (!(o.burst_length >= 1.0)) throw std::invalid_argument("--burst-length: must be >= 1");
    plant::SetBurstLoss(&c->downlink, *o.burst_loss, o.burst_length);
  }
  if (o.jitter_s) plant::SetUniformJitter(&c->downlink, *o.jitter_s);
  if (!o.clock_steps.empty()) {
    if (c->kind != PlantKind::kMass) {
      throw std::invalid_argument("--clock-step: only for the mass plant (plant.kind \"mass\")");
    }
    c->clock_steps.clear();
    for (const std::string& text : o.clock_steps) c->clock_steps.push_back(ParseClockStep(text));
    std::stable_sort(c->clock_steps.begin(), c->clock_steps.end(),
                     [](const ClockStep& a, const ClockStep& b) { return a.at_us < b.at_us; });
  }
  wrap("--uplink-delay/--loss/--burst-loss/--jitter (uplink)", [&] {
    c->uplink.validate("uplink");
    for (std::size_t i = 0; i < c->sensors.size(); ++i) {
      c->sensors[i].uplink.validate("sensors[" + std::to_string(i) + "].uplink");
    }
  });
  wrap("--downlink-delay/--loss/--burst-loss/--jitter (downlink)",
       [&] { c->downlink.validate("downlink"); });
  wrap("command line", [&] { c->Validate(); });
}

mqtt::Message StatusMessage(const PlantAppConfig& c, proto::Status::State state) {
  return plant_sdk::StatusMessage(c.topic_prefix, c.plant_id, state, Version());
}

mqtt::ClientOptions MakeClientOptions(const PlantAppConfig& c) {
  return plant_sdk::MakeClientOptions(c.broker, StatusMessage(c, proto::Status::State::kOffline));
}

}  // namespace aemc::plant_app
