// Reference generator: an acceleration- and velocity-limited profile towards a target.
#pragma once

#include <cstdint>

namespace aemc::control {

enum class TargetMode : std::uint8_t {
  kPosition,  ///< target is a position/angle; stop there
  kVelocity,  ///< target is a velocity/rate; ramp to it and hold
};

struct ReferenceLimits {
  double v_max = 1.0;  ///< [unit/s] > 0
  double a_max = 1.0;  ///< [unit/s^2] > 0
};

/// Reference sample: position, velocity and acceleration of the profile at a time.
struct ReferenceSample {
  double p = 0.0;
  double v = 0.0;
  double a = 0.0;
};

/// Time-optimal (bang-coast-bang) profile from the current reference state to the target under
/// |v| <= v_max, |a| <= a_max. A new target re-plans from the reference state at that time, so
/// position and velocity stay continuous (only the acceleration steps).
class ReferenceGenerator {
 public:
  /// @throws std::invalid_argument if a limit is not finite and > 0.
  explicit ReferenceGenerator(const ReferenceLimits& limits);

  /// Starts at rest at p0 at plant time t_us, target = p0 (hold).
  void Reset(std::int64_t t_us, double p0);
  /// New target at t_us (>= the last sample time is not required; earlier times use the plan
  /// in force). Returns false (state untouched) for a non-finite target or limits.
  bool SetTarget(std::int64_t t_us, double target, TargetMode mode);
  bool SetLimits(std::int64_t t_us, const ReferenceLimits& limits);
  /// Profile at t_us (pure: does not change the plan).
  ReferenceSample At(std::int64_t t_us) const;

  /// The whole plan, exactly (a session checkpoint carries it, ControllerUnit::Snapshot()).
  struct PlanState {
    ReferenceLimits limits;
    double target = 0.0;
    TargetMode mode = TargetMode::kPosition;
    std::int64_t t0_us = 0;
    ReferenceSample start;
    double seg_dt[3] = {0, 0, 0};
    double seg_a[3] = {0, 0, 0};
  };
  PlanState plan_state() const;
  /// Restores a plan_state(); false (untouched) unless the limits are finite and > 0 and every
  /// number is finite, the segment durations >= 0.
  bool SetPlanState(const PlanState& s);

  double target() const { return target_; }
  TargetMode mode() const { return mode_; }
  const ReferenceLimits& limits() const { return limits_; }

 private:
  void Plan(std::int64_t t0_us, const ReferenceSample& start);

  ReferenceLimits limits_;
  double target_ = 0.0;
  TargetMode mode_ = TargetMode::kPosition;
  std::int64_t t0_us_ = 0;
  ReferenceSample start_;
  // Up to three constant-acceleration segments, then hold (a = 0).
  double seg_dt_[3] = {0, 0, 0};
  double seg_a_[3] = {0, 0, 0};
};

}  // namespace aemc::control
