// The plant side of aemc-plant: the mass or rotary model behind loop::PlantModel, and the
// conversions between the wire messages (proto) and the loop core's typed ones.
#pragma once

#include <cstdint>
#include <limits>
#include <optional>
#include <vector>

#include "aemc/loop/messages.h"
#include "aemc/loop/plant_station.h"
#include "aemc/plant/mass.h"
#include "aemc/plant/rotary.h"
#include "aemc/proto/messages.h"

namespace aemc::plant_app {

/// One of the two plants as the station's model. The mass integrates to each change of the
/// force. The rotary plant is integrated by the loop itself, encoder edge by encoder edge (each
/// edge is a sample), and stopped at every station event, so it is already at the station's
/// time when the station calls: the torque acts from that instant (at an edge: eq. 22).
class PlantModels : public loop::PlantModel {
 public:
  PlantModels(plant::MassPlant* mass, plant::RotaryPlant* rotary) : mass_(mass), rotary_(rotary) {}
  void AdvanceTo(std::int64_t t_us) override {
    if (mass_ != nullptr) mass_->advance_to(t_us);
  }
  void SetInput(const std::vector<double>& u) override {
    if (mass_ != nullptr) mass_->set_force(u[0]);
    if (rotary_ != nullptr) rotary_->set_torque(u[0]);
  }

 private:
  plant::MassPlant* mass_;
  plant::RotaryPlant* rotary_;
};

/// A decoded command (sizes already checked against the limits by the codec).
inline loop::Command ToLoop(const proto::Cmd& c) {
  loop::Command out;
  out.seq = c.seq;
  out.in_reply_to = c.in_reply_to;
  out.t_us = c.t_us;
  out.apply_at_us = c.apply_at_us;
  const auto nu = static_cast<Eigen::Index>(c.u.size());
  out.u = Eigen::Map<const control::VecU>(c.u.data(), nu);
  out.valid_us = c.valid_us;
  if (c.horizon) {
    out.horizon_dt_us = c.horizon->dt_us;
    out.horizon.resize(nu, static_cast<Eigen::Index>(c.horizon->u.size()));
    for (std::size_t k = 0; k < c.horizon->u.size(); ++k) {
      const std::vector<double>& col = c.horizon->u[k];
      // A size other than nu cannot pass the codec; if it did, NaN makes the buffer reject it.
      if (static_cast<Eigen::Index>(col.size()) == nu) {
        out.horizon.col(static_cast<Eigen::Index>(k)) =
            Eigen::Map<const control::VecU>(col.data(), nu);
      } else {
        out.horizon.col(static_cast<Eigen::Index>(k)).setConstant(
            std::numeric_limits<double>::quiet_NaN());
      }
    }
  }
  return out;
}

/// The wire form of a station measurement: the raw counter as the only stamp when it has one.
inline proto::Meas ToProto(const loop::Measurement& m) {
  proto::Meas out;
  out.seq = m.seq;
  if (m.has_ticks) {
    out.ticks = static_cast<std::uint32_t>(m.ticks);
  } else {
    out.t_us = m.t_us;
  }
  out.y.assign(m.y.data(), m.y.data() + m.y.size());
  out.ch = static_cast<std::uint32_t>(m.channel);
  if (m.has_applied) out.applied = proto::Applied{m.applied.seq, m.applied.t_us};
  return out;
}

}  // namespace aemc::plant_app
