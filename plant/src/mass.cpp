// MassPlant: exact piecewise-constant-force integration of the Table II double integrator.
#include "aemc/plant/mass.h"

#include <algorithm>
#include <cmath>

#include "validate.h"

namespace aemc::plant {

namespace {
constexpr std::int64_t kMaxStep_us = 3600LL * 1000000LL;  // one hour
constexpr std::uint64_t kActuatorStream = 1;
constexpr std::uint64_t kSensorStream = 2;
}  // namespace

void MassPlantConfig::validate(const std::string& field) const {
  detail::require_positive(field + ".mass_kg", mass_kg);
  detail::require_finite(field + ".p0_m", p0_m);
  detail::require_finite(field + ".v0_m_s", v0_m_s);
  detail::require_non_negative(field + ".actuator_noise_power", actuator_noise_power);
  detail::require_range(field + ".actuator_noise_step_us", actuator_noise_step_us, 1, kMaxStep_us);
  detail::require_non_negative(field + ".sensor_noise_power", sensor_noise_power);
  detail::require_range(field + ".sample_period_us", sample_period_us, 1, kMaxStep_us);
  detail::require_range(field + ".substep_us", substep_us, 1, kMaxStep_us);
  disturbance.validate(field + ".disturbance");
}

double MassPlantConfig::actuator_noise_sigma_N() const {
  return std::sqrt(noise_variance(
      actuator_noise_power, static_cast<double>(actuator_noise_step_us) * 1e-6, noise_power_mode));
}

double MassPlantConfig::sensor_noise_sigma_m() const {
  return std::sqrt(noise_variance(sensor_noise_power, static_cast<double>(sample_period_us) * 1e-6,
                                  noise_power_mode));
}

namespace {
const MassPlantConfig& validated(const MassPlantConfig& c) {
  c.validate();
  return c;
}
}  // namespace

MassPlant::MassPlant(const MassPlantConfig& config)
    : config_(validated(config)),
      breakpoints_us_(config_.disturbance.breakpoints_us()),
      smooth_disturbance_(!config_.disturbance.piecewise_constant()),
      actuator_noise_(config_.actuator_noise_sigma_N(), config_.actuator_noise_step_us,
                      derive_seed(config_.seed, kActuatorStream)),
      sensor_rng_(derive_seed(config_.seed, kSensorStream)),
      sensor_sigma_m_(config_.sensor_noise_sigma_m()),
      p_m_(config_.p0_m),
      v_m_s_(config_.v0_m_s) {
  noise_N_ = actuator_noise_.at(0);
}

bool MassPlant::advance_to(std::int64_t t_us) {
  if (t_us < t_us_) return false;
  const double inv_m = 1.0 / config_.mass_kg;
  while (t_us_ < t_us) {
    std::int64_t end = t_us;
    if (actuator_noise_.active()) end = std::min(end, actuator_noise_.next_boundary_after(t_us_));
    if (smooth_disturbance_) {
      end = std::min(end, (t_us_ / config_.substep_us + 1) * config_.substep_us);
    }
    const auto bp = std::upper_bound(breakpoints_us_.begin(), breakpoints_us_.end(), t_us_);
    if (bp != breakpoints_us_.end()) end = std::min(end, *bp);

    const double h = static_cast<double>(end - t_us_) * 1e-6;
    const double t_mid_s = 0.5e-6 * static_cast<double>(t_us_ + end);
    const double a = (u_N_ + noise_N_ + config_.disturbance.at(t_mid_s)) * inv_m;
    p_m_ += v_m_s_ * h + 0.5 * a * h * h;
    v_m_s_ += a * h;
    t_us_ = end;
    noise_N_ = actuator_noise_.at(t_us_);
  }
  return true;
}

bool MassPlant::set_force(double u_N) {
  if (!std::isfinite(u_N)) return false;
  u_N_ = u_N;
  return true;
}

double MassPlant::sample(std::int64_t t_us) {
  advance_to(t_us);
  // Draw even when sigma is 0 so that the sensor stream position only depends on the number
  // of samples taken.
  const double n = sensor_rng_.normal();
  return p_m_ + sensor_sigma_m_ * n;
}

MassState MassPlant::true_state() const {
  MassState s;
  s.t_us = t_us_;
  s.p_m = p_m_;
  s.v_m_s = v_m_s_;
  s.u_N = u_N_;
  s.actuator_noise_N = noise_N_;
  s.disturbance_N = config_.disturbance.at(static_cast<double>(t_us_) * 1e-6);
  return s;
}

}  // namespace aemc::plant
