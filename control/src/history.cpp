// Measurement and command histories.
#include "aemc/control/history.h"

#include <algorithm>
#include <stdexcept>

namespace aemc::control {

MeasurementHistory::MeasurementHistory(std::size_t capacity) : capacity_(capacity) {
  if (capacity < 2) throw std::invalid_argument("history: capacity must be >= 2");
  entries_.reserve(capacity);
}

std::size_t MeasurementHistory::UpperBound(std::int64_t t_us) const {
  return static_cast<std::size_t>(
      std::upper_bound(entries_.begin(), entries_.end(), t_us,
                       [](std::int64_t t, const HistoryEntry& e) { return t < e.t_us; }) -
      entries_.begin());
}

std::size_t MeasurementHistory::Insert(std::size_t i, const HistoryEntry& e) {
  if (entries_.size() == capacity_) {
    entries_.erase(entries_.begin());
    if (i > 0) --i;
  }
  entries_.insert(entries_.begin() + static_cast<std::ptrdiff_t>(i), e);
  return i;
}

CommandHistory::CommandHistory(std::size_t capacity, int nu)
    : capacity_(capacity), safe_(VecU::Zero(nu)) {
  if (capacity < 2) throw std::invalid_argument("command history: capacity must be >= 2");
  entries_.reserve(capacity);
}

void CommandHistory::Sort() {
  // Insertion sort on (time, seq): nearly sorted, and std::stable_sort may allocate.
  auto less = [](const CommandEntry& a, const CommandEntry& b) {
    return a.effect_us != b.effect_us ? a.effect_us < b.effect_us : a.seq < b.seq;
  };
  for (std::size_t i = 1; i < entries_.size(); ++i) {
    for (std::size_t j = i; j > 0 && less(entries_[j], entries_[j - 1]); --j) {
      std::swap(entries_[j], entries_[j - 1]);
    }
  }
}

void CommandHistory::Record(const CommandEntry& e) {
  // Superseded planned commands: lower seq, due at or after this one.
  for (std::size_t i = entries_.size(); i-- > 0;) {
    const CommandEntry& o = entries_[i];
    if (o.effect_us < e.effect_us) break;
    if (o.seq < e.seq && o.state == CommandEntry::State::kPlanned) {
      entries_.erase(entries_.begin() + static_cast<std::ptrdiff_t>(i));
    }
  }
  if (entries_.size() == capacity_) entries_.erase(entries_.begin());
  const auto pos = std::upper_bound(
      entries_.begin(), entries_.end(), e,
      [](const CommandEntry& a, const CommandEntry& b) {
        return a.effect_us != b.effect_us ? a.effect_us < b.effect_us : a.seq < b.seq;
      });
  entries_.insert(pos, e);
}

std::int64_t CommandHistory::Confirm(std::uint64_t seq, std::int64_t t_us,
                                     std::int64_t sample_t_us) {
  std::int64_t changed = INT64_MAX;
  bool found = false;
  for (auto& e : entries_) {
    if (e.seq == seq) {
      found = true;
      if (e.effect_us != t_us || e.state == CommandEntry::State::kLost ||
          (e.on_arrival && e.ref_us != t_us)) {
        changed = std::min({changed, e.effect_us, t_us});
      }
      e.effect_us = t_us;
      if (e.on_arrival) e.ref_us = t_us;
      e.state = CommandEntry::State::kConfirmed;
    } else if (e.seq > seq && e.effect_us <= sample_t_us &&
               e.state == CommandEntry::State::kPlanned) {
      e.state = CommandEntry::State::kLost;
      changed = std::min(changed, e.effect_us);
    }
  }
  if (!found) return INT64_MIN;
  Sort();
  return changed;
}

namespace {
// Never in force: the plant rejects a command arriving at or after r + valid.
bool ExpiredOnArrival(const CommandEntry& e) {
  return e.valid_us > 0 && e.effect_us >= e.ref_us + e.valid_us;
}
// Value index in force at t (0: u, k >= 1: horizon entry k - 1), counted from ref.
Eigen::Index IndexAt(const CommandEntry& e, std::int64_t t_us) {
  const Eigen::Index H = e.horizon.cols();
  if (H == 0 || e.horizon_dt_us <= 0 || t_us < e.ref_us) return 0;
  return std::min<Eigen::Index>((t_us - e.ref_us) / e.horizon_dt_us, H);
}
}  // namespace

std::ptrdiff_t CommandHistory::Active(std::int64_t t_us) const {
  // Highest seq among non-lost commands in effect by t_us.
  std::ptrdiff_t best = -1;
  for (std::size_t i = 0; i < entries_.size() && entries_[i].effect_us <= t_us; ++i) {
    const CommandEntry& e = entries_[i];
    if (e.state == CommandEntry::State::kLost || ExpiredOnArrival(e)) continue;
    if (best < 0 || e.seq > entries_[static_cast<std::size_t>(best)].seq) {
      best = static_cast<std::ptrdiff_t>(i);
    }
  }
  return best;
}

VecU CommandHistory::At(std::int64_t t_us) const {
  const std::ptrdiff_t i = Active(t_us);
  if (i < 0) return safe_;
  const CommandEntry& e = entries_[static_cast<std::size_t>(i)];
  if (e.valid_us > 0 && t_us >= e.ref_us + e.valid_us) return safe_;
  const Eigen::Index k = IndexAt(e, t_us);
  if (k > 0) return e.horizon.col(k - 1);
  return e.u;
}

std::int64_t CommandHistory::NextChange(std::int64_t t_us) const {
  std::int64_t next = INT64_MAX;
  // The next command taking effect.
  const auto it = std::upper_bound(
      entries_.begin(), entries_.end(), t_us,
      [](std::int64_t t, const CommandEntry& x) { return t < x.effect_us; });
  if (it != entries_.end()) next = it->effect_us;
  const std::ptrdiff_t i = Active(t_us);
  if (i >= 0) {
    const CommandEntry& e = entries_[static_cast<std::size_t>(i)];
    const Eigen::Index k = IndexAt(e, t_us);
    if (k < e.horizon.cols() && e.horizon_dt_us > 0) {
      next = std::min(next, e.ref_us + (k + 1) * e.horizon_dt_us);  // next horizon boundary
    }
    if (e.valid_us > 0 && t_us < e.ref_us + e.valid_us) {
      next = std::min(next, e.ref_us + e.valid_us);
    }
  }
  return next;
}

}  // namespace aemc::control
