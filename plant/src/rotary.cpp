// RotaryPlant: exact constant-torque pieces with closed-form encoder edge times.
#include "aemc/plant/rotary.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "validate.h"

namespace aemc::plant {

namespace {
constexpr std::int64_t kMaxStep_us = 3600LL * 1000000LL;  // one hour
constexpr std::uint64_t kActuatorStream = 1;

// Earliest s in [0, h] at which g(s) = c + w s + a s^2 / 2 leaves the region g <= 0 for g > 0.
// g is (angle - upper boundary) or (lower boundary - angle). c > 0 only happens through rounding
// and is treated as an immediate exit; c == 0 (sitting on the boundary after the opposite edge)
// exits immediately only when moving outwards. A tangent touch (zero discriminant) is not an
// exit.
std::optional<double> first_exit(double c, double w, double a, double h) {
  if (c > 0.0) return 0.0;
  if (c == 0.0) {
    if (w > 0.0 || (w == 0.0 && a > 0.0)) return 0.0;
    if (w < 0.0 && a > 0.0) {
      const double s = -2.0 * w / a;
      if (s <= h) return s;
    }
    return std::nullopt;
  }
  double s = std::numeric_limits<double>::infinity();
  if (a == 0.0) {
    if (w > 0.0) s = -c / w;
  } else {
    const double disc = w * w - 2.0 * a * c;
    if (disc > 0.0) {
      // Stable form: q = -(B + sign(B) sqrt(B^2 - 4AC)) / 2 with A = a/2, B = w, C = c; the
      // roots are q / A and C / q, neither computed by cancellation.
      const double q = -0.5 * (w + std::copysign(std::sqrt(disc), w));
      const double r1 = q / (0.5 * a);
      const double r2 = c / q;
      if (r1 > 0.0) s = std::min(s, r1);
      if (r2 > 0.0) s = std::min(s, r2);
    }
  }
  if (s <= h) return s;
  return std::nullopt;
}
}  // namespace

void RotaryPlantConfig::validate(const std::string& field) const {
  detail::require_positive(field + ".inertia_kg_m2", inertia_kg_m2);
  detail::require_finite(field + ".theta0_rad", theta0_rad);
  detail::require_finite(field + ".omega0_rad_s", omega0_rad_s);
  detail::require_positive(field + ".encoder_step_rad", encoder_step_rad);
  detail::require_range(field + ".timer_bits", static_cast<std::int64_t>(timer_bits), 1, 32);
  detail::require_range(field + ".timer_base_us", timer_base_us, 1, kMaxStep_us);
  detail::require_range(field + ".longest_wait_us", longest_wait_us, 0, kMaxStep_us);
  detail::require_non_negative(field + ".actuator_noise_power", actuator_noise_power);
  detail::require_range(field + ".actuator_noise_step_us", actuator_noise_step_us, 1, kMaxStep_us);
  detail::require_range(field + ".substep_us", substep_us, 1, kMaxStep_us);
  disturbance.validate(field + ".disturbance");
  // The count is an int64; keep the initial angle well inside its range.
  if (std::fabs(theta0_rad / encoder_step_rad) > 1e15) {
    detail::fail(field + ".theta0_rad", detail::format_number(theta0_rad),
                 "is more than 1e15 encoder steps from 0");
  }
}

double RotaryPlantConfig::actuator_noise_sigma_Nm() const {
  return std::sqrt(noise_variance(
      actuator_noise_power, static_cast<double>(actuator_noise_step_us) * 1e-6, noise_power_mode));
}

const char* to_string(EncoderEventKind kind) {
  switch (kind) {
    case EncoderEventKind::kTickUp:
      return "tick_up";
    case EncoderEventKind::kTickDown:
      return "tick_down";
    case EncoderEventKind::kTimeout:
      return "timeout";
  }
  return "timeout";
}

namespace {
const RotaryPlantConfig& validated(const RotaryPlantConfig& c) {
  c.validate();
  return c;
}
}  // namespace

RotaryPlant::RotaryPlant(const RotaryPlantConfig& config)
    : config_(validated(config)),
      breakpoints_us_(config_.disturbance.breakpoints_us()),
      smooth_disturbance_(!config_.disturbance.piecewise_constant()),
      actuator_noise_(config_.actuator_noise_sigma_Nm(), config_.actuator_noise_step_us,
                      derive_seed(config_.seed, kActuatorStream)),
      timer_mask_((std::uint64_t{1} << config_.timer_bits) - 1U),
      theta_rad_(config_.theta0_rad),
      omega_rad_s_(config_.omega0_rad_s),
      count_(static_cast<std::int64_t>(std::floor(config_.theta0_rad / config_.encoder_step_rad))) {
  // Make the count consistent with the stored boundaries despite rounding in the division.
  const double step = config_.encoder_step_rad;
  if (theta_rad_ < static_cast<double>(count_) * step) --count_;
  if (theta_rad_ >= static_cast<double>(count_ + 1) * step) ++count_;
  actuator_noise_.at(0);
}

double RotaryPlant::now_s() const { return (static_cast<double>(t_us_) + frac_us_) * 1e-6; }

std::uint32_t RotaryPlant::raw_counter_at(std::int64_t t_us) const {
  const std::int64_t base = config_.timer_base_us;
  std::int64_t q = t_us / base;
  if (t_us % base != 0 && t_us < 0) --q;  // floor for negative times
  return static_cast<std::uint32_t>(static_cast<std::uint64_t>(q) & timer_mask_);
}

bool RotaryPlant::set_torque(double u_Nm) {
  if (!std::isfinite(u_Nm)) return false;
  u_Nm_ = u_Nm;
  return true;
}

void RotaryPlant::advance_by(double h_s, double alpha) {
  theta_rad_ += omega_rad_s_ * h_s + 0.5 * alpha * h_s * h_s;
  omega_rad_s_ += alpha * h_s;
  const double total_us = frac_us_ + h_s * 1e6;
  const double whole = std::floor(total_us);
  t_us_ += static_cast<std::int64_t>(whole);
  frac_us_ = total_us - whole;
  if (frac_us_ >= 1.0) {  // rounding guard; keeps the fraction in [0, 1)
    ++t_us_;
    frac_us_ = 0.0;
  }
}

void RotaryPlant::land_on(std::int64_t t_us) {
  t_us_ = t_us;
  frac_us_ = 0.0;
}

EncoderEvent RotaryPlant::make_event(EncoderEventKind kind) {
  last_event_us_ = t_us_;
  EncoderEvent e;
  e.t_us = t_us_;
  e.t_s = now_s();
  e.raw_counter = raw_counter_at(t_us_);
  e.count = count_;
  e.y_rad = static_cast<double>(count_) * config_.encoder_step_rad;
  e.kind = kind;
  return e;
}

std::optional<EncoderEvent> RotaryPlant::next_event(std::int64_t t_limit_us) {
  if (t_limit_us <= t_us_) return std::nullopt;
  const double inv_J = 1.0 / config_.inertia_kg_m2;
  const double step = config_.encoder_step_rad;
  const bool has_deadline = config_.longest_wait_us > 0;
  while (true) {
    const std::int64_t deadline =
        has_deadline ? detail::saturating_add(last_event_us_, config_.longest_wait_us)
                     : std::numeric_limits<std::int64_t>::max();
    // Invariant: deadline > t_us_ (the plant never passes it without emitting). Guarded so
    // that a broken invariant emits instead of looping.
    if (deadline <= t_us_) return make_event(EncoderEventKind::kTimeout);
    std::int64_t end = std::min(t_limit_us, deadline);
    if (actuator_noise_.active()) end = std::min(end, actuator_noise_.next_boundary_after(t_us_));
    if (smooth_disturbance_) {
      end = std::min(end, (t_us_ / config_.substep_us + 1) * config_.substep_us);
    }
    const auto bp = std::upper_bound(breakpoints_us_.begin(), breakpoints_us_.end(), t_us_);
    if (bp != breakpoints_us_.end()) end = std::min(end, *bp);

    // end > t_us_ >= t_us_ + frac_us_ - 1, so the piece has positive length.
    const double h = (static_cast<double>(end - t_us_) - frac_us_) * 1e-6;
    const double d = config_.disturbance.at(now_s() + 0.5 * h);
    const double alpha = (u_Nm_ + actuator_noise_.at(t_us_) + d) * inv_J;

    const double upper = static_cast<double>(count_ + 1) * step;
    const double lower = static_cast<double>(count_) * step;
    const std::optional<double> up = first_exit(theta_rad_ - upper, omega_rad_s_, alpha, h);
    const std::optional<double> down = first_exit(lower - theta_rad_, -omega_rad_s_, -alpha, h);
    if (up || down) {
      const bool is_up = up && (!down || *up <= *down);
      advance_by(is_up ? *up : *down, alpha);
      if (t_us_ > end || (t_us_ == end && frac_us_ > 0.0)) land_on(end);
      actuator_noise_.at(t_us_);
      if (is_up) {
        ++count_;
        theta_rad_ = static_cast<double>(count_) * step;
      } else {
        theta_rad_ = static_cast<double>(count_) * step;
        --count_;
      }
      return make_event(is_up ? EncoderEventKind::kTickUp : EncoderEventKind::kTickDown);
    }
    advance_by(h, alpha);
    land_on(end);  // exactly on the breakpoint, whatever the rounding in advance_by did
    actuator_noise_.at(t_us_);
    if (has_deadline && t_us_ == deadline) return make_event(EncoderEventKind::kTimeout);
    if (t_us_ >= t_limit_us) return std::nullopt;
  }
}

RotaryState RotaryPlant::true_state() const {
  RotaryState s;
  s.t_us = t_us_;
  s.t_s = now_s();
  s.theta_rad = theta_rad_;
  s.omega_rad_s = omega_rad_s_;
  s.torque_Nm = u_Nm_;
  s.actuator_noise_Nm = actuator_noise_.current();
  s.disturbance_Nm = config_.disturbance.at(s.t_s);
  s.count = count_;
  return s;
}

}  // namespace aemc::plant
