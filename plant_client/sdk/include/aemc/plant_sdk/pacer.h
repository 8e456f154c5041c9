// Real-time pacing on the steady clock: periodic deadlines, sleep_until, overruns counted.
#pragma once

#include <chrono>
#include <cstdint>

namespace aemc::plant_sdk {

/// Deadlines start + k period on std::chrono::steady_clock (k = 0, 1, ...), never drifting:
/// each deadline follows from the start, not from when the previous one was handled. A period
/// handled later than `overrun_tolerance` after its deadline is an overrun; deadlines that
/// passed entirely while one was late are skipped (counted), not caught up in a burst.
class Pacer {
 public:
  using Clock = std::chrono::steady_clock;

  /// @throws std::invalid_argument unless period > 0 and overrun_tolerance >= 0.
  Pacer(std::chrono::microseconds period, std::chrono::microseconds overrun_tolerance,
        Clock::time_point start = Clock::now());

  /// The deadline of the period to handle next.
  Clock::time_point next() const { return next_; }
  bool Due(Clock::time_point now = Clock::now()) const { return now >= next_; }
  /// Sleeps until next() (std::this_thread::sleep_until; returns at once when it has passed).
  void SleepUntilNext() const;
  /// The period whose deadline was next() was handled at `now`: counts it (and an overrun if
  /// `now` is more than the tolerance late) and moves next() to the first deadline after now.
  void Done(Clock::time_point now = Clock::now());

  std::uint64_t periods() const { return periods_; }    ///< Done() calls
  std::uint64_t overruns() const { return overruns_; }  ///< of which late
  std::uint64_t skipped() const { return skipped_; }    ///< deadlines passed over
  std::chrono::nanoseconds max_lateness() const { return max_late_; }
  std::chrono::microseconds period() const { return period_; }

 private:
  std::chrono::microseconds period_;
  std::chrono::microseconds tolerance_;
  Clock::time_point next_;
  std::uint64_t periods_ = 0, overruns_ = 0, skipped_ = 0;
  std::chrono::nanoseconds max_late_{0};
};

}  // namespace aemc::plant_sdk
