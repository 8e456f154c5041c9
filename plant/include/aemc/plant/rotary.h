// The Table I plant: an inertia driven by a torque, seen by an incremental encoder whose
// edges are stamped by a wrapping hardware timer.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "aemc/plant/disturbance.h"
#include "aemc/plant/noise.h"

namespace aemc::plant {

/// Settings of RotaryPlant. Defaults are Table I of the paper.
struct RotaryPlantConfig {
  /// True inertia (kg m^2); set it different from the controller's for model mismatch.
  double inertia_kg_m2 = 0.01;
  double theta0_rad = 0.0;
  double omega0_rad_s = 0.0;
  /// Encoder angle per count, delta-theta (rad).
  double encoder_step_rad = 52.4e-3;
  /// Stamp timer: raw = floor(t_us / timer_base_us) mod 2^timer_bits.
  int timer_bits = 16;
  std::int64_t timer_base_us = 100;
  /// If no encoder edge for this long (us) since the last event, a measurement is emitted
  /// anyway with the unchanged count, so a loop can start from standstill. 0 disables.
  std::int64_t longest_wait_us = 50000;
  /// Optional torque noise (N m), read per noise_power_mode and held over its step. Table I
  /// has none, hence 0.
  double actuator_noise_power = 0.0;
  std::int64_t actuator_noise_step_us = 1000;
  NoisePowerMode noise_power_mode = NoisePowerMode::kBandLimited;
  /// Fixed integration sub-step (us) used only when the disturbance is not piecewise constant.
  std::int64_t substep_us = 1000;
  /// External torque (N m).
  DisturbanceProfile disturbance;
  std::uint64_t seed = 1;

  /// @throws std::invalid_argument naming `field`.<member>, the value and the allowed range:
  /// inertia and encoder step > 0; timer_bits in [1, 32]; timer base, noise step and sub-step
  /// in [1, 3.6e9] us; longest wait in [0, 3.6e9] us; noise power >= 0; finite initial state.
  void validate(const std::string& field = "rotary") const;

  double actuator_noise_sigma_Nm() const;
};

enum class EncoderEventKind {
  kTickUp,    ///< angle crossed the next boundary upwards (count + 1)
  kTickDown,  ///< angle crossed the current boundary downwards (count - 1)
  kTimeout,   ///< longest wait expired without an edge (count unchanged)
};

const char* to_string(EncoderEventKind kind);

/// One encoder measurement.
struct EncoderEvent {
  std::int64_t t_us = 0;          ///< floor of the exact event time, in us
  double t_s = 0.0;               ///< exact event time (s) as integrated
  std::uint32_t raw_counter = 0;  ///< floor(t / timer_base) mod 2^timer_bits: the only stamp
  std::int64_t count = 0;         ///< encoder count after the event
  double y_rad = 0.0;             ///< count * encoder_step_rad: the measured angle
  EncoderEventKind kind = EncoderEventKind::kTimeout;
};

/// The true plant state at the current (exact) time.
struct RotaryState {
  std::int64_t t_us = 0;  ///< floor of t_s in us
  double t_s = 0.0;
  double theta_rad = 0.0;
  double omega_rad_s = 0.0;
  double torque_Nm = 0.0;          ///< commanded torque
  double actuator_noise_Nm = 0.0;  ///< held torque noise on the current interval
  double disturbance_Nm = 0.0;     ///< disturbance profile at t_s
  std::int64_t count = 0;          ///< encoder count
};

/// J omega' = u + n(t) + d(t), theta' = omega, with an encoder of step delta-theta.
///
/// The count is c with theta in [c dtheta, (c + 1) dtheta]; it changes when theta moves strictly
/// past a boundary (up through (c + 1) dtheta or down through c dtheta), and the angle is then
/// exactly on that boundary, so an edge never chatters. Between breakpoints (noise grid,
/// sub-step grid for a smooth disturbance, disturbance onsets, the longest-wait deadline and
/// the caller's limit) the torque is constant and the angle a quadratic in time, so the edge
/// time is the first root of theta(t) = boundary, found in closed form (numerically stable
/// quadratic formula). Time is kept as whole microseconds plus a sub-microsecond fraction so
/// that the plant stops exactly at an edge and a torque set there acts from the edge on (the
/// eq. 22 synchronisation). Nothing here throws after construction.
class RotaryPlant {
 public:
  /// @throws std::invalid_argument if config.validate() does.
  explicit RotaryPlant(const RotaryPlantConfig& config);

  /// Integrates until the next encoder event or t_limit_us, whichever comes first. Returns the
  /// event (the plant is then at the event time) or nullopt (the plant is then at t_limit_us).
  /// An event exactly at t_limit_us is returned. nullopt without change if t_limit_us is not
  /// after the current time.
  std::optional<EncoderEvent> next_event(std::int64_t t_limit_us);

  /// Torque (N m) from the current exact time on. Returns false and keeps the previous torque
  /// if u_Nm is not finite.
  bool set_torque(double u_Nm);

  RotaryState true_state() const;
  /// Floor of the current time in us.
  std::int64_t now_us() const { return t_us_; }
  double now_s() const;
  /// The stamp the timer shows at t_us: floor(t_us / timer_base_us) mod 2^timer_bits.
  std::uint32_t raw_counter_at(std::int64_t t_us) const;
  const RotaryPlantConfig& config() const { return config_; }

 private:
  void advance_by(double h_s, double alpha);
  void land_on(std::int64_t t_us);
  EncoderEvent make_event(EncoderEventKind kind);

  RotaryPlantConfig config_;
  std::vector<std::int64_t> breakpoints_us_;
  bool smooth_disturbance_;
  HeldNoise actuator_noise_;
  std::uint64_t timer_mask_;
  std::int64_t t_us_ = 0;  // whole microseconds of the current time
  double frac_us_ = 0.0;   // sub-microsecond part, in [0, 1)
  double theta_rad_;
  double omega_rad_s_;
  std::int64_t count_;
  double u_Nm_ = 0.0;
  std::int64_t last_event_us_ = 0;
};

}  // namespace aemc::plant
