// Interval guards and counter unwrapping.
#include "aemc/control/timing.h"

#include <cmath>
#include <sstream>
#include <stdexcept>

namespace aemc::control {

Status CheckInterval(std::int64_t prev_us, std::int64_t now_us, const IntervalLimits& lim) {
  const double T = static_cast<double>(now_us - prev_us) * 1e-6;
  if (!(T > lim.min_interval_s)) return Status::kStampNotIncreasing;
  if (T > lim.max_interval_s) return Status::kIntervalTooLong;
  return Status::kOk;
}

CounterUnwrapper::CounterUnwrapper(int bits, double tick_s) : bits_(bits), tick_s_(tick_s) {
  if (bits < 1 || bits > 62 || !std::isfinite(tick_s) || !(tick_s > 0.0)) {
    std::ostringstream os;
    os << "counter: bits = " << bits << " (allowed 1..62), tick_s = " << tick_s
       << " (must be > 0)";
    throw std::invalid_argument(os.str());
  }
  modulus_ = std::int64_t{1} << bits;
}

bool CounterUnwrapper::Unwrap(std::uint64_t raw, std::int64_t coarse_us, std::int64_t* ticks) {
  if (raw >= static_cast<std::uint64_t>(modulus_)) return false;
  if (!started_) {
    started_ = true;
    last_ticks_ = static_cast<std::int64_t>(raw);
    last_raw_ = raw;
    last_coarse_us_ = coarse_us;
    *ticks = last_ticks_;
    return true;
  }
  const std::int64_t delta =
      (static_cast<std::int64_t>(raw) - static_cast<std::int64_t>(last_raw_) + modulus_) %
      modulus_;
  const double elapsed_ticks = static_cast<double>(coarse_us - last_coarse_us_) * 1e-6 / tick_s_;
  // Number of whole wraps (of either sign) that brings last + delta closest to last + elapsed:
  // a reordered packet, a little older than the newest, lands just before it, not one wrap
  // ahead.
  const double wraps = std::round((elapsed_ticks - static_cast<double>(delta)) /
                                  static_cast<double>(modulus_));
  const std::int64_t t = last_ticks_ + delta + static_cast<std::int64_t>(wraps) * modulus_;
  *ticks = t;
  // The reference stays the newest sample: an older (late) one does not move it.
  if (t >= last_ticks_) {
    last_ticks_ = t;
    last_raw_ = raw;
    last_coarse_us_ = coarse_us;
  }
  return true;
}

std::int64_t CounterUnwrapper::ToMicros(std::int64_t ticks) const {
  return static_cast<std::int64_t>(std::llround(static_cast<double>(ticks) * tick_s_ * 1e6));
}

}  // namespace aemc::control
