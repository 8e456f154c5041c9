// The C API over loop::PlantStation and the protocol v1 codec: checks every argument, then calls
// the C++ station; no exception leaves a function (each body runs inside Guard()).
#include "aemc/plant_c.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <exception>
#include <memory>
#include <new>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "aemc/control/history.h"
#include "aemc/control/types.h"
#include "aemc/loop/plant_station.h"
#include "aemc/plant/json_config.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/controller_config.h"
#include "aemc/proto/loop_messages.h"

using aemc::loop::PlantStation;

struct aemc_station {
  aemc::loop::StationConfig config;
  std::size_t ny = 1;
  aemc::proto::Limits limits;
  std::optional<PlantStation> station;
  // Reused between calls, so the per-message path allocates only what the codec does.
  aemc::loop::Command command;
  aemc::proto::Meas meas;
  std::string payload;
  std::string last_error;
  std::uint64_t decode_rejected = 0;
  std::uint64_t bad_calls = 0;
  std::uint64_t samples = 0;
};

namespace {

thread_local std::string t_last_error;

// Largest plant clock offset accepted (|offset|): 2^52 us (~143 years), as aemc-plant's config.
constexpr std::int64_t kMaxOffsetUs = INT64_C(1) << 52;
// Host times accepted (|t_us|): 2^62 us, so host time + offset never overflows.
constexpr std::int64_t kMaxTimeUs = INT64_C(1) << 62;
// The canonical meas payload with every integer at its widest and y empty: each y value adds at
// most 24 characters ("-2.2250738585072014e-308") and a comma.
constexpr char kWidestMeas[] =
    "{\"applied\":{\"seq\":18446744073709551615,\"t_us\":-9223372036854775808},\"ch\":15,"
    "\"seq\":18446744073709551615,\"t_us\":-9223372036854775808,\"v\":1,\"y\":[]}";
constexpr std::size_t kPerY = 25;

aemc_status Fail(aemc_station* s, aemc_status status, const std::string& message) {
  t_last_error = message;
  if (s != nullptr) {
    s->last_error = message;
    if (status == AEMC_ERR_DECODE) {
      ++s->decode_rejected;
    } else {
      ++s->bad_calls;
    }
  }
  return status;
}

aemc_status CheckTime(aemc_station* s, const char* field, std::int64_t t_us) {
  if (t_us >= -kMaxTimeUs && t_us <= kMaxTimeUs) return AEMC_OK;
  return Fail(s, AEMC_ERR_INVALID_ARG,
              std::string(field) + " = " + std::to_string(t_us) +
                  " is outside the allowed range [-2^62, 2^62]");
}

// Runs `body`, turning any exception into AEMC_ERR_INTERNAL (or `on_invalid` for
// std::invalid_argument, the set-up errors that name a field).
template <typename Body>
aemc_status Guard(aemc_station* s, aemc_status on_invalid, Body body) noexcept {
  try {
    return body();
  } catch (const std::invalid_argument& e) {
    return Fail(s, on_invalid, e.what());
  } catch (const std::bad_alloc&) {
    return Fail(s, AEMC_ERR_INTERNAL, "out of memory");
  } catch (const std::exception& e) {
    return Fail(s, AEMC_ERR_INTERNAL, std::string("internal error: ") + e.what());
  } catch (...) {
    return Fail(s, AEMC_ERR_INTERNAL, "internal error");
  }
}

void RequireRange(const char* field, std::size_t value, std::size_t lo, std::size_t hi) {
  if (value < lo || value > hi) {
    throw std::invalid_argument(std::string(field) + " = " + std::to_string(value) +
                                " is outside the allowed range [" + std::to_string(lo) + ", " +
                                std::to_string(hi) + "]");
  }
}

// The sizes the loop core's fixed-capacity messages hold, and what the codec needs.
void CheckStation(const aemc::plant::CommandBufferConfig& b, std::size_t ny, std::int64_t offset_us,
                  std::size_t max_payload_bytes) {
  b.validate("command_buffer");
  RequireRange("command_buffer.nu", b.nu, 1, aemc::control::kMaxInputs);
  RequireRange("command_buffer.max_horizon", b.max_horizon, 0, aemc::control::kMaxHorizon);
  RequireRange("ny", ny, 1, aemc::control::kMaxOutputs);
  RequireRange("max_payload_bytes", max_payload_bytes, 1, 1 << 20);
  if (offset_us < -kMaxOffsetUs || offset_us > kMaxOffsetUs) {
    throw std::invalid_argument("plant_clock_offset_us = " + std::to_string(offset_us) +
                                " is outside the allowed range [-2^52, 2^52]");
  }
}

aemc_station* Make(const aemc::plant::CommandBufferConfig& b, std::size_t ny,
                   std::int64_t offset_us, std::size_t max_payload_bytes) {
  CheckStation(b, ny, offset_us, max_payload_bytes);
  auto s = std::make_unique<aemc_station>();
  s->config.buffer = b;
  s->config.clock_offset_us = offset_us;
  s->ny = ny;
  s->limits.nu = b.nu;
  s->limits.ny = ny;
  s->limits.max_horizon = std::max<std::size_t>(1, b.max_horizon);
  s->limits.max_payload_bytes = max_payload_bytes;
  s->station.emplace(s->config, nullptr);
  s->meas.y.reserve(ny);
  s->payload.reserve(aemc_meas_payload_max(ny));
  return s.release();
}

aemc_status Sample(aemc_station* s, std::int64_t t_us, const std::uint32_t* ticks, const double* y,
                   std::size_t ny, unsigned channel, char* buf, std::size_t buf_size,
                   std::size_t* len) {
  if (s == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "station is NULL");
  if (const aemc_status e = CheckTime(s, "t_us", t_us); e != AEMC_OK) return e;
  if (y == nullptr || buf == nullptr) {
    return Fail(s, AEMC_ERR_NULL, y == nullptr ? "y is NULL" : "buf is NULL");
  }
  if (ny != s->ny) {
    return Fail(
        s, AEMC_ERR_SIZE,
        "y has " + std::to_string(ny) + " values, the station's ny is " + std::to_string(s->ny));
  }
  for (std::size_t i = 0; i < ny; ++i) {
    if (!std::isfinite(y[i])) {
      return Fail(s, AEMC_ERR_INVALID_ARG,
                  "y[" + std::to_string(i) + "] = " + std::to_string(y[i]) + " is not finite");
    }
  }
  if (channel > 15) {
    return Fail(s, AEMC_ERR_INVALID_ARG,
                "channel = " + std::to_string(channel) + " is outside the allowed range [0, 15]");
  }
  const std::size_t need = aemc_meas_payload_max(ny);
  if (buf_size < need) {
    if (len != nullptr) *len = need;
    return Fail(s, AEMC_ERR_BUFFER,
                "buf_size = " + std::to_string(buf_size) + " is below aemc_meas_payload_max(" +
                    std::to_string(ny) + ") = " + std::to_string(need));
  }
  PlantStation& st = *s->station;
  const std::int64_t at = st.now_us() == INT64_MIN ? t_us : std::max(t_us, st.now_us());
  if (ticks == nullptr && st.PlantClock(at) < 0) {
    return Fail(s, AEMC_ERR_INVALID_ARG,
                "t_us = " + std::to_string(t_us) + " gives the stamp " +
                    std::to_string(st.PlantClock(at)) +
                    " us on the plant clock, which must be >= 0");
  }
  const aemc::control::VecY yv =
      Eigen::Map<const aemc::control::VecY>(y, static_cast<Eigen::Index>(ny));
  const int ch = static_cast<int>(channel);
  const aemc::loop::Measurement m =
      ticks ? st.SampleTicks(t_us, *ticks, yv, ch) : st.Sample(t_us, yv, ch);
  aemc::proto::ToWire(m, &s->meas);
  s->payload = aemc::proto::encode(s->meas);
  std::memcpy(buf, s->payload.data(), s->payload.size());
  buf[s->payload.size()] = '\0';
  if (len != nullptr) *len = s->payload.size();
  ++s->samples;
  return AEMC_OK;
}

}  // namespace

