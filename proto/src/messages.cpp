// Member-wise equality of the protocol messages (round-trip checks in tests and the fuzzer).
#include "aemc/proto/messages.h"

#include <algorithm>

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

bool operator==(const Checkpoint& a, const Checkpoint& b) {
  const auto entry = [](const Checkpoint::Entry& x, const Checkpoint::Entry& y) {
    return x.t_us == y.t_us && x.ch == y.ch && x.y == y.y && x.x == y.x && x.p == y.p &&
           x.e == y.e && x.e_ch == y.e_ch && x.T_s == y.T_s;
  };
  const auto cmd = [](const Checkpoint::Command& x, const Checkpoint::Command& y) {
    return x.seq == y.seq && x.ref_us == y.ref_us && x.effect_us == y.effect_us && x.u == y.u &&
           x.horizon == y.horizon && x.valid_us == y.valid_us && x.on_arrival == y.on_arrival &&
           x.state == y.state;
  };
  const Checkpoint::Reference& r = a.ref;
  const Checkpoint::Reference& q = b.ref;
  const bool ref = r.t0_us == q.t0_us && r.p == q.p && r.v == q.v && r.a == q.a && r.dt == q.dt &&
                   r.acc == q.acc && r.target == q.target && r.mode == q.mode &&
                   r.v_max == q.v_max && r.a_max == q.a_max;
  const bool delay = a.delay.has_value() == b.delay.has_value() &&
                     (!a.delay || (a.delay->offset_us == b.delay->offset_us &&
                                   a.delay->uplink_us == b.delay->uplink_us &&
                                   a.delay->loop_us == b.delay->loop_us));
  return a.t_us == b.t_us && a.seq == b.seq && a.meas_seq == b.meas_seq &&
         a.shift_us == b.shift_us && a.T_s == b.T_s && ref && delay &&
         std::equal(a.hist.begin(), a.hist.end(), b.hist.begin(), b.hist.end(), entry) &&
         std::equal(a.cmds.begin(), a.cmds.end(), b.cmds.begin(), b.cmds.end(), cmd);
}

}  // namespace aemc::proto
