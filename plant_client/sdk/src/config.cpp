// PlantClientConfig: validation and the JSON form; every error names its field and value.
#include <cmath>
#include <sstream>
#include <stdexcept>

#include "aemc/control/types.h"
#include "aemc/plant/json_config.h"
#include "aemc/plant_sdk/plant_client.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/controller_config.h"
#include "aemc/proto/topics.h"

namespace aemc::plant_sdk {

namespace {

using nlohmann::json;

std::string Quote(const std::string& s) { return json(s).dump(); }

[[noreturn]] void Fail(const std::string& field, const std::string& what) {
  throw std::invalid_argument(field + ": " + what);
}

template <typename T>
std::string Got(const T& v) {
  std::ostringstream os;
  os << " (got " << v << ")";
  return os.str();
}

}  // namespace

void PlantClientConfig::Validate() const {
  if (!proto::is_valid_id(plant_id)) {
    Fail("plant_id", "must be 1 to 64 characters from [A-Za-z0-9_-]" + Got(Quote(plant_id)));
  }
  if (!proto::is_valid_prefix(topic_prefix)) {
    Fail("topic_prefix",
         "must be '/'-separated levels of [A-Za-z0-9_.-]" + Got(Quote(topic_prefix)));
  }
  ValidateBrokerConfig(broker);
  if (!(broker.reconnect_min_s >= mqtt::kMinReconnectS) ||
      !(broker.reconnect_max_s >= broker.reconnect_min_s)) {
    Fail("broker.reconnect_max_s",
         "must be >= broker.reconnect_min_s >= 0.01 s" + Got(broker.reconnect_max_s));
  }
  if (!(broker.connect_wait_s >= 0.0) || !(broker.offline_flush_wait_s >= 0.0)) {
    Fail("broker.connect_wait_s",
         "and broker.offline_flush_wait_s must be >= 0" + Got(broker.connect_wait_s));
  }
  if (ny < 1 || ny > static_cast<std::size_t>(control::kMaxOutputs)) {
    Fail("ny", "must be in [1, " + std::to_string(control::kMaxOutputs) + "]" + Got(ny));
  }
  command_buffer.validate("command_buffer");
  if (command_buffer.nu > static_cast<std::size_t>(control::kMaxInputs)) {
    Fail("command_buffer.nu",
         "must be at most " + std::to_string(control::kMaxInputs) + Got(command_buffer.nu));
  }
  if (command_buffer.max_horizon > proto::Limits{}.max_horizon) {
    Fail("command_buffer.max_horizon",
         "must be at most " + std::to_string(proto::Limits{}.max_horizon) +
             ", the protocol's limit" + Got(command_buffer.max_horizon));
  }
  if (period_us < 100 || period_us > 3'600'000'000) {
    Fail("period_us", "must be in [100, 3600000000] us" + Got(period_us));
  }
  if (overrun_tolerance_us < 0 || overrun_tolerance_us > 10'000'000) {
    Fail("overrun_tolerance_us", "must be in [0, 10000000] us" + Got(overrun_tolerance_us));
  }
  if (plant_clock_offset_us < 0 || plant_clock_offset_us > (INT64_C(1) << 52)) {
    Fail("plant_clock_offset_us", "must be in [0, 2^52] us" + Got(plant_clock_offset_us));
  }
  if (!(reject_log_interval_s >= 0.0) || !(reject_log_interval_s <= 3600.0)) {
    Fail("logging.reject_log_interval_s", "must be in [0, 3600] s" + Got(reject_log_interval_s));
  }
}

PlantClientConfig ParsePlantClientConfig(const json& j) {
  try {
    proto::JsonFields f(j, "");
    PlantClientConfig c;
    c.plant_id = f.String("plant_id", c.plant_id);
    if (!proto::is_valid_id(c.plant_id)) {
      f.Fail("plant_id",
             "must be 1 to 64 characters from [A-Za-z0-9_-] (got " + Quote(c.plant_id) + ")");
    }
    c.topic_prefix = f.String("topic_prefix", c.topic_prefix);
    c.broker = ParseBrokerConfig(f.Object("broker"), "aemc-plant-" + c.plant_id);
    c.ny = static_cast<std::size_t>(f.Integer("ny", 1, 1, control::kMaxOutputs));
    if (f.Has("command_buffer")) {
      c.command_buffer =
          plant::command_buffer_config_from_json(f.Raw("command_buffer"), f.Path("command_buffer"));
    }
    c.period_us = f.Integer("period_us", c.period_us, 100, 3'600'000'000);
    c.overrun_tolerance_us =
        f.Integer("overrun_tolerance_us", c.overrun_tolerance_us, 0, 10'000'000);
    c.plant_clock_offset_us = f.Integer("plant_clock_offset_us", 0, 0, INT64_C(1) << 52);
    {
      proto::JsonFields l = f.Object("logging");
      c.reject_log_interval_s =
          l.Number("reject_log_interval_s", c.reject_log_interval_s, 0.0, 3600.0);
      l.RejectUnknown();
    }
    f.RejectUnknown();
    c.Validate();
    return c;
  } catch (const std::invalid_argument& e) {
    // The root's JsonFields path is empty, so top-level paths start with '.'.
    const std::string what = e.what();
    if (!what.empty() && what.front() == '.') throw std::invalid_argument(what.substr(1));
    throw;
  }
}

PlantClientConfig LoadPlantClientConfig(const std::string& file) {
  const json j = proto::ReadJsonFile(file);
  try {
    return ParsePlantClientConfig(j);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(file + ": " + e.what());
  }
}

}  // namespace aemc::plant_sdk
