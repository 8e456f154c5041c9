// Conversions between the wire messages (proto::Meas, proto::Cmd) and the loop core's typed
// ones (loop::Measurement, loop::Command): one home for both directions, used by the daemon's
// session, aemc-plant, aemc-load and the tests. No allocation when the target's vectors already
// hold the sizes (they keep their capacity).
#pragma once

#include "aemc/loop/messages.h"
#include "aemc/loop/server_loop.h"
#include "aemc/proto/messages.h"

namespace aemc::proto {

/// A decoded measurement into the loop's form. @pre m.y.size() <= control::kMaxOutputs (the
/// codec's Limits::ny). The stamp is `ticks` when given, else `t_us`.
void ToLoop(const Meas& m, loop::Measurement* out);
/// A decoded command into the loop's form. @pre sizes <= control::kMaxInputs and
/// control::kMaxHorizon (the codec's Limits). A horizon entry whose size is not that of `u`
/// cannot pass the codec; if it did, it becomes NaN, which the plant's buffer rejects.
void ToLoop(const Cmd& c, loop::Command* out);
/// A loop measurement for the wire: the raw counter as the only stamp when it has one.
void ToWire(const loop::Measurement& m, Meas* out);
/// A loop command for the wire (no horizon when it has no columns). The horizon entries keep
/// their storage from command to command; `spare` (optional) keeps it while commands come
/// without a horizon, so switching never allocates either.
void ToWire(const loop::Command& c, Cmd* out, Horizon* spare = nullptr);

/// A loop checkpoint for the wire (`t_us`: the publish time, server clock).
void ToWire(const loop::LoopCheckpoint& c, std::int64_t t_us, Checkpoint* out);
/// A decoded checkpoint into the loop's form. @pre the codec's bounds (kCheckpointMaxStates,
/// Limits::nu <= control::kMaxInputs, max_horizon <= control::kMaxHorizon). Sizes against the
/// plant's configuration are the loop's to check (ServerLoop::Restore).
void ToLoop(const Checkpoint& c, loop::LoopCheckpoint* out);

inline loop::Command ToLoop(const Cmd& c) {
  loop::Command out;
  ToLoop(c, &out);
  return out;
}
inline Meas ToWire(const loop::Measurement& m) {
  Meas out;
  ToWire(m, &out);
  return out;
}

}  // namespace aemc::proto
