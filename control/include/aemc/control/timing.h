// Sampling intervals from stamps: interval guards and hardware counter unwrapping.
#pragma once

#include <cstdint>

#include "aemc/control/types.h"

namespace aemc::control {

/// Accepted range of T_i = t_k - t_{k-1}.
struct IntervalLimits {
  double min_interval_s = 1e-6;  ///< T_i at or below this is "stamp not increasing"
  double max_interval_s = 5.0;   ///< T_i above this is rejected as absurd
};

/// Classifies an interval. kOk, kStampNotIncreasing or kIntervalTooLong.
Status CheckInterval(std::int64_t prev_us, std::int64_t now_us, const IntervalLimits& lim);

/// Unwraps a free-running b-bit hardware counter with tick dt into an unbounded tick count,
/// using a coarse clock (the receiver's, any epoch, microseconds) to count whole wraps during
/// long silences: among the unwrapped candidates, before or after the newest sample, it picks
/// the one closest to what the coarse clock says elapsed, so a reordered (late) sample maps to
/// its true place before the newest one. The newest sample stays the reference. Correct as long
/// as the coarse clock's error over one gap stays below half a wrap period (2^(b-1) dt: 3.28 s
/// for 16 bits at 0.1 ms).
class CounterUnwrapper {
 public:
  /// @throws std::invalid_argument unless 1 <= bits <= 62 and tick_s > 0.
  CounterUnwrapper(int bits, double tick_s);

  /// Unwrapped tick count for `raw` received at coarse time `coarse_us`. Returns false (state
  /// untouched) if raw >= 2^bits.
  bool Unwrap(std::uint64_t raw, std::int64_t coarse_us, std::int64_t* ticks);
  /// Converts unwrapped ticks to microseconds.
  std::int64_t ToMicros(std::int64_t ticks) const;
  void Reset() { started_ = false; }
  double wrap_period_s() const { return static_cast<double>(modulus_) * tick_s_; }
  int bits() const { return bits_; }

 private:
  int bits_;
  double tick_s_;
  std::int64_t modulus_;
  bool started_ = false;
  std::int64_t last_ticks_ = 0;
  std::uint64_t last_raw_ = 0;
  std::int64_t last_coarse_us_ = 0;
};

}  // namespace aemc::control
