// Bang-coast-bang reference planning and sampling.
#include "aemc/control/reference.h"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

namespace aemc::control {

namespace {
bool ValidLimits(const ReferenceLimits& l) {
  return std::isfinite(l.v_max) && l.v_max > 0 && std::isfinite(l.a_max) && l.a_max > 0;
}
}  // namespace

ReferenceGenerator::ReferenceGenerator(const ReferenceLimits& limits) : limits_(limits) {
  if (!ValidLimits(limits)) {
    std::ostringstream os;
    os << "reference: v_max = " << limits.v_max << ", a_max = " << limits.a_max
       << ": both must be finite and > 0";
    throw std::invalid_argument(os.str());
  }
}

ReferenceGenerator::PlanState ReferenceGenerator::plan_state() const {
  PlanState s;
  s.limits = limits_;
  s.target = target_;
  s.mode = mode_;
  s.t0_us = t0_us_;
  s.start = start_;
  for (int i = 0; i < 3; ++i) {
    s.seg_dt[i] = seg_dt_[i];
    s.seg_a[i] = seg_a_[i];
  }
  return s;
}

bool ReferenceGenerator::SetPlanState(const PlanState& s) {
  bool ok = ValidLimits(s.limits) && std::isfinite(s.target) && std::isfinite(s.start.p) &&
            std::isfinite(s.start.v) && std::isfinite(s.start.a);
  for (int i = 0; i < 3; ++i) {
    ok = ok && std::isfinite(s.seg_dt[i]) && s.seg_dt[i] >= 0.0 && std::isfinite(s.seg_a[i]);
  }
  if (!ok) return false;
  limits_ = s.limits;
  target_ = s.target;
  mode_ = s.mode;
  t0_us_ = s.t0_us;
  start_ = s.start;
  for (int i = 0; i < 3; ++i) {
    seg_dt_[i] = s.seg_dt[i];
    seg_a_[i] = s.seg_a[i];
  }
  return true;
}

void ReferenceGenerator::Reset(std::int64_t t_us, double p0) {
  target_ = p0;
  mode_ = TargetMode::kPosition;
  Plan(t_us, ReferenceSample{p0, 0.0, 0.0});
}

bool ReferenceGenerator::SetTarget(std::int64_t t_us, double target, TargetMode mode) {
  if (!std::isfinite(target)) return false;
  const ReferenceSample now = At(t_us);
  target_ = target;
  mode_ = mode;
  Plan(t_us, now);
  return true;
}

bool ReferenceGenerator::SetLimits(std::int64_t t_us, const ReferenceLimits& limits) {
  if (!ValidLimits(limits)) return false;
  const ReferenceSample now = At(t_us);
  limits_ = limits;
  Plan(t_us, now);
  return true;
}

void ReferenceGenerator::Plan(std::int64_t t0_us, const ReferenceSample& start) {
  t0_us_ = t0_us;
  start_ = start;
  start_.a = 0.0;
  for (int i = 0; i < 3; ++i) seg_dt_[i] = seg_a_[i] = 0.0;
  const double a = limits_.a_max;
  const double vmax = limits_.v_max;
  const double v0 = start.v;
  if (mode_ == TargetMode::kVelocity) {
    const double vt = std::clamp(target_, -vmax, vmax);
    const double dv = vt - v0;
    seg_dt_[0] = std::abs(dv) / a;
    seg_a_[0] = dv >= 0 ? a : -a;
    return;
  }
  // Position: choose the direction from where we would stop with full braking.
  const double stop = v0 * std::abs(v0) / (2.0 * a);
  const double rem = target_ - start.p - stop;
  if (rem == 0.0) {
    seg_dt_[0] = std::abs(v0) / a;
    seg_a_[0] = v0 > 0 ? -a : a;
    return;
  }
  const double sg = rem > 0 ? 1.0 : -1.0;
  const double D = sg * (target_ - start.p);  // distance in the chosen direction
  const double w0 = sg * v0;                  // speed in the chosen direction
  // Peak speed without coasting: (wp^2 - w0^2)/2a + wp^2/2a = D.
  double wp = std::sqrt(std::max(0.0, (2.0 * a * D + w0 * w0) / 2.0));
  double coast = 0.0;
  if (wp > vmax) {
    wp = vmax;
    const double d_acc = (wp * wp - w0 * w0) / (2.0 * (wp >= w0 ? a : -a));
    const double d_dec = wp * wp / (2.0 * a);
    coast = std::max(0.0, (D - d_acc - d_dec) / wp);
  }
  seg_dt_[0] = std::abs(wp - w0) / a;
  seg_a_[0] = sg * (wp >= w0 ? a : -a);
  seg_dt_[1] = coast;
  seg_a_[1] = 0.0;
  seg_dt_[2] = wp / a;
  seg_a_[2] = -sg * a;
}

ReferenceSample ReferenceGenerator::At(std::int64_t t_us) const {
  double t = std::max(0.0, static_cast<double>(t_us - t0_us_) * 1e-6);
  ReferenceSample s = start_;
  for (int i = 0; i < 3; ++i) {
    const double dt = std::min(t, seg_dt_[i]);
    s.p += s.v * dt + 0.5 * seg_a_[i] * dt * dt;
    s.v += seg_a_[i] * dt;
    if (t < seg_dt_[i]) {
      s.a = seg_a_[i];
      return s;
    }
    t -= seg_dt_[i];
  }
  // Hold: exact target in position mode (removes round-off of the segment sums).
  if (mode_ == TargetMode::kPosition) {
    s.p = target_;
    s.v = 0.0;
  } else {
    s.p += s.v * t;
  }
  s.a = 0.0;
  return s;
}

}  // namespace aemc::control
