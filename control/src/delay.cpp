// DelayEstimator: windows of echo-derived offsets and loop delays.
#include "aemc/control/delay.h"

#include <algorithm>
#include <stdexcept>
#include <string>

namespace aemc::control {

namespace {
constexpr std::size_t kSentSlots = 1024;  // commands remembered for matching echoes
}

DelayEstimator::DelayEstimator(std::size_t window) : window_(window) {
  if (window < 1 || window > 65536) {
    throw std::invalid_argument("delay window = " + std::to_string(window) +
                                ": allowed 1..65536");
  }
  sent_.resize(kSentSlots);
  offsets_.resize(window);
  delays_.resize(window);
}

void DelayEstimator::OnSent(std::uint64_t seq, std::int64_t server_send_us,
                            std::int64_t meas_stamp_us, std::int64_t apply_at_us) {
  Sent& s = sent_[seq % kSentSlots];
  s = Sent{seq, server_send_us, meas_stamp_us, apply_at_us, false, true};
  if (apply_at_us == 0 && count_offsets_ > 0) {
    // A probe is out: its echo will be exact, so the next one waits for another window
    // (otherwise every command sent during one loop delay would be a probe).
    if (probe_due()) ++probes_;
    sent_since_exact_ = 0;
  } else {
    ++sent_since_exact_;
  }
}

bool DelayEstimator::OnEcho(std::uint64_t seq, std::int64_t applied_us) {
  Sent& s = sent_[seq % kSentSlots];
  if (!s.valid || s.seq != seq || s.echoed) return false;
  s.echoed = true;
  if (s.apply_at_us == 0 || applied_us > s.apply_at_us) {  // the echo is the arrival time
    offsets_[next_offset_] = applied_us - s.send_us;
    next_offset_ = (next_offset_ + 1) % window_;
    count_offsets_ = std::min(count_offsets_ + 1, window_);
    sent_since_exact_ = 0;
  }
  delays_[next_] = applied_us - s.stamp_us;
  next_ = (next_ + 1) % window_;
  count_ = std::min(count_ + 1, window_);
  return true;
}

std::int64_t DelayEstimator::offset_down_us() const {
  if (count_offsets_ == 0) return 0;
  return *std::min_element(offsets_.begin(),
                           offsets_.begin() + static_cast<long>(count_offsets_));
}

std::int64_t DelayEstimator::ApplyAt(std::int64_t server_now_us, std::int64_t margin_us) const {
  if (count_offsets_ == 0 || probe_due()) return 0;
  return server_now_us + offset_down_us() + margin_us;
}

double DelayEstimator::loop_delay_s() const {
  if (count_ == 0) return 0.0;
  return static_cast<double>(
             *std::min_element(delays_.begin(), delays_.begin() + static_cast<long>(count_))) *
         1e-6;
}

void DelayEstimator::Reset() {
  for (auto& s : sent_) s.valid = false;
  next_ = 0;
  count_ = 0;
  next_offset_ = 0;
  count_offsets_ = 0;
  sent_since_exact_ = 0;
}

}  // namespace aemc::control
