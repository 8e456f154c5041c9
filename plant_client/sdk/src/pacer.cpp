// Pacer: deadlines on the steady clock.
#include "aemc/plant_sdk/pacer.h"

#include <stdexcept>
#include <string>
#include <thread>

namespace aemc::plant_sdk {

Pacer::Pacer(std::chrono::microseconds period, std::chrono::microseconds overrun_tolerance,
             Clock::time_point start)
    : period_(period), tolerance_(overrun_tolerance), next_(start) {
  if (period.count() <= 0) {
    throw std::invalid_argument("period_us: must be > 0 (got " + std::to_string(period.count()) +
                                ")");
  }
  if (overrun_tolerance.count() < 0) {
    throw std::invalid_argument("overrun_tolerance_us: must be >= 0 (got " +
                                std::to_string(overrun_tolerance.count()) + ")");
  }
}

void Pacer::SleepUntilNext() const { std::this_thread::sleep_until(next_); }

void Pacer::Done(Clock::time_point now) {
  ++periods_;
  const auto late = std::chrono::duration_cast<std::chrono::nanoseconds>(now - next_);
  if (late > max_late_) max_late_ = late;
  if (late > tolerance_) ++overruns_;
  next_ += period_;
  if (next_ <= now) {
    // Whole periods missed: resume at the first deadline after now, on the same grid.
    const auto missed = (now - next_) / period_ + 1;
    skipped_ += static_cast<std::uint64_t>(missed);
    next_ += missed * period_;
  }
}

}  // namespace aemc::plant_sdk
