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

CommandHistory::CommandHistory(std::size_t capacity, int nu) : capacity_(capacity), nu_(nu) {
  if (capacity < 2) throw std::invalid_argument("command history: capacity must be >= 2");
  entries_.reserve(capacity);
}

std::size_t CommandHistory::UpperBound(std::int64_t t_us) const {
  return static_cast<std::size_t>(
      std::upper_bound(entries_.begin(), entries_.end(), t_us,
                       [](std::int64_t t, const CommandEntry& e) { return t < e.t_us; }) -
      entries_.begin());
}

void CommandHistory::Record(std::uint64_t seq, std::int64_t t_us, const VecU& u) {
  if (entries_.size() == capacity_) entries_.erase(entries_.begin());
  CommandEntry e;
  e.seq = seq;
  e.t_us = t_us;
  e.u = u;
  const std::size_t i = UpperBound(t_us);
  entries_.insert(entries_.begin() + static_cast<std::ptrdiff_t>(i), e);
}

void CommandHistory::SortFrom(std::size_t) {
  // Insertion sort: the entries are nearly sorted and std::stable_sort may allocate.
  for (std::size_t i = 1; i < entries_.size(); ++i) {
    for (std::size_t j = i; j > 0 && entries_[j].t_us < entries_[j - 1].t_us; --j) {
      std::swap(entries_[j], entries_[j - 1]);
    }
  }
}

bool CommandHistory::Confirm(std::uint64_t seq, std::int64_t t_us, std::int64_t sample_t_us) {
  bool found = false;
  for (auto& e : entries_) {
    if (e.seq == seq) {
      e.t_us = t_us;
      e.confirmed = true;
      found = true;
    } else if (e.seq > seq && !e.confirmed && e.t_us <= sample_t_us) {
      e.t_us = sample_t_us + 1;
    }
  }
  if (found) SortFrom(0);
  return found;
}

VecU CommandHistory::At(std::int64_t t_us) const {
  const std::size_t i = UpperBound(t_us);
  if (i == 0) return VecU::Zero(nu_);
  return entries_[i - 1].u;
}

}  // namespace aemc::control
