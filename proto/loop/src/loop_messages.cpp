// proto <-> loop message conversions.
#include "aemc/proto/loop_messages.h"

#include <algorithm>
#include <limits>

#include "aemc/control/history.h"
#include "aemc/proto/codec.h"

namespace aemc::proto {

static_assert(Limits{}.max_horizon <= static_cast<std::size_t>(control::kMaxHorizon),
              "the codec's default horizon limit must fit the loop core's command");
static_assert(kMaxTargetAxes == static_cast<std::size_t>(control::kMaxInputs),
              "a target carries one reference per input");

void ToLoop(const Meas& m, loop::Measurement* out) {
  out->seq = m.seq;
  out->has_ticks = m.ticks.has_value();
  out->ticks = m.ticks.value_or(0);
  out->t_us = m.t_us.value_or(0);
  out->channel = static_cast<int>(m.ch);
  out->y = Eigen::Map<const control::VecY>(m.y.data(), static_cast<Eigen::Index>(m.y.size()));
  out->has_applied = m.applied.has_value();
  out->applied = m.applied ? loop::Applied{m.applied->seq, m.applied->t_us} : loop::Applied{};
}

void ToLoop(const Cmd& c, loop::Command* out) {
  out->seq = c.seq;
  out->in_reply_to = c.in_reply_to;
  out->t_us = c.t_us;
  out->apply_at_us = c.apply_at_us;
  const auto nu = static_cast<Eigen::Index>(c.u.size());
  out->u = Eigen::Map<const control::VecU>(c.u.data(), nu);
  out->valid_us = c.valid_us;
  out->horizon_dt_us = c.horizon ? c.horizon->dt_us : 0;
  const std::size_t entries = c.horizon ? c.horizon->u.size() : 0;
  if (entries > static_cast<std::size_t>(control::kMaxHorizon)) {
    // Beyond the fixed capacity (a codec with a wider Limits::max_horizon): one NaN entry,
    // which the plant's buffer rejects, instead of writing past the matrix.
    out->horizon.resize(nu, 1);
    out->horizon.setConstant(std::numeric_limits<double>::quiet_NaN());
    return;
  }
  out->horizon.resize(nu, static_cast<Eigen::Index>(entries));
  for (Eigen::Index k = 0; k < out->horizon.cols(); ++k) {
    const std::vector<double>& col = c.horizon->u[static_cast<std::size_t>(k)];
    if (static_cast<Eigen::Index>(col.size()) == nu) {
      out->horizon.col(k) = Eigen::Map<const control::VecU>(col.data(), nu);
    } else {
      out->horizon.col(k).setConstant(std::numeric_limits<double>::quiet_NaN());
    }
  }
}

void ToWire(const loop::Measurement& m, Meas* out) {
  out->seq = m.seq;
  if (m.has_ticks) {
    out->ticks = static_cast<std::uint32_t>(m.ticks);
    out->t_us.reset();
  } else {
    out->t_us = m.t_us;
    out->ticks.reset();
  }
  out->y.assign(m.y.data(), m.y.data() + m.y.size());
  out->ch = static_cast<std::uint32_t>(m.channel);
  if (m.has_applied) {
    out->applied = Applied{m.applied.seq, m.applied.t_us};
  } else {
    out->applied.reset();
  }
}

void ToWire(const loop::Command& c, Cmd* out, Horizon* spare) {
  out->seq = c.seq;
  out->in_reply_to = c.in_reply_to;
  out->t_us = c.t_us;
  out->apply_at_us = c.apply_at_us;
  out->u.assign(c.u.data(), c.u.data() + c.u.size());
  out->valid_us = c.valid_us;
  if (c.horizon.cols() == 0) {
    if (out->horizon && spare != nullptr) *spare = std::move(*out->horizon);
    out->horizon.reset();
    return;
  }
  if (!out->horizon) {
    if (spare != nullptr) {
      out->horizon.emplace(std::move(*spare));
    } else {
      out->horizon.emplace();
    }
  }
  // resize() only creates or destroys entries when the horizon's length changes.
  Horizon& h = *out->horizon;
  h.dt_us = c.horizon_dt_us;
  h.u.resize(static_cast<std::size_t>(c.horizon.cols()));
  for (Eigen::Index k = 0; k < c.horizon.cols(); ++k) {
    h.u[static_cast<std::size_t>(k)].assign(c.horizon.col(k).data(),
                                            c.horizon.col(k).data() + c.horizon.rows());
  }
}

static_assert(kCheckpointMaxStates <= static_cast<std::size_t>(control::kMaxStates),
              "a checkpoint's estimate must fit the loop core's state");
static_assert(kCheckpointMaxHistory == control::kCheckpointHistory,
              "the checkpoint carries the history entries the unit snapshots");

void ToWire(const loop::LoopCheckpoint& c, std::int64_t t_us, Checkpoint* out) {
  out->t_us = t_us;
  out->seq = c.next_seq;
  out->meas_seq = c.meas_seq;
  out->shift_us = c.shift_us;
  out->T_s = c.unit.last_T_s;
  out->hist.clear();
  for (const control::HistoryEntry& h : c.unit.history) {
    Checkpoint::Entry e;
    e.t_us = h.t_us;
    e.ch = static_cast<std::uint32_t>(h.channel);
    e.y = h.y;
    e.x.assign(h.state.x.data(), h.state.x.data() + h.state.x.size());
    e.p = h.state.p;
    e.e = h.state.e;
    e.e_ch = static_cast<std::uint32_t>(h.state.e_channel);
    e.T_s = h.T_s;
    out->hist.push_back(std::move(e));
  }
  const control::ReferenceGenerator::PlanState& r = c.unit.reference;
  out->ref.t0_us = r.t0_us;
  out->ref.p = r.start.p;
  out->ref.v = r.start.v;
  out->ref.a = r.start.a;
  out->ref.dt.assign(r.seg_dt, r.seg_dt + 3);
  out->ref.acc.assign(r.seg_a, r.seg_a + 3);
  out->ref.target = r.target;
  out->ref.mode =
      r.mode == control::TargetMode::kVelocity ? Target::Mode::kVelocity : Target::Mode::kPosition;
  out->ref.v_max = r.limits.v_max;
  out->ref.a_max = r.limits.a_max;
  out->cmds.clear();
  for (const control::CommandEntry& e : c.unit.commands) {
    Checkpoint::Command k;
    k.seq = e.seq;
    k.ref_us = e.ref_us;
    k.effect_us = e.effect_us;
    k.u.assign(e.u.data(), e.u.data() + e.u.size());
    if (e.horizon.cols() > 0) {
      Horizon h;
      h.dt_us = e.horizon_dt_us;
      for (Eigen::Index j = 0; j < e.horizon.cols(); ++j) {
        h.u.emplace_back(e.horizon.col(j).data(), e.horizon.col(j).data() + e.horizon.rows());
      }
      k.horizon = std::move(h);
    }
    k.valid_us = e.valid_us;
    k.on_arrival = e.on_arrival;
    k.state = static_cast<Checkpoint::Command::State>(static_cast<int>(e.state));
    out->cmds.push_back(std::move(k));
  }
  out->delay.reset();
  if (c.delay_known) {
    out->delay = Checkpoint::Delay{c.offset_down_us, c.uplink_min_us, c.loop_delay_us};
  }
}

void ToLoop(const Checkpoint& c, loop::LoopCheckpoint* out) {
  out->next_seq = c.seq;
  out->meas_seq = c.meas_seq;
  out->shift_us = c.shift_us;
  out->unit.last_T_s = c.T_s;
  out->unit.history.clear();
  for (const Checkpoint::Entry& e : c.hist) {
    control::HistoryEntry h;
    h.t_us = e.t_us;
    h.channel = static_cast<int>(e.ch);
    h.y = e.y;
    h.state.x = Eigen::Map<const control::VecX>(e.x.data(), static_cast<Eigen::Index>(e.x.size()));
    h.state.p = e.p;
    h.state.e = e.e;
    h.state.e_channel = static_cast<int>(e.e_ch);
    h.T_s = e.T_s;
    out->unit.history.push_back(h);
  }
  control::ReferenceGenerator::PlanState& r = out->unit.reference;
  r.t0_us = c.ref.t0_us;
  r.start = control::ReferenceSample{c.ref.p, c.ref.v, c.ref.a};
  for (std::size_t i = 0; i < 3; ++i) {
    r.seg_dt[i] = i < c.ref.dt.size() ? c.ref.dt[i] : 0.0;
    r.seg_a[i] = i < c.ref.acc.size() ? c.ref.acc[i] : 0.0;
  }
  r.target = c.ref.target;
  r.mode = c.ref.mode == Target::Mode::kVelocity ? control::TargetMode::kVelocity
                                                 : control::TargetMode::kPosition;
  r.limits = control::ReferenceLimits{c.ref.v_max, c.ref.a_max};
  out->unit.commands.clear();
  for (const Checkpoint::Command& k : c.cmds) {
    control::CommandEntry e;
    e.seq = k.seq;
    e.ref_us = k.ref_us;
    e.effect_us = k.effect_us;
    e.u = Eigen::Map<const control::VecU>(k.u.data(), static_cast<Eigen::Index>(k.u.size()));
    const auto nu = static_cast<Eigen::Index>(k.u.size());
    const auto cols = k.horizon ? static_cast<Eigen::Index>(k.horizon->u.size()) : 0;
    e.horizon.resize(nu, std::min<Eigen::Index>(cols, control::kMaxHorizon));
    for (Eigen::Index j = 0; j < e.horizon.cols(); ++j) {
      const std::vector<double>& col = k.horizon->u[static_cast<std::size_t>(j)];
      for (Eigen::Index i = 0; i < nu; ++i) {
        // A column of another size cannot pass the codec; if one did, NaN, which Restore refuses.
        e.horizon(i, j) = static_cast<std::size_t>(i) < col.size()
                              ? col[static_cast<std::size_t>(i)]
                              : std::numeric_limits<double>::quiet_NaN();
      }
    }
    e.horizon_dt_us = k.horizon ? k.horizon->dt_us : 0;
    e.valid_us = k.valid_us;
    e.on_arrival = k.on_arrival;
    e.state = static_cast<control::CommandEntry::State>(static_cast<int>(k.state));
    out->unit.commands.push_back(e);
  }
  out->delay_known = c.delay.has_value();
  out->offset_down_us = c.delay ? c.delay->offset_us : 0;
  out->uplink_min_us = c.delay ? c.delay->uplink_us : 0;
  out->loop_delay_us = c.delay ? c.delay->loop_us : 0;
}

}  // namespace aemc::proto
