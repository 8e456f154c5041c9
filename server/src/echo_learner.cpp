// EchoLearner: rings of offset and delay samples taken from command echoes.
#include "aemc/server/echo_learner.h"

#include <algorithm>
#include <stdexcept>
#include <string>

namespace aemc::server {

namespace {
constexpr std::size_t kSentSlots = 1024;  // commands remembered for matching their echoes
}

EchoLearner::EchoLearner(std::size_t window) : window_(window) {
  if (window < 1 || window > 4096) {
    throw std::invalid_argument("echo window = " + std::to_string(window) + ": allowed 1..4096");
  }
  sent_.resize(kSentSlots);
  offsets_.resize(window);
  delays_.resize(window);
  scratch_.reserve(window);
}

void EchoLearner::OnSent(std::uint64_t seq, std::int64_t send_us, std::int64_t apply_at_us,
                         std::int64_t reply_stamp_us) {
  sent_[seq % kSentSlots] = Sent{seq, send_us, apply_at_us, reply_stamp_us, true, false};
}

void EchoLearner::Push(std::vector<std::int64_t>* ring, std::size_t* next, std::size_t* count,
                       std::int64_t v) {
  (*ring)[*next] = v;
  *next = (*next + 1) % ring->size();
  *count = std::min(*count + 1, ring->size());
}

bool EchoLearner::OnEcho(std::uint64_t seq, std::int64_t applied_us) {
  Sent& s = sent_[seq % kSentSlots];
  if (!s.valid || s.seq != seq || s.echoed) return false;
  s.echoed = true;
  if (s.apply_at_us == 0 || applied_us > s.apply_at_us) {
    Push(&offsets_, &offset_next_, &offset_count_, applied_us - s.send_us);
  }
  Push(&delays_, &delay_next_, &delay_count_, applied_us - s.stamp_us);
  scratch_.assign(delays_.begin(), delays_.begin() + static_cast<std::ptrdiff_t>(delay_count_));
  const auto mid = scratch_.begin() + static_cast<std::ptrdiff_t>(scratch_.size() / 2);
  std::nth_element(scratch_.begin(), mid, scratch_.end());
  delay_median_us_ = *mid;
  return true;
}

std::int64_t EchoLearner::offset_down_us() const {
  if (offset_count_ == 0) return 0;
  return *std::min_element(offsets_.begin(),
                           offsets_.begin() + static_cast<std::ptrdiff_t>(offset_count_));
}

std::optional<double> EchoLearner::delay_s() const {
  if (delay_count_ == 0) return std::nullopt;
  return static_cast<double>(delay_median_us_) * 1e-6;
}

std::int64_t EchoLearner::delay_us() const { return delay_count_ == 0 ? 0 : delay_median_us_; }

void EchoLearner::Reset() {
  for (auto& s : sent_) s.valid = false;
  offset_next_ = offset_count_ = 0;
  delay_next_ = delay_count_ = 0;
  delay_median_us_ = 0;
}

}  // namespace aemc::server
