// A simulated case study: plant, sampling, network, controller design, targets, metrics.
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "aemc/control/controller_unit.h"
#include "aemc/plant/command_buffer.h"
#include "aemc/plant/linear.h"
#include "aemc/plant/link.h"
#include "aemc/plant/mass.h"
#include "aemc/plant/rotary.h"
#include "aemc/plant/sensors.h"

namespace aemc::sim {

enum class PlantKind { kMass, kRotary, kMatrices };

/// The common closed-loop design every controller is tuned from, so the comparison is fair:
/// the same control bandwidth (all control poles at -control_bandwidth) and the same observer
/// bandwidth (all observer poles at -observer_bandwidth), the same command limit and the same
/// reference profile limits.
struct Design {
  double model_gain = 50.0;  ///< controller's mass [kg] or inertia [kg m^2] (may differ from the plant's)
  double control_bandwidth_rad_s = 1.0;
  double observer_bandwidth_rad_s = 3.0;
  control::EsoKind eso = control::EsoKind::kStatic;
  control::Discretization discretization = control::Discretization::kZoh;
  control::EigenMapping mapping = control::EigenMapping::kExact;
  /// EMC variants: command from the filtered estimate, or the paper's predictor form.
  control::CommandEstimate estimate_for_command = control::CommandEstimate::kFiltered;
  double gamma_max = 1.0;
  double gain_interval_max_s = 0.0;  ///< async-emc's loss-aware ESO gains (0 = off)
  double gain_gap_min_s = 0.0;       ///< ... only for intervals longer than this (0 = above T_c)
  double u_max = 1e300;              ///< |u| limit [N or N m]
  double nominal_period_s = 0.04;    ///< what fixed-rate controllers assume (T_con)
  double v_max = 1.0;                ///< reference limits
  double a_max = 1.0;
  double max_interval_s = 5.0;
  /// Observer eigenvalues [rad/s] (real), overriding observer_bandwidth_rad_s when given: n
  /// of them, in the order of EsoConfig::channels (with several sensors, the first go to the
  /// channels that see the fewest states).
  std::vector<double> observer_eigenvalues_rad_s;
  /// Run a design the certificate (control/certificate.h) refuses, with a warning: for study
  /// of the paper's Euler design only.
  bool allow_uncertified = false;
};

/// How the "server" side runs.
struct ServerSide {
  bool periodic = false;              ///< on each measurement (false) or every period_s
  double period_s = 0.04;
  std::int64_t valid_us = 300'000;    ///< command validity after its apply time
  std::int64_t apply_margin_us = 5'000;
  int horizon_steps = 0;              ///< async-emc: predicted future commands sent along
  std::int64_t horizon_dt_us = 40'000;
};

struct TargetStep {
  double t_s = 0.0;
  double r = 0.0;
  /// "matrices" plant with several reference axes: "r" is an array, one target per axis
  /// (r = r_axes[0]); empty for a number.
  std::vector<double> r_axes;
};

struct Metrics {
  /// The tracking window starts this long after the last target change before it.
  double settle_after_s = 10.0;
  /// Settling band as a fraction of the step size (or absolute, if the step is 0).
  double settling_band = 0.05;
  /// |tracking error| beyond this after settling means unstable [m or rad/s].
  double divergence_limit = 100.0;
};

/// One sensor of a multi-sensor mass plant (scenario "sensors"), shared with aemc-plant.
using SensorSpec = plant::SensorSpec;

struct Scenario {
  std::string name;
  PlantKind plant = PlantKind::kMass;
  plant::MassPlantConfig mass;
  plant::RotaryPlantConfig rotary;
  /// plant.kind = "matrices": the linear plant, and the controller given explicitly (the
  /// server's plants[i].controller, proto::ParseControllerConfig) instead of `design`; its
  /// C is replaced by the sensors' rows (channel i measures sensors[i].c).
  plant::LinearPlantConfig matrices;
  control::ControllerConfig controller;
  /// "matrices": performance rows over the plant's state (one per reference axis) for the
  /// tracking metrics, plant.performance_rows.
  std::vector<std::vector<double>> performance_rows;
  std::int64_t sample_period_us = 40'000;  ///< mass only: nominal sampling period
  std::int64_t sample_jitter_us = 0;       ///< mass only: uniform extra in [0, jitter]
  std::uint64_t sampling_seed = 1;
  /// Mass only: several sensors (channel i = sensors[i]); empty: the one position sensor of
  /// `sampling` and plant.mass (the paper's case studies, unchanged).
  std::vector<SensorSpec> sensors;
  plant::LinkConfig uplink;
  plant::LinkConfig downlink;
  plant::CommandBufferConfig command_buffer;
  std::int64_t plant_clock_offset_us = 0;  ///< plant clock = sim clock + offset (no sync)
  Design design;
  ServerSide server;
  control::TargetMode target_mode = control::TargetMode::kPosition;
  std::vector<TargetStep> targets;
  double duration_s = 40.0;
  Metrics metrics;
};

/// Parses a scenario (config/cil.json, config/rotary.json). Unknown fields are errors; every
/// error names the field path and the value. @throws std::invalid_argument
Scenario ParseScenario(const nlohmann::json& j, const std::string& path = "scenario");

/// The async-emc ControllerConfig derived from the design (also what aemc-server should run);
/// for "matrices" the scenario's controller; the sensors' rows and the buffer rules on top.
control::ControllerConfig EmcConfig(const Scenario& s);
/// The part EmcConfig derives from `design` (mass and rotary).
control::ControllerConfig DesignConfig(const Scenario& s);

/// The design certificate of EmcConfig(s) (control::CertifyDesign): returns "" if certified,
/// else the warning "<path>.design: closed loop unstable at T = ... (allow_uncertified)" when
/// design.allow_uncertified is set. @throws std::invalid_argument "<path>.design: closed loop
/// unstable at T = ..." otherwise. ParseScenario calls it; call it again after changing the
/// design (aemc-sim's bandwidth overrides do).
std::string CertifyScenario(const Scenario& s, const std::string& path = "scenario");

}  // namespace aemc::sim
