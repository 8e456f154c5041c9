// JSON -> ServerConfig, every field checked with an error that names its path and value.
#include "aemc/server/config.h"

#include <arpa/inet.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <set>
#include <stdexcept>

#include "aemc/control/certificate.h"
#include "aemc/control/controller_unit.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/controller_config.h"
#include "aemc/proto/topics.h"
#include "aemc/server/version.h"

namespace aemc::server {

using nlohmann::json;
using proto::JsonFields;

namespace {

std::string Quote(const std::string& s) { return json(s).dump(); }

}  // namespace

const char* const kListenAddressRule =
    "must be HOST:PORT with HOST an IPv4 address, a [bracketed] IPv6 address or localhost, "
    "and PORT 1..65535";

std::string ListenAddress::civetweb() const {
  return (ipv6 ? "[" + host + "]" : host) + ":" + std::to_string(port);
}

bool ParseListenAddress(const std::string& text, ListenAddress* out) {
  const std::size_t colon = text.rfind(':');
  if (colon == std::string::npos || colon == 0) return false;
  std::string host = text.substr(0, colon);
  const std::string port = text.substr(colon + 1);
  if (port.empty() || port.size() > 5 ||
      !std::all_of(port.begin(), port.end(), [](char ch) { return ch >= '0' && ch <= '9'; })) {
    return false;
  }
  const int p = std::stoi(port);
  if (p < 1 || p > 65535) return false;
  ListenAddress a;
  a.port = p;
  if (host.size() > 2 && host.front() == '[' && host.back() == ']') {
    host = host.substr(1, host.size() - 2);
    in6_addr v6{};
    if (inet_pton(AF_INET6, host.c_str(), &v6) != 1) return false;
    a.ipv6 = true;
  } else if (host == "localhost") {
    host = "127.0.0.1";
  } else {
    in_addr v4{};
    if (inet_pton(AF_INET, host.c_str(), &v4) != 1) return false;
  }
  a.host = host;
  *out = a;
  return true;
}

namespace {

TimingConfig ParseTiming(JsonFields t) {
  TimingConfig c;
  c.mode = t.String("mode", "stamp", {"stamp", "counter"}) == "counter"
               ? TimingConfig::Mode::kCounter
               : TimingConfig::Mode::kStamp;
  if (c.mode == TimingConfig::Mode::kCounter) {
    c.counter_bits = static_cast<int>(t.Integer("counter_bits", 16, 1, 32));
    c.tick_s = t.Number("tick_s", 1e-4, 0.0, 1.0, true);
  } else {
    for (const char* k : {"counter_bits", "tick_s"}) {
      if (t.Has(k)) t.Fail(k, "only used with \"mode\": \"counter\"");
    }
    c.clock_step_us = t.Integer("clock_step_us", c.clock_step_us, 0, 3600LL * 1000000);
  }
  if (c.mode == TimingConfig::Mode::kCounter && t.Has("clock_step_us")) {
    t.Fail("clock_step_us", "only used with \"mode\": \"stamp\" (a counter has no clock steps)");
  }
  t.RejectUnknown();
  return c;
}

ExecutionConfig ParseExecution(JsonFields e) {
  ExecutionConfig c;
  c.mode = e.String("mode", "on_measurement", {"on_measurement", "periodic"}) == "periodic"
               ? ExecutionConfig::Mode::kPeriodic
               : ExecutionConfig::Mode::kOnMeasurement;
  if (c.mode == ExecutionConfig::Mode::kPeriodic) {
    c.period_s = e.RequiredNumber("period_s", 0.0, 10.0, true);
  } else if (e.Has("period_s")) {
    e.Fail("period_s", "only used with \"mode\": \"periodic\"");
  }
  e.RejectUnknown();
  return c;
}

// The command fields; "safe_u", "end_of_horizon" and "ramp_us" go to the controller (its
// model of the plant's command buffer).
CommandConfig ParseCommand(JsonFields c, control::ControllerConfig* controller) {
  CommandConfig out;
  out.valid_us = c.Integer("valid_us", out.valid_us, 1, 3600LL * 1000000);
  out.apply_margin_us = c.Integer("apply_margin_us", 0, 0, 60LL * 1000000);
  out.stale_after_us = c.Integer("stale_after_us", out.stale_after_us, 0, 3600LL * 1000000);
  // The unit plans at most kMaxHorizon steps; the codec would carry up to Limits::max_horizon.
  const std::int64_t max_horizon =
      std::min<std::int64_t>(control::kMaxHorizon, static_cast<std::int64_t>(proto::Limits{}.max_horizon));
  out.horizon_steps = static_cast<int>(c.Integer("horizon_steps", 0, 0, max_horizon));
  const int nu = controller->model.nu;
  controller->safe_command = control::VecU::Zero(nu);
  if (c.Has("safe_u")) {
    const json& v = c.Raw("safe_u");
    const std::string want = "must be an array of " + std::to_string(nu) + " finite numbers (got ";
    std::string got = v.dump();
    if (got.size() > 60) got = got.substr(0, 57) + "...";
    if (!v.is_array() || v.size() != static_cast<std::size_t>(nu)) c.Fail("safe_u", want + got + ")");
    for (int i = 0; i < nu; ++i) {
      const json& e = v[static_cast<std::size_t>(i)];
      if (!e.is_number() || !std::isfinite(e.get<double>())) c.Fail("safe_u", want + got + ")");
      controller->safe_command(i) = e.get<double>();
    }
  }
  const std::string rule = c.String("end_of_horizon", "ramp", {"hold", "ramp", "safe"});
  controller->end_of_horizon = rule == "hold"   ? control::EndOfHorizon::kHold
                               : rule == "safe" ? control::EndOfHorizon::kSafe
                                                : control::EndOfHorizon::kRamp;
  controller->end_ramp_us = c.Integer("ramp_us", controller->end_ramp_us, 0, 3600LL * 1000000);
  c.RejectUnknown();
  return out;
}

// "sensors": [{"c": [...], "rate_hz", "noise", "timing": {...}}]: channel i measures row
// c of sensors[i] (or its rows, c an array of rows: a multi-row sensor, y of that size); the
// rows become the model's C, channel after channel. Each field is checked with its path.
void ParseSensors(JsonFields* f, PlantConfig* p) {
  const json& v = f->Raw("sensors");
  const int n = p->controller.model.n();
  const int max_rows = control::kMaxOutputs;
  if (!v.is_array() || v.empty() || v.size() > static_cast<std::size_t>(max_rows)) {
    f->Fail("sensors", "must be an array of 1 to " + std::to_string(max_rows) +
                           " sensor objects (got " + v.dump().substr(0, 60) + ")");
  }
  control::MatYX C(max_rows, n);
  int ny = 0;  // rows so far
  control::ControllerConfig& ctl = p->controller;
  ctl.channel_rows.clear();
  ctl.channel_sizes.clear();
  ctl.channel_noise_density.clear();
  ctl.channel_rate_hz.clear();
  bool multi_row = false;
  for (std::size_t i = 0; i < v.size(); ++i) {
    JsonFields e(v[i], f->Path("sensors") + "[" + std::to_string(i) + "]");
    const int r = ny;
    int rows = 1;
    if (e.Has("c")) {
      const json& c = e.Raw("c");
      // One row (n numbers) or an array of 1.. rows of n numbers each.
      const bool nested = c.is_array() && !c.empty() && c[0].is_array();
      const std::size_t nrows = nested ? c.size() : 1;
      const auto row_ok = [&](const json& row) {
        bool ok = row.is_array() && row.size() == static_cast<std::size_t>(n);
        for (std::size_t k = 0; ok && k < row.size(); ++k) {
          ok = row[k].is_number() && std::isfinite(row[k].get<double>());
        }
        return ok;
      };
      bool ok = c.is_array() && r + static_cast<int>(nrows) <= max_rows;
      for (std::size_t q = 0; ok && q < nrows; ++q) ok = row_ok(nested ? c[q] : c);
      if (!ok) {
        std::string got = c.dump();
        if (got.size() > 60) got = got.substr(0, 57) + "...";
        e.Fail("c", "must be one row of C (" + std::to_string(n) +
                        " finite numbers over the model's states) or an array of rows (a "
                        "multi-row sensor), at most " +
                        std::to_string(max_rows) + " rows over all sensors (got " + got + ")");
      }
      rows = static_cast<int>(nrows);
      for (int q = 0; q < rows; ++q) {
        const json& row = nested ? c[static_cast<std::size_t>(q)] : c;
        for (int k = 0; k < n; ++k) C(r + q, k) = row[static_cast<std::size_t>(k)].get<double>();
        if (C.row(r + q).cwiseAbs().maxCoeff() == 0.0) {
          e.Fail("c", nested ? "row " + std::to_string(q) + " must not be all zero"
                             : std::string("must not be all zero"));
        }
      }
    } else {
      if (ctl.model.ny != 1) e.Fail("c", "required: the model has more than one output row");
      if (r + 1 > max_rows) {
        e.Fail("c", "at most " + std::to_string(max_rows) + " rows over all sensors");
      }
      C.row(r) = ctl.model.C.row(0);
    }
    ny += rows;
    multi_row = multi_row || rows > 1;
    const double rate = e.RequiredNumber("rate_hz", 0.0, 1e6, true);
    const double noise = e.RequiredNumber("noise", 0.0, 1e12, true);
    TimingConfig t = p->timing;
    if (e.Has("timing")) t = ParseTiming(e.Object("timing"));
    e.RejectUnknown();
    ctl.channel_rows.push_back(r);
    ctl.channel_sizes.push_back(rows);
    ctl.channel_noise_density.push_back(noise * noise / rate);
    ctl.channel_rate_hz.push_back(rate);  // the fusion cycle's nominal shares (docs/config.md)
    p->channel_timing.push_back(t);
    p->sensor_rate_hz.push_back(rate);
    p->sensor_noise.push_back(noise);
  }
  if (p->channel_timing.size() > 1) {
    for (std::size_t i = 0; i < p->channel_timing.size(); ++i) {
      if (p->channel_timing[i].mode == TimingConfig::Mode::kCounter) {
        f->Fail("sensors",
                "[" + std::to_string(i) +
                    "].timing.mode = counter: not supported with several sensors yet (a "
                    "counter needs a time base common with the other channels); use stamp");
      }
    }
  }
  if (p->channel_timing.size() == 1) p->timing = p->channel_timing[0];
  if (!multi_row) ctl.channel_sizes.clear();  // one row each: as before, bit for bit
  ctl.model.C = C.topRows(ny);
  ctl.model.ny = ny;
  try {
    const control::ControllerUnit probe(ctl);
    (void)probe;
  } catch (const std::invalid_argument& ex) {
    f->Fail("sensors", std::string("the observer design refuses them: ") + ex.what());
  }
}

PlantConfig ParsePlant(const json& j, const std::string& path) {
  JsonFields f(j, path);
  PlantConfig p;
  p.id = f.RequiredString("id");
  if (!proto::is_valid_id(p.id)) {
    f.Fail("id", "must be 1 to 64 characters from [A-Za-z0-9_-] (got " + Quote(p.id) + ")");
  }
  if (!f.Has("controller")) f.Fail("controller", "required object is missing");
  const json& cj = f.Raw("controller");
  // Sensors replace the model's C (one row per channel) and so must be known before the
  // controller is validated: parse it first with its own C, then again with the sensors'.
  p.controller = proto::ParseControllerConfig(cj, f.Path("controller"));
  p.timing = ParseTiming(f.Object("timing"));
  if (f.Has("sensors")) {
    if (cj.is_object() && cj.contains("channel_sizes")) {
      f.Fail("sensors", "and controller.channel_sizes both given: the sensors define the channels");
    }
    if (cj.is_object() && cj.contains("channel_rows")) {
      f.Fail("sensors", "and controller.channel_rows both given: the sensors define the channels");
    }
    ParseSensors(&f, &p);
  }
  int rows = 0;  // rows of C the channels measure
  for (std::size_t i = 0; i < p.controller.channel_rows.size(); ++i) {
    rows += p.controller.channel_sizes.empty() ? 1 : p.controller.channel_sizes[i];
  }
  if (p.controller.model.ny != rows) {
    f.Fail("controller",
           "every row of C must be measured by one sensor channel (got ny = " +
               std::to_string(p.controller.model.ny) + ", " + std::to_string(rows) + " rows in " +
               std::to_string(p.controller.channel_rows.size()) +
               " channels): declare the sensors (a multi-row one: c an array of rows)");
  }
  p.execution = ParseExecution(f.Object("execution"));
  p.command = ParseCommand(f.Object("command"), &p.controller);
  p.max_payload_bytes = static_cast<std::size_t>(f.Integer("max_payload_bytes", 4096, 64, 1 << 20));
  p.allow_uncertified = f.Boolean("allow_uncertified", false);
  f.RejectUnknown();
  // The design certificate: the frozen-interval closed loop over [min, max]_interval_s.
  const control::CertificateReport cert = control::CertifyDesign(p.controller);
  if (!cert.certified) {
    if (!p.allow_uncertified) f.Fail("controller", cert.message);
    p.uncertified_warning = f.Path("controller") + ": " + cert.message +
                            " (running anyway: allow_uncertified is set)";
    spdlog::warn("{}", p.uncertified_warning);
  }
  return p;
}

// The "cluster" section: types here, ranges and the rules between fields in
// OwnershipConfig::Validate() (its messages name "cluster.<field>" and the value).
cluster::OwnershipConfig ParseCluster(JsonFields k, const std::string& server_id) {
  cluster::OwnershipConfig c;
  if (!k.Has("etcd_endpoints")) k.Fail("etcd_endpoints", "required array of etcd URLs is missing");
  const json& e = k.Raw("etcd_endpoints");
  if (!e.is_array()) {
    k.Fail("etcd_endpoints",
           "must be an array of \"http://HOST:PORT\" strings (got " + e.dump().substr(0, 60) + ")");
  }
  for (std::size_t i = 0; i < e.size(); ++i) {
    if (!e[i].is_string()) {
      throw std::invalid_argument(k.Path("etcd_endpoints") + "[" + std::to_string(i) +
                                  "]: must be a string (got " + e[i].dump().substr(0, 60) + ")");
    }
    c.etcd_endpoints.push_back(e[i].get<std::string>());
  }
  c.instance_id = k.String("instance_id", server_id);
  c.key_prefix = k.String("key_prefix", c.key_prefix);
  c.shards = static_cast<int>(k.Integer("shards", c.shards, std::numeric_limits<int>::min(),
                                        std::numeric_limits<int>::max()));
  c.lease_ttl_s = k.Integer("lease_ttl_s", c.lease_ttl_s, std::numeric_limits<std::int64_t>::min(),
                            std::numeric_limits<std::int64_t>::max());
  c.publish_margin_s = k.Number("publish_margin_s", c.publish_margin_s, -1e300, 1e300);
  c.request_timeout_ms =
      static_cast<int>(k.Integer("request_timeout_ms", c.request_timeout_ms,
                                 std::numeric_limits<int>::min(), std::numeric_limits<int>::max()));
  c.poll_interval_ms =
      static_cast<int>(k.Integer("poll_interval_ms", c.poll_interval_ms,
                                 std::numeric_limits<int>::min(), std::numeric_limits<int>::max()));
  k.RejectUnknown();
  c.Validate();
  return c;
}

ServerConfig Parse(const json& j) {
  JsonFields f(j, "");
  ServerConfig c;
  c.server_id = f.RequiredString("server_id");
  if (!proto::is_valid_id(c.server_id)) {
    f.Fail("server_id",
           "must be 1 to 64 characters from [A-Za-z0-9_-] (got " + Quote(c.server_id) + ")");
  }
  c.topic_prefix = f.String("topic_prefix", c.topic_prefix);
  if (!proto::is_valid_prefix(c.topic_prefix)) {
    f.Fail("topic_prefix",
           "must be '/'-separated levels of [A-Za-z0-9_.-] (got " + Quote(c.topic_prefix) + ")");
  }
  {
    JsonFields b = f.Object("broker");
    mqtt::ParseBrokerFields(b, "aemc-server-" + c.server_id, &c.broker);
    b.RejectUnknown();
  }
  c.workers = static_cast<int>(f.Integer("workers", c.workers, 1, 64));
  c.state_rate_hz = f.Number("state_rate_hz", c.state_rate_hz, 0.0, 1000.0);
  c.counters_log_period_s =
      f.Number("counters_log_period_s", c.counters_log_period_s, 0.0, 86400.0);
  c.watch_undeclared_plants = f.Boolean("watch_undeclared_plants", c.watch_undeclared_plants);
  if (f.Has("metrics")) {
    JsonFields m = f.Object("metrics");
    MetricsConfig mc;
    mc.listen = m.RequiredString("listen");
    if (!ParseListenAddress(mc.listen, &mc.address)) {
      m.Fail("listen", std::string(kListenAddressRule) + " (got " + Quote(mc.listen) + ")");
    }
    m.RejectUnknown();
    c.metrics = mc;
  }
  if (f.Has("cluster")) c.cluster = ParseCluster(f.Object("cluster"), c.server_id);
  if (f.Has("checkpoint")) {
    JsonFields k = f.Object("checkpoint");
    CheckpointConfig& ck = c.checkpoint;
    ck.rate_hz = k.Number("rate_hz", ck.rate_hz, 0.0, 100.0);
    ck.expiry_s = k.Number("expiry_s", ck.expiry_s, 1.0, 86400.0);
    ck.wait_s = k.Number("wait_s", ck.wait_s, 0.0, 60.0);
    k.RejectUnknown();
  }
  if (!f.Has("plants")) f.Fail("plants", "required array of plant declarations is missing");
  const json& plants = f.Raw("plants");
  if (!plants.is_array() || plants.empty()) {
    f.Fail("plants", "must be a non-empty array (got " + plants.dump().substr(0, 60) + ")");
  }
  std::set<std::string> ids;
  for (std::size_t i = 0; i < plants.size(); ++i) {
    const std::string path = "plants[" + std::to_string(i) + "]";
    c.plants.push_back(ParsePlant(plants[i], path));
    c.plants.back().source = plants[i].dump();
    if (!ids.insert(c.plants.back().id).second) {
      throw std::invalid_argument(path + ".id: duplicate plant id " + Quote(c.plants.back().id));
    }
  }
  f.RejectUnknown();
  c.restart_fields = j;
  c.restart_fields.erase("plants");
  return c;
}

}  // namespace

std::vector<std::string> RestartOnlyChanges(const ServerConfig& running, const ServerConfig& next) {
  const json empty = json::object();
  const json& a = running.restart_fields.is_object() ? running.restart_fields : empty;
  const json& b = next.restart_fields.is_object() ? next.restart_fields : empty;
  std::set<std::string> keys;
  for (auto it = a.begin(); it != a.end(); ++it) keys.insert(it.key());
  for (auto it = b.begin(); it != b.end(); ++it) keys.insert(it.key());
  std::vector<std::string> changed;
  for (const std::string& k : keys) {
    if (!a.contains(k) || !b.contains(k) || a.at(k) != b.at(k)) changed.push_back(k);
  }
  return changed;
}

ServerConfig ParseServerConfig(const json& j) {
  try {
    return Parse(j);
  } catch (const std::invalid_argument& e) {
    // The root's JsonFields path is empty, so top-level paths start with '.'.
    const std::string what = e.what();
    if (!what.empty() && what.front() == '.') throw std::invalid_argument(what.substr(1));
    throw;
  }
}

ServerConfig LoadServerConfig(const std::string& file) {
  const json j = proto::ReadJsonFile(file);
  try {
    return ParseServerConfig(j);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(file + ": " + e.what());
  }
}

mqtt::ClientOptions MakeClientOptions(const ServerConfig& config) {
  proto::Status offline;
  offline.state = proto::Status::State::kOffline;
  offline.version = Version();
  const proto::Topics topics(config.topic_prefix);
  return mqtt::MakeClientOptions(
      config.broker,
      mqtt::Message{topics.server_status(config.server_id), proto::encode(offline), 1, true, 0});
}

}  // namespace aemc::server
