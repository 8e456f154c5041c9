// JSON (nlohmann) readers for the plant, link, disturbance and command-buffer configs.
//
// Keys are the struct member names; absent keys keep the struct defaults; unknown keys,
// wrong types and out-of-range values throw std::invalid_argument naming the full field path
// (e.g. "link.loss.p = 1.5 is outside the allowed range [0, 1]").
#pragma once

#include <nlohmann/json_fwd.hpp>
#include <string>

#include "aemc/plant/command_buffer.h"
#include "aemc/plant/disturbance.h"
#include "aemc/plant/link.h"
#include "aemc/plant/mass.h"
#include "aemc/plant/rotary.h"

namespace aemc::plant {

/// {"steps": [{"t0_s", "amplitude"}], "ramps": [{"t0_s", "slope_per_s"}],
///  "sinusoids": [{"amplitude", "freq_hz", "phase_rad"}]}, every list optional.
DisturbanceProfile disturbance_from_json(const nlohmann::json& j,
                                         const std::string& field = "disturbance");

/// Keys of MassPlantConfig; "noise_power_mode" is "band_limited" or "variance",
/// "disturbance" as disturbance_from_json.
MassPlantConfig mass_plant_config_from_json(const nlohmann::json& j,
                                            const std::string& field = "mass");

/// Keys of RotaryPlantConfig, as for the mass.
RotaryPlantConfig rotary_plant_config_from_json(const nlohmann::json& j,
                                                const std::string& field = "rotary");

/// {"delay_s", "jitter": {"kind": "none" | "uniform" (max_s) | "normal" (mean_s, sigma_s) |
///  "pareto" (scale_s, shape)}, "loss": {"kind": "none" | "bernoulli" (p) | "gilbert_elliott"
///  (p_good_to_bad, p_bad_to_good, loss_in_good, loss_in_bad)}, "reorder_probability",
///  "reorder_extra_s", "duplicate_probability", "seed", "trace"}. Only the parameters of the
///  chosen kind are allowed next to "kind".
LinkConfig link_config_from_json(const nlohmann::json& j, const std::string& field = "link");

/// {"nu", "max_horizon", "max_pending", "safe_u": [...], "end_of_horizon": "hold" | "ramp" |
///  "safe", "ramp_us"}.
CommandBufferConfig command_buffer_config_from_json(const nlohmann::json& j,
                                                    const std::string& field = "command_buffer");

// nlohmann ADL hooks, so j.get<LinkConfig>() works; they use the default field names above.
void from_json(const nlohmann::json& j, DisturbanceProfile& out);
void from_json(const nlohmann::json& j, MassPlantConfig& out);
void from_json(const nlohmann::json& j, RotaryPlantConfig& out);
void from_json(const nlohmann::json& j, LinkConfig& out);
void from_json(const nlohmann::json& j, CommandBufferConfig& out);

}  // namespace aemc::plant