extern "C" {

const char* aemc_status_name(int status) {
  switch (status) {
    case AEMC_OK:
      return "ok";
    case AEMC_ERR_NULL:
      return "null";
    case AEMC_ERR_CONFIG:
      return "config";
    case AEMC_ERR_DECODE:
      return "decode";
    case AEMC_ERR_SIZE:
      return "size";
    case AEMC_ERR_BUFFER:
      return "buffer";
    case AEMC_ERR_INVALID_ARG:
      return "invalid_arg";
    case AEMC_ERR_INTERNAL:
      return "internal";
    default:
      return "unknown";
  }
}

const char* aemc_submit_result_name(int result) {
  if (result < AEMC_SUBMIT_ACCEPTED || result > AEMC_SUBMIT_EXPIRED) return "unknown";
  return aemc::plant::to_string(static_cast<aemc::plant::SubmitResult>(result));
}

const char* aemc_last_error(void) { return t_last_error.c_str(); }

int aemc_api_version(void) { return AEMC_C_API_VERSION; }

void aemc_station_config_init(aemc_station_config* config) {
  if (config == nullptr) return;
  const aemc::plant::CommandBufferConfig b;
  config->nu = b.nu;
  config->ny = 1;
  config->max_horizon = b.max_horizon;
  config->max_pending = b.max_pending;
  config->safe_u = nullptr;
  config->end_of_horizon = static_cast<int>(b.end_of_horizon);
  config->ramp_us = b.ramp_us;
  config->plant_clock_offset_us = 0;
  config->max_payload_bytes = aemc::proto::Limits{}.max_payload_bytes;
}

aemc_status aemc_station_create(const aemc_station_config* config, aemc_station** out) {
  if (out == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "out is NULL");
  *out = nullptr;
  if (config == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "config is NULL");
  return Guard(nullptr, AEMC_ERR_CONFIG, [&] {
    aemc::plant::CommandBufferConfig b;
    b.nu = config->nu;
    b.max_horizon = config->max_horizon;
    b.max_pending = config->max_pending;
    // nu is checked before safe_u is read, so a wrong nu never reads past the caller's array.
    RequireRange("command_buffer.nu", b.nu, 1, aemc::control::kMaxInputs);
    if (config->safe_u != nullptr) b.safe_u.assign(config->safe_u, config->safe_u + b.nu);
    if (config->end_of_horizon < AEMC_EOH_HOLD || config->end_of_horizon > AEMC_EOH_SAFE) {
      throw std::invalid_argument(
          "command_buffer.end_of_horizon = " + std::to_string(config->end_of_horizon) +
          " must be AEMC_EOH_HOLD, AEMC_EOH_RAMP or AEMC_EOH_SAFE");
    }
    b.end_of_horizon = static_cast<aemc::plant::EndOfHorizon>(config->end_of_horizon);
    b.ramp_us = config->ramp_us;
    *out = Make(b, config->ny, config->plant_clock_offset_us, config->max_payload_bytes);
    return AEMC_OK;
  });
}

aemc_status aemc_station_create_json(const char* json, size_t len, aemc_station** out) {
  if (out == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "out is NULL");
  *out = nullptr;
  if (json == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "json is NULL");
  return Guard(nullptr, AEMC_ERR_CONFIG, [&] {
    nlohmann::json j;
    try {
      j = nlohmann::json::parse(json, json + len);
    } catch (const nlohmann::json::parse_error& e) {
      throw std::invalid_argument(std::string("station config: not JSON: ") + e.what());
    }
    aemc::proto::JsonFields f(j, "station");
    aemc::plant::CommandBufferConfig b;
    if (f.Has("command_buffer")) {
      b = aemc::plant::command_buffer_config_from_json(f.Raw("command_buffer"),
                                                       "station.command_buffer");
    }
    const auto ny = static_cast<std::size_t>(
        f.Integer("ny", 1, 1, static_cast<std::int64_t>(aemc::control::kMaxOutputs)));
    const std::int64_t offset = f.Integer("plant_clock_offset_us", 0, -kMaxOffsetUs, kMaxOffsetUs);
    const auto max_payload = static_cast<std::size_t>(
        f.Integer("max_payload_bytes",
                  static_cast<std::int64_t>(aemc::proto::Limits{}.max_payload_bytes), 1, 1 << 20));
    f.RejectUnknown();
    try {
      *out = Make(b, ny, offset, max_payload);
      return AEMC_OK;
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument(std::string("station.") + e.what());
    }
  });
}

void aemc_station_destroy(aemc_station* station) { delete station; }

const char* aemc_station_last_error(const aemc_station* station) {
  return station == nullptr ? "" : station->last_error.c_str();
}

aemc_status aemc_station_sizes(const aemc_station* station, size_t* nu, size_t* ny) {
  if (station == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "station is NULL");
  if (nu == nullptr || ny == nullptr) {
    return Fail(const_cast<aemc_station*>(station), AEMC_ERR_NULL,
                nu == nullptr ? "nu is NULL" : "ny is NULL");
  }
  *nu = station->config.buffer.nu;
  *ny = station->ny;
  return AEMC_OK;
}

aemc_status aemc_station_on_command(aemc_station* station, const char* payload, size_t len,
                                    int64_t t_us, aemc_submit_result* result) {
  if (station == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "station is NULL");
  if (payload == nullptr && len > 0) return Fail(station, AEMC_ERR_NULL, "payload is NULL");
  if (const aemc_status e = CheckTime(station, "t_us", t_us); e != AEMC_OK) return e;
  const PlantStation& st = *station->station;
  const std::int64_t at = st.now_us() == INT64_MIN ? t_us : std::max(t_us, st.now_us());
  if (st.PlantClock(at) < 0) {
    return Fail(station, AEMC_ERR_INVALID_ARG,
                "t_us = " + std::to_string(t_us) + " is " + std::to_string(st.PlantClock(at)) +
                    " us on the plant clock, which must be >= 0");
  }
  return Guard(station, AEMC_ERR_INTERNAL, [&] {
    const std::string_view text(payload == nullptr ? "" : payload, len);
    aemc::proto::DecodeResult<aemc::proto::Cmd> r = aemc::proto::decode_cmd(text, station->limits);
    if (!r.ok()) {
      return Fail(station, AEMC_ERR_DECODE, "cmd rejected: " + aemc::proto::to_string(r.error()));
    }
    aemc::proto::ToLoop(r.value(), &station->command);
    const aemc::plant::SubmitResult res = station->station->OnCommand(station->command, t_us);
    if (result != nullptr) *result = static_cast<aemc_submit_result>(res);
    return AEMC_OK;
  });
}

aemc_status aemc_station_advance(aemc_station* station, int64_t t_us) {
  if (station == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "station is NULL");
  if (const aemc_status e = CheckTime(station, "t_us", t_us); e != AEMC_OK) return e;
  station->station->Advance(t_us);
  return AEMC_OK;
}

aemc_status aemc_station_command(aemc_station* station, int64_t t_us, double* u, size_t nu) {
  if (station == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "station is NULL");
  if (u == nullptr) return Fail(station, AEMC_ERR_NULL, "u is NULL");
  if (const aemc_status e = CheckTime(station, "t_us", t_us); e != AEMC_OK) return e;
  if (nu != station->config.buffer.nu) {
    return Fail(station, AEMC_ERR_SIZE,
                "u has room for " + std::to_string(nu) + " values, the station's nu is " +
                    std::to_string(station->config.buffer.nu));
  }
  station->station->Advance(t_us);
  const std::vector<double>& in_force = station->station->input();
  std::copy(in_force.begin(), in_force.end(), u);
  return AEMC_OK;
}

aemc_status aemc_station_next_event_us(const aemc_station* station, int64_t* t_us) {
  if (station == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "station is NULL");
  if (t_us == nullptr)
    return Fail(const_cast<aemc_station*>(station), AEMC_ERR_NULL, "t_us is NULL");
  *t_us = station->station->NextEventUs();
  return AEMC_OK;
}

aemc_status aemc_station_applied(const aemc_station* station, aemc_applied* out) {
  if (station == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "station is NULL");
  if (out == nullptr) return Fail(const_cast<aemc_station*>(station), AEMC_ERR_NULL, "out is NULL");
  const aemc::plant::AppliedCommand& a = station->station->applied();
  out->has_command = a.has_command ? 1 : 0;
  out->fallback = a.fallback ? 1 : 0;
  out->seq = a.seq;
  out->t_us = a.t_us;
  out->horizon_index = a.horizon_index;
  out->end_step = a.end_step;
  out->since_us = a.since_us;
  return AEMC_OK;
}

aemc_status aemc_station_counters(const aemc_station* station, aemc_counters* out) {
  if (station == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "station is NULL");
  if (out == nullptr) return Fail(const_cast<aemc_station*>(station), AEMC_ERR_NULL, "out is NULL");
  const aemc::plant::CommandBufferCounters& c = station->station->counters();
  out->accepted = c.accepted;
  out->stale = c.stale;
  out->invalid = c.invalid;
  out->expired = c.expired;
  out->superseded = c.superseded;
  out->overflow = c.overflow;
  out->late_applied = c.late_applied;
  out->fallbacks = c.fallbacks;
  out->horizon_steps_used = c.horizon_steps_used;
  out->horizon_ends = c.horizon_ends;
  out->decode_rejected = station->decode_rejected;
  out->bad_calls = station->bad_calls;
  out->samples = station->samples;
  return AEMC_OK;
}

aemc_status aemc_station_next_seq(const aemc_station* station, uint64_t* seq) {
  if (station == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "station is NULL");
  if (seq == nullptr) return Fail(const_cast<aemc_station*>(station), AEMC_ERR_NULL, "seq is NULL");
  *seq = station->station->next_seq();
  return AEMC_OK;
}

size_t aemc_meas_payload_max(size_t ny) { return sizeof kWidestMeas + kPerY * ny; }

aemc_status aemc_station_sample(aemc_station* station, int64_t t_us, const double* y, size_t ny,
                                unsigned channel, char* buf, size_t buf_size, size_t* len) {
  return Guard(station, AEMC_ERR_INTERNAL,
               [&] { return Sample(station, t_us, nullptr, y, ny, channel, buf, buf_size, len); });
}

aemc_status aemc_station_sample_ticks(aemc_station* station, int64_t t_us, uint32_t ticks,
                                      const double* y, size_t ny, unsigned channel, char* buf,
                                      size_t buf_size, size_t* len) {
  return Guard(station, AEMC_ERR_INTERNAL,
               [&] { return Sample(station, t_us, &ticks, y, ny, channel, buf, buf_size, len); });
}

aemc_status aemc_station_step_clock(aemc_station* station, int64_t delta_us) {
  if (station == nullptr) return Fail(nullptr, AEMC_ERR_NULL, "station is NULL");
  const std::int64_t offset = station->config.clock_offset_us;
  if (delta_us < -kMaxOffsetUs || delta_us > kMaxOffsetUs || offset + delta_us < -kMaxOffsetUs ||
      offset + delta_us > kMaxOffsetUs) {
    return Fail(station, AEMC_ERR_INVALID_ARG,
                "delta_us = " + std::to_string(delta_us) + " takes the plant clock offset " +
                    std::to_string(offset) + " outside the allowed range [-2^52, 2^52]");
  }
  // Stamps and echoes on the wire are >= 0: the clock may not step back before 0 at the time
  // reached or at the echoed effect time.
  const PlantStation& st = *station->station;
  const aemc::plant::AppliedCommand& a = st.applied();
  if ((st.now_us() != INT64_MIN && st.PlantClock(st.now_us()) + delta_us < 0) ||
      (a.has_command && a.t_us + delta_us < 0)) {
    return Fail(station, AEMC_ERR_INVALID_ARG,
                "delta_us = " + std::to_string(delta_us) +
                    " steps the plant clock before 0 (stamps and echoes must be >= 0)");
  }
  station->station->StepClock(delta_us);
  station->config.clock_offset_us += delta_us;
  return AEMC_OK;
}

}  // extern "C"
