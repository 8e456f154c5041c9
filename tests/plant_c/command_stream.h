// Random command streams for the agreement tests of the C API (plant_c_agreement_test) and of
// the C99 microcontroller core (tests/mcu): commands as protocol v1 payloads (valid, stale by
// seq, duplicated, late, expired, on arrival, with horizons up to one entry longer than kept,
// the wrong size now and then, truncated), reads of the command in force, samples and plant
// clock steps, at times that now and then go back (times before the latest act at the latest).
#pragma once

#include <algorithm>
#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "aemc/proto/codec.h"
#include "plant_c_driver.h"

namespace aemc {

struct StreamShape {
  std::size_t nu = 1, ny = 1, max_horizon = 4;
  std::int64_t offset_us = 1'000'000;  ///< plant clock - host time at the start
};

// The events of one random stream; payloads are kept alive in `payloads`.
struct Stream {
  std::vector<std::string> payloads;
  std::vector<drive_event> events;
};

inline Stream MakeStream(const StreamShape& c, std::uint64_t seed, std::size_t n) {
  std::mt19937_64 rng(seed);
  auto uniform = [&](std::int64_t lo, std::int64_t hi) {
    return std::uniform_int_distribution<std::int64_t>(lo, hi)(rng);
  };
  std::normal_distribution<double> value(0.0, 2.0);
  Stream s;
  s.payloads.reserve(n);
  std::int64_t t = 0, offset = c.offset_us;
  std::uint64_t seq = 0;
  for (std::size_t i = 0; i < n; ++i) {
    t += uniform(-300, 2500);  // times before the latest act at the latest
    if (t < 0) t = 0;
    drive_event e{};
    e.t_us = t;
    const std::int64_t kind = uniform(0, 99);
    if (kind < 40) {
      proto::Cmd cmd;
      const std::int64_t how = uniform(0, 99);
      seq = how < 8 ? seq : (how < 12 && seq > 2 ? seq - 2 : seq + 1);  // stale ones too
      cmd.seq = seq;
      cmd.in_reply_to = seq;
      cmd.t_us = t;
      cmd.apply_at_us =
          uniform(0, 3) == 0 ? 0 : std::max<std::int64_t>(1, t + offset + uniform(-4000, 8000));
      const std::size_t nu = uniform(0, 30) == 0 ? c.nu + 1 : c.nu;  // wrong size now and then
      for (std::size_t k = 0; k < nu; ++k) cmd.u.push_back(value(rng));
      if (uniform(0, 1) == 0) {
        proto::Horizon h;
        h.dt_us = uniform(300, 3000);
        const auto len =
            static_cast<std::size_t>(uniform(1, static_cast<std::int64_t>(c.max_horizon) + 1));
        h.u.assign(len, std::vector<double>(nu));
        for (auto& col : h.u) {
          for (double& x : col) x = value(rng);
        }
        cmd.horizon = h;
      }
      cmd.valid_us = uniform(0, 40) == 0 ? 0 : uniform(1, 12000);
      std::string p = proto::encode(cmd);
      if (uniform(0, 25) == 0) p.resize(p.size() / 2);  // malformed
      s.payloads.push_back(std::move(p));
      e.kind = DRIVE_COMMAND_PAYLOAD;
      e.payload = s.payloads.back().data();
      e.len = s.payloads.back().size();
    } else if (kind < 70) {
      e.kind = DRIVE_U_NOW;
    } else if (kind < 97) {
      e.kind = DRIVE_SAMPLE;
      for (std::size_t k = 0; k < c.ny; ++k) e.y[k] = value(rng);
    } else {
      e.kind = DRIVE_STEP_CLOCK;
      e.t_us = uniform(-3000, 5000);
      offset += e.t_us;
    }
    s.events.push_back(e);
  }
  return s;
}

}  // namespace aemc
