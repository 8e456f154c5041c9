// DelayEstimator: gated echoes, a robust low order statistic of the exact offset samples, and
// the self-healing that notices commands not being applied.
#include "aemc/control/delay.h"

#include <algorithm>
#include <stdexcept>
#include <string>

namespace aemc::control {

namespace {
constexpr std::size_t kSentSlots = 1024;  // commands remembered for matching echoes
constexpr std::uint64_t kOverdueScan = 16;  // commands after the newest in force looked at
}  // namespace

const char* to_string(EchoVerdict v) noexcept {
  switch (v) {
    case EchoVerdict::kOk: return "ok";
    case EchoVerdict::kUnknown: return "unknown_seq";
    case EchoVerdict::kAfterSample: return "applied_after_sample";
    case EchoVerdict::kBeforeAnswered: return "applied_before_answered_sample";
    case EchoVerdict::kBeforeApplyAt: return "applied_before_apply_at";
    case EchoVerdict::kAcrossClockStep: return "across_clock_step";
  }
  return "?";
}

DelayEstimator::DelayEstimator(std::size_t window) : window_(window) {
  if (window < 1 || window > 65536) {
    throw std::invalid_argument("delay window = " + std::to_string(window) +
                                ": allowed 1..65536");
  }
  trim_ = std::min(window - 1, std::max<std::size_t>(1, window / 8));
  sent_.resize(kSentSlots);
  offsets_.resize(window);
  scratch_.resize(window);
  delays_.resize(window);
}

const DelayEstimator::Sent* DelayEstimator::Find(std::uint64_t seq) const {
  const Sent& s = sent_[seq % kSentSlots];
  return s.valid && s.seq == seq ? &s : nullptr;
}

void DelayEstimator::OnSent(std::uint64_t seq, std::int64_t server_send_us,
                            std::int64_t meas_stamp_us, std::int64_t apply_at_us) {
  Sent& s = sent_[seq % kSentSlots];
  s = Sent{seq, server_send_us, meas_stamp_us, apply_at_us, false, true};
  last_sent_ = std::max(last_sent_, seq);
  if (apply_at_us == 0 && learned_) {
    // A probe is out: its echo will be exact, so the next one waits for another window
    // (otherwise every command sent during one loop delay would be a probe).
    if (probe_due()) ++probes_;
    sent_since_exact_ = 0;
  } else {
    ++sent_since_exact_;
  }
}

void DelayEstimator::OnNotSent(std::uint64_t seq) {
  Sent& s = sent_[seq % kSentSlots];
  if (!s.valid || s.seq != seq) return;
  if (s.apply_at_us == 0 && learned_) sent_since_exact_ = window_;
  s.valid = false;
}

EchoVerdict DelayEstimator::Check(std::uint64_t seq, std::int64_t applied_us,
                                  std::int64_t sample_us) const {
  if (seq < first_valid_seq_) return EchoVerdict::kAcrossClockStep;
  // The echo names the command in force at the sample: it took effect at or before it.
  if (applied_us > sample_us) return EchoVerdict::kAfterSample;
  const Sent* s = Find(seq);
  if (s == nullptr) return EchoVerdict::kUnknown;
  // It answered a sample, so it was computed after that sample was taken.
  if (applied_us < s->stamp_us) return EchoVerdict::kBeforeAnswered;
  if (s->apply_at_us != 0 && applied_us < s->apply_at_us) return EchoVerdict::kBeforeApplyAt;
  return EchoVerdict::kOk;
}

void DelayEstimator::Count(EchoVerdict v) {
  switch (v) {
    case EchoVerdict::kAfterSample: ++counters_.echo_after_sample; break;
    case EchoVerdict::kBeforeAnswered: ++counters_.echo_before_answered; break;
    case EchoVerdict::kBeforeApplyAt: ++counters_.echo_before_apply_at; break;
    case EchoVerdict::kAcrossClockStep: ++counters_.echo_across_clock_step; break;
    case EchoVerdict::kOk:
    case EchoVerdict::kUnknown: break;
  }
}

void DelayEstimator::AddOffset(std::int64_t offset_us) {
  if (suspect_ && !refilling_) {
    // The first exact sample since the offset came into doubt: start the window afresh.
    next_offset_ = 0;
    count_offsets_ = 0;
    refilling_ = true;
  }
  offsets_[next_offset_] = offset_us;
  next_offset_ = (next_offset_ + 1) % window_;
  count_offsets_ = std::min(count_offsets_ + 1, window_);
  sent_since_exact_ = 0;
  const std::size_t needed = std::min(window_, trim_ + 1);
  if (count_offsets_ < needed) return;
  // The (trim+1)-th smallest: up to trim samples below the truth cannot pull it below the
  // smallest correct one.
  const auto n = static_cast<std::ptrdiff_t>(count_offsets_);
  std::copy(offsets_.begin(), offsets_.begin() + n, scratch_.begin());
  const auto k = static_cast<std::ptrdiff_t>(std::min(count_offsets_, trim_ + 1)) - 1;
  std::nth_element(scratch_.begin(), scratch_.begin() + k, scratch_.begin() + n);
  offset_us_ = scratch_[static_cast<std::size_t>(k)];
  learned_ = true;
  suspect_ = false;
  refilling_ = false;
}

bool DelayEstimator::OnEcho(std::uint64_t seq, std::int64_t applied_us) {
  Sent& s = sent_[seq % kSentSlots];
  if (!s.valid || s.seq != seq || s.echoed) return false;
  s.echoed = true;
  if (s.apply_at_us == 0 || applied_us > s.apply_at_us) {  // the echo is the arrival time
    AddOffset(applied_us - s.send_us);
  }
  delays_[next_] = applied_us - s.stamp_us;
  next_ = (next_ + 1) % window_;
  count_ = std::min(count_ + 1, window_);
  return true;
}

bool DelayEstimator::OnSample(bool in_force, std::uint64_t seq, std::int64_t sample_us,
                              std::int64_t stale_after_us) {
  if (in_force && seq > newest_in_force_ && seq <= last_sent_) newest_in_force_ = seq;
  if (stale_after_us <= 0 || !learned_ || suspect_) return false;
  // The first scheduled command after the one in force: had it arrived in time it would have
  // taken effect at its apply_at (later ones are scheduled later still).
  const std::uint64_t last = std::min(last_sent_, newest_in_force_ + kOverdueScan);
  for (std::uint64_t q = newest_in_force_ + 1; q <= last; ++q) {
    const Sent* s = Find(q);
    if (s == nullptr || s->apply_at_us == 0) continue;
    if (sample_us - s->apply_at_us < stale_after_us) return false;
    ++counters_.commands_not_applied;
    Suspect();
    return true;
  }
  return false;
}

void DelayEstimator::Suspect() {
  if (!learned_) return;
  suspect_ = true;
  refilling_ = false;
  // The commands already out were timed by the offset in doubt: not evidence again.
  newest_in_force_ = std::max(newest_in_force_, last_sent_);
}

void DelayEstimator::ClockStepped(std::uint64_t next_seq) {
  first_valid_seq_ = std::max(first_valid_seq_, next_seq);
  Suspect();
}

std::int64_t DelayEstimator::ApplyAt(std::int64_t server_now_us, std::int64_t margin_us) const {
  if (!learned_ || suspect_ || probe_due()) return 0;
  return server_now_us + offset_us_ + margin_us;
}

double DelayEstimator::loop_delay_s() const {
  if (count_ == 0) return 0.0;
  return static_cast<double>(
             *std::min_element(delays_.begin(), delays_.begin() + static_cast<long>(count_))) *
         1e-6;
}

void DelayEstimator::Seed(std::int64_t offset_us, std::int64_t loop_delay_us) {
  Reset();
  offset_us_ = offset_us;
  learned_ = true;
  suspect_ = true;
  if (loop_delay_us > 0) {
    delays_[0] = loop_delay_us;
    next_ = 1 % window_;
    count_ = 1;
  }
}

void DelayEstimator::Reset() {
  for (auto& s : sent_) s.valid = false;
  next_ = 0;
  count_ = 0;
  next_offset_ = 0;
  count_offsets_ = 0;
  sent_since_exact_ = 0;
  offset_us_ = 0;
  learned_ = false;
  suspect_ = false;
  refilling_ = false;
  first_valid_seq_ = 0;
  newest_in_force_ = 0;
  last_sent_ = 0;
}

}  // namespace aemc::control
