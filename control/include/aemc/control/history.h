// Fixed-capacity histories: measurements with observer snapshots (for replay) and commands
// with their plant apply times (for the observer input and for prediction).
#pragma once

#include <cstdint>
#include <vector>

#include "aemc/control/eso.h"

namespace aemc::control {

/// One processed measurement and the observer state right after it.
struct HistoryEntry {
  std::int64_t t_us = 0;
  int channel = 0;
  double y = 0.0;
  EsoState state;  ///< estimate at t_us (a priori) and the innovation of this measurement
  double T_s = 0.0;
};

/// Measurements sorted by stamp, oldest dropped beyond the capacity. Storage is reserved once;
/// inserting within capacity never allocates.
class MeasurementHistory {
 public:
  explicit MeasurementHistory(std::size_t capacity);
  std::size_t capacity() const { return capacity_; }
  std::size_t size() const { return entries_.size(); }
  bool empty() const { return entries_.empty(); }
  const HistoryEntry& operator[](std::size_t i) const { return entries_[i]; }
  HistoryEntry& operator[](std::size_t i) { return entries_[i]; }
  const HistoryEntry& back() const { return entries_.back(); }
  /// Index where an entry stamped t_us would go (first entry with a later stamp).
  std::size_t UpperBound(std::int64_t t_us) const;
  /// Inserts at index i (dropping the oldest when full; returns the index after the drop).
  std::size_t Insert(std::size_t i, const HistoryEntry& e);
  void Clear() { entries_.clear(); }

 private:
  std::size_t capacity_;
  std::vector<HistoryEntry> entries_;
};

/// A command and when it is (believed to be) in force on the plant clock.
struct CommandEntry {
  std::uint64_t seq = 0;
  std::int64_t t_us = 0;
  VecU u;
  bool confirmed = false;  ///< apply time echoed by the plant
};

/// Commands sorted by apply time. Unconfirmed ones are assumed applied at their planned time
/// until an echo says otherwise.
class CommandHistory {
 public:
  CommandHistory(std::size_t capacity, int nu);
  void Clear() { entries_.clear(); }
  std::size_t size() const { return entries_.size(); }
  const CommandEntry& operator[](std::size_t i) const { return entries_[i]; }
  /// Adds a command planned for t_us.
  void Record(std::uint64_t seq, std::int64_t t_us, const VecU& u);
  /// The plant reports that command `seq` took effect at `t_us` and was still in force at its
  /// sample `sample_t_us`: moves it to its real time and pushes later-seq commands believed
  /// applied by then past the sample (they had not arrived yet, or were lost).
  /// Returns false if `seq` is not in the history.
  bool Confirm(std::uint64_t seq, std::int64_t t_us, std::int64_t sample_t_us);
  /// Command in force at t_us (zero before the first command).
  VecU At(std::int64_t t_us) const;
  /// Index of the first command with apply time > t_us.
  std::size_t UpperBound(std::int64_t t_us) const;

 private:
  void SortFrom(std::size_t i);
  std::size_t capacity_;
  int nu_;
  std::vector<CommandEntry> entries_;
};

}  // namespace aemc::control
