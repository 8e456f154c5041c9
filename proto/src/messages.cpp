// Member-wise equality of the protocol messages (round-trip checks in tests and the fuzzer).
#include "aemc/proto/messages.h"

namespace aemc::proto {

bool operator==(const Applied& a, const Applied& b) { return a.seq == b.seq && a.t_us == b.t_us; }

bool operator==(const Meas& a, const Meas& b) {
  return a.seq == b.seq && a.t_us == b.t_us && a.ticks == b.ticks && a.y == b.y && a.ch == b.ch &&
         a.applied == b.applied;
}

bool operator==(const Horizon& a, const Horizon& b) { return a.dt_us == b.dt_us && a.u == b.u; }

bool operator==(const Cmd& a, const Cmd& b) {
  return a.seq == b.seq && a.in_reply_to == b.in_reply_to && a.t_us == b.t_us &&
         a.apply_at_us == b.apply_at_us && a.u == b.u && a.horizon == b.horizon &&
         a.valid_us == b.valid_us;
}

bool operator==(const MotionLimits& a, const MotionLimits& b) {
  return a.v_max == b.v_max && a.a_max == b.a_max;
}

bool operator==(const Target& a, const Target& b) {
  return a.r == b.r && a.r_axes == b.r_axes && a.mode == b.mode && a.limits == b.limits;
}

bool operator==(const State& a, const State& b) {
  return a.t_us == b.t_us && a.plant_t_us == b.plant_t_us && a.x_hat == b.x_hat &&
         a.d_hat == b.d_hat && a.T_s == b.T_s && a.eig_obs == b.eig_obs && a.eig_ctl == b.eig_ctl &&
         a.delay_s == b.delay_s && a.counters == b.counters && a.r_ref == b.r_ref;
}

bool operator==(const Status& a, const Status& b) {
  return a.state == b.state && a.version == b.version && a.plants == b.plants && a.t_us == b.t_us;
}

}  // namespace aemc::proto
