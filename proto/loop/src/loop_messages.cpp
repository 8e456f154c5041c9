// proto <-> loop message conversions.
#include "aemc/proto/loop_messages.h"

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

}  // namespace aemc::proto
