// The Table II plant: a mass pushed by a noisy force actuator, seen by a noisy position sensor.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "aemc/plant/disturbance.h"
#include "aemc/plant/noise.h"
#include "aemc/plant/rng.h"

namespace aemc::plant {

/// Settings of MassPlant. Defaults are Table II of the paper.
struct MassPlantConfig {
  /// True mass (kg); set it different from the controller's to exercise model mismatch.
  double mass_kg = 50.0;
  double p0_m = 0.0;    ///< initial position (m)
  double v0_m_s = 0.0;  ///< initial velocity (m/s)
  /// Actuator noise power P_na (W, read per noise_power_mode), added to the force and held
  /// over actuator_noise_step_us.
  double actuator_noise_power = 100e-6;
  std::int64_t actuator_noise_step_us = 1000;
  /// Sensor noise power P_ns (read per noise_power_mode with sample_period_us as the sample
  /// time), added to each position sample.
  double sensor_noise_power = 100e-3;
  /// Nominal sample period (us): only used to turn sensor_noise_power into a variance; the
  /// caller decides when to sample.
  std::int64_t sample_period_us = 40000;
  NoisePowerMode noise_power_mode = NoisePowerMode::kBandLimited;
  /// Fixed integration sub-step (us) used only when the disturbance is not piecewise constant.
  std::int64_t substep_us = 1000;
  /// External force (N) added to the actuator force.
  DisturbanceProfile disturbance;
  /// Seed of the actuator-noise and sensor-noise streams (independent sub-streams).
  std::uint64_t seed = 1;

  /// @throws std::invalid_argument naming `field`.<member>, the value and the allowed range:
  /// mass_kg > 0; powers >= 0; step, period and sub-step in [1, 3.6e9] us; finite initial state.
  void validate(const std::string& field = "mass") const;

  /// Standard deviation (N) of each held actuator-noise value.
  double actuator_noise_sigma_N() const;
  /// Standard deviation (m) of each position-sample noise value.
  double sensor_noise_sigma_m() const;
};

/// The true plant state at now_us(), with the force components acting at that instant.
struct MassState {
  std::int64_t t_us = 0;
  double p_m = 0.0;
  double v_m_s = 0.0;
  double u_N = 0.0;               ///< commanded actuator force
  double actuator_noise_N = 0.0;  ///< held actuator noise on the interval containing t_us
  double disturbance_N = 0.0;     ///< disturbance profile at t_us
};

/// Double integrator m a = u + n_a(t) + d(t), position sensor y = p + n_s.
///
/// Time is plant time in integer microseconds from 0. Between events the force is piecewise
/// constant (u held between set_force calls, actuator noise held on its grid, disturbance steps
/// at their onsets) and each constant piece is integrated exactly:
/// p += v h + a h^2 / 2, v += a h. A ramp or sinusoid disturbance is evaluated at the middle of
/// fixed sub-steps of substep_us (exact velocity for a ramp; O(h^2) overall otherwise).
/// Same seed and same call sequence give bit-identical output. Nothing here throws after
/// construction.
class MassPlant {
 public:
  /// @throws std::invalid_argument if config.validate() does.
  explicit MassPlant(const MassPlantConfig& config);

  /// Integrates to t_us. Returns false (and does nothing) if t_us is before now_us().
  bool advance_to(std::int64_t t_us);

  /// Sets the actuator force (N) from now_us() on. Returns false and keeps the previous force
  /// if u_N is not finite.
  bool set_force(double u_N);

  /// Advances to t_us (if later than now) and returns a position sample (m): true position
  /// plus a fresh sensor-noise draw. A t_us in the past samples at now_us().
  double sample(std::int64_t t_us);

  MassState true_state() const;
  std::int64_t now_us() const { return t_us_; }
  const MassPlantConfig& config() const { return config_; }

 private:
  MassPlantConfig config_;
  std::vector<std::int64_t> breakpoints_us_;
  bool smooth_disturbance_;
  HeldNoise actuator_noise_;
  Rng sensor_rng_;
  double sensor_sigma_m_;
  std::int64_t t_us_ = 0;
  double p_m_;
  double v_m_s_;
  double u_N_ = 0.0;
  double noise_N_ = 0.0;
};

}  // namespace aemc::plant
