// A protocol v1 command payload for the plant-side tests (SDK, aemc-plant, its integration test).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <utility>

#include "aemc/proto/codec.h"

namespace aemc::plant_app::testing {

/// One-input command `seq` (in reply to measurement 1, sent at server time 123 us) applying u at
/// apply_at_us (0: on arrival), valid for valid_us, with an optional horizon.
inline std::string Cmd(std::uint64_t seq, std::int64_t apply_at_us, double u, std::int64_t valid_us,
                       std::optional<proto::Horizon> horizon = std::nullopt) {
  proto::Cmd c;
  c.seq = seq;
  c.in_reply_to = 1;
  c.t_us = 123;
  c.apply_at_us = apply_at_us;
  c.u = {u};
  c.valid_us = valid_us;
  c.horizon = std::move(horizon);
  return proto::encode(c);
}

}  // namespace aemc::plant_app::testing
