// The plant side of aemc-plant: the mass or rotary model behind loop::PlantModel (the wire
// conversions are aemc/proto/loop_messages.h).
#pragma once

#include <cstdint>
#include <vector>

#include "aemc/loop/messages.h"
#include "aemc/loop/plant_station.h"
#include "aemc/plant/linear.h"
#include "aemc/plant/mass.h"
#include "aemc/plant/rotary.h"

namespace aemc::plant_app {

/// One of the plants as the station's model. The mass and the "matrices" plant integrate to each
/// change of the force. The rotary plant is integrated by aemc-plant's hooks of the SDK core
/// (AdvanceTo), encoder edge by encoder edge (each edge is a sample), and stopped at every station
/// event, so it is already at the station's time when the station calls: the torque acts from that
/// instant (at an edge: eq. 22).
class PlantModels : public loop::PlantModel {
 public:
  PlantModels(plant::MassPlant* mass, plant::RotaryPlant* rotary,
              plant::LinearPlant* linear = nullptr)
      : mass_(mass), rotary_(rotary), linear_(linear) {}
  void AdvanceTo(std::int64_t t_us) override {
    if (mass_ != nullptr) mass_->advance_to(t_us);
    if (linear_ != nullptr) linear_->advance_to(t_us);
  }
  void SetInput(const std::vector<double>& u) override {
    if (mass_ != nullptr) mass_->set_force(u[0]);
    if (rotary_ != nullptr) rotary_->set_torque(u[0]);
    if (linear_ != nullptr) linear_->set_input(u);
  }

 private:
  plant::MassPlant* mass_;
  plant::RotaryPlant* rotary_;
  plant::LinearPlant* linear_;
};

}  // namespace aemc::plant_app
