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

/// Longest command horizon (entries after the command itself).
inline constexpr int kMaxHorizon = 32;
using HorizonMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor,
                                 kMaxInputs, kMaxHorizon>;

/// A command as the plant's command buffer uses it. The plant times everything from the
/// reference time r (the command's apply_at, or its arrival when sent with apply_at = 0,
/// "on arrival") and applies it from the effect time max(arrival, r):
/// - in force from effect_us while no command with a higher seq has taken effect;
/// - value u, then horizon entry i from r + (i + 1) dt (a late command starts at the entry due
///   at its effect time), the last value held until r + valid, then the safe command;
/// - a command whose effect time is at or after r + valid is never in force (the plant
///   rejects it as expired on arrival).
/// Planned (unconfirmed) commands are assumed to arrive in time: effect_us = ref_us.
struct CommandEntry {
  enum class State : std::uint8_t { kPlanned, kConfirmed, kLost };
  std::uint64_t seq = 0;
  std::int64_t ref_us = 0;      ///< plant reference time r: horizon and expiry count from it
  std::int64_t effect_us = 0;   ///< plant time it takes effect (>= ref_us on a real plant)
  VecU u;
  HorizonMat horizon;           ///< nu x H, H may be 0
  std::int64_t horizon_dt_us = 0;
  std::int64_t valid_us = 0;    ///< 0 = never expires
  /// Sent with apply_at = 0: the plant's reference time is its arrival, which only the echo
  /// tells, so Confirm moves ref_us too (otherwise only effect_us moves).
  bool on_arrival = false;
  State state = State::kPlanned;
};

/// Commands sorted by effect time (and seq): the value in force at t is that of the command
/// with the highest seq among the non-lost ones with effect time <= t (and not expired on
/// arrival), per the entry semantics above; the safe command before the first and after its
/// expiry. At one instant a command taking effect wins over the expiry of the previous one.
/// Unconfirmed commands are assumed to apply at their planned time until an echo says
/// otherwise.
class CommandHistory {
 public:
  CommandHistory(std::size_t capacity, int nu);
  void Clear() { entries_.clear(); }
  std::size_t size() const { return entries_.size(); }
  const CommandEntry& operator[](std::size_t i) const { return entries_[i]; }
  void set_safe(const VecU& u) { safe_ = u; }

  /// Adds a command (effect_us as planned, normally ref_us). Older planned commands due at or
  /// after its effect time would be superseded on the plant (a higher seq took effect first)
  /// and are dropped.
  void Record(const CommandEntry& e);
  /// Echo: command `seq` took effect at `t_us` and was in force at the plant's sample
  /// `sample_t_us`. Its effect time becomes t_us; its reference time too if it was sent on
  /// arrival (else it stays the planned apply time, as on the plant). Newer commands planned before the sample had not taken effect by then
  /// (lost, or late): they are marked lost, and revived with their real time if a later echo
  /// confirms them. Returns the earliest plant time whose input changed (INT64_MAX if none),
  /// or INT64_MIN if `seq` is unknown.
  std::int64_t Confirm(std::uint64_t seq, std::int64_t t_us, std::int64_t sample_t_us);
  /// Value in force at t_us (safe command before the first command and after expiry).
  VecU At(std::int64_t t_us) const;
  /// Next time after t_us at which the value in force may change (INT64_MAX if never).
  std::int64_t NextChange(std::int64_t t_us) const;

 private:
  // Index of the command in force at t_us, or -1.
  std::ptrdiff_t Active(std::int64_t t_us) const;
  void Sort();
  std::size_t capacity_;
  VecU safe_;
  std::vector<CommandEntry> entries_;
};

}  // namespace aemc::control
