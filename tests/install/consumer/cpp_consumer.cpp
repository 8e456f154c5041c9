// C++ consumer of the installed package: the ZOH of the mass model (aemc::control) and one
// command decoded and applied by the plant station (aemc::proto, aemc::loop).
#include <cmath>
#include <cstdio>

#include "aemc/control/discretize.h"
#include "aemc/control/model.h"
#include "aemc/loop/plant_station.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/loop_messages.h"

int main() {
  // Mass m = 2 kg over T = 0.1 s: position from velocity is exactly T (integrator chain).
  const aemc::control::EmbeddedModel model = aemc::control::MakeMassModel(2.0);
  aemc::control::DiscreteModel d;
  aemc::control::Discretize(model, 0.1, aemc::control::Discretization::kZoh, &d);
  if (std::abs(d.Phi(0, 1) - 0.1) > 1e-12) {
    std::printf("Phi(0,1) = %.17g, want 0.1\n", d.Phi(0, 1));
    return 1;
  }
  aemc::loop::StationConfig config;
  aemc::loop::PlantStation station(config, nullptr);
  const auto cmd = aemc::proto::decode_cmd(
      R"({"v":1,"seq":1,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.5],"valid_us":1000})",
      aemc::proto::Limits{});
  if (!cmd.ok()) return 2;
  if (station.OnCommand(aemc::proto::ToLoop(cmd.value()), 100) !=
      aemc::plant::SubmitResult::kAccepted) {
    return 3;
  }
  if (station.input()[0] != 1.5) return 4;
  std::printf("cpp_consumer: ok\n");
  return 0;
}
