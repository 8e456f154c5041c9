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
  double y_more[kMaxOutputs - 1] = {};  ///< a multi-row channel's further rows
  EsoState state;  ///< estimate at t_us (a priori) and the innovation of this measurement
  double T_s = 0.0;
};

/// Measurements sorted by stamp, oldest dropped beyond the capacity. Storage (twice the
/// capacity, so that dropping the oldest is a moved start index and the window is compacted
/// only every `capacity` drops) is allocated once; inserting never allocates, and inserting at
/// the end moves nothing.
class MeasurementHistory {
 public:
  explicit MeasurementHistory(std::size_t capacity);
  std::size_t capacity() const { return capacity_; }
  std::size_t size() const { return size_; }
  bool empty() const { return size_ == 0; }
  const HistoryEntry& operator[](std::size_t i) const { return buf_[head_ + i]; }
  HistoryEntry& operator[](std::size_t i) { return buf_[head_ + i]; }
  const HistoryEntry& back() const { return buf_[head_ + size_ - 1]; }
  /// Index where an entry stamped t_us would go (first entry with a later stamp).
  std::size_t UpperBound(std::int64_t t_us) const;
  /// Inserts at index i (dropping the oldest when full; returns the index after the drop).
  std::size_t Insert(std::size_t i, const HistoryEntry& e);
  void Clear() { head_ = size_ = 0; }

 private:
  std::size_t capacity_;
  std::vector<HistoryEntry> buf_;  // 2 capacity; the window is [head_, head_ + size_)
  std::size_t head_ = 0, size_ = 0;
};

/// Longest command horizon (entries after the command itself).
inline constexpr int kMaxHorizon = 32;
using HorizonMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor,
                                 kMaxInputs, kMaxHorizon>;

/// What the plant applies once a command's horizon ran out (the server's copy of
/// plant::EndOfHorizon, docs/protocol.md "After the horizon"): from r + (H + 1) dt, H >= 1,
/// until the validity ends. Commands without a horizon are held for their validity.
enum class EndOfHorizon : std::uint8_t {
  kHold,  ///< the last horizon entry
  kRamp,  ///< step m (from r + (H + m) dt): last + (safe - last) min(1, m dt / ramp_us)
  kSafe,  ///< the safe command
};

/// A command as the plant's command buffer uses it. The plant times everything from the
/// reference time r (the command's apply_at, or its arrival when sent with apply_at = 0,
/// "on arrival") and applies it from the effect time max(arrival, r):
/// - in force from effect_us while no command with a higher seq has taken effect;
/// - value u, then horizon entry i from r + (i + 1) dt (a late command starts at the entry due
///   at its effect time), then the end-of-horizon rule (EndOfHorizon) until r + valid, then
///   the safe command;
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
///
/// Storage is allocated once: small records in a sliding window of twice the capacity, the
/// horizons in a separate pool of `capacity` slots. Every record carries the (effect time,
/// seq) of the command in force among it and all earlier ones, so At and NextChange are two
/// binary searches, O(log n); Record at the end is O(1), Confirm O(n) in small records.
class CommandHistory {
 public:
  CommandHistory(std::size_t capacity, int nu);
  void Clear();
  std::size_t size() const { return size_; }
  std::size_t capacity() const { return capacity_; }
  void set_safe(const VecU& u) { safe_ = u; }
  /// The plant's end-of-horizon rule and ramp time [us] (>= 0); applies to the commands
  /// recorded after the call (set it before the first). The default is kHold.
  void set_end_of_horizon(EndOfHorizon rule, std::int64_t ramp_us) {
    end_rule_ = rule;
    ramp_us_ = ramp_us;
  }

  /// Adds a command (effect_us as planned, normally ref_us); when full, the oldest record is
  /// dropped. Older planned commands due at or after its effect time are kept: shadowed by the
  /// higher seq, they are in force again if an echo shows it lost.
  void Record(const CommandEntry& e);
  /// Echo: command `seq` took effect at `t_us` and was in force at the plant's sample
  /// `sample_t_us`. Its effect time becomes t_us; its reference time too if it was sent on
  /// arrival (else it stays the planned apply time, as on the plant). Newer commands planned
  /// before the sample had not taken effect by then (lost, or late): they are marked lost, and
  /// revived with their real time if a later echo confirms them (also when `seq` itself is no
  /// longer recorded). Returns the earliest plant time whose input changed (INT64_MAX if
  /// none), or INT64_MIN if `seq` is unknown; then *changed_if_unknown (if given) receives the
  /// earliest time changed by the newer commands marked lost (INT64_MAX if none).
  std::int64_t Confirm(std::uint64_t seq, std::int64_t t_us, std::int64_t sample_t_us,
                       std::int64_t* changed_if_unknown = nullptr);
  /// A sample at `sample_t_us` echoed no command: none was in force then (protocol v1 echoes
  /// the command in force, and none on the safe command). Planned commands the model had in
  /// force at the sample are marked lost. Returns the earliest plant time whose input changed
  /// (INT64_MAX if none).
  std::int64_t ConfirmNone(std::int64_t sample_t_us);
  /// Command `seq` never left (its publish failed): marked lost, as if an echo had shown it.
  /// Returns the earliest plant time whose input changed (INT64_MAX if none or unknown).
  std::int64_t MarkLost(std::uint64_t seq);
  /// Drops the records that can no longer matter for plant times >= t_us (the oldest time a
  /// replay can reach): those before the command in force at t_us, once that command is
  /// confirmed (an unconfirmed one may still turn out lost, and an older one be in force).
  /// Lower seqs before it are superseded on the plant whatever their real time.
  void PruneBefore(std::int64_t t_us);
  /// The records a copy of this history needs to model the plant's buffer at plant times >=
  /// t_us (a session checkpoint): from the newest confirmed record in force at or before t_us
  /// (all of them if none is), in order. Record()ing them, in order, into an empty history
  /// with the same safe command and end-of-horizon rule gives the same At and NextChange for
  /// t >= t_us.
  std::vector<CommandEntry> Tail(std::int64_t t_us) const;
  /// Value in force at t_us (safe command before the first command and after expiry).
  VecU At(std::int64_t t_us) const;
  /// Next time after t_us at which the value in force may change (INT64_MAX if never).
  std::int64_t NextChange(std::int64_t t_us) const;
  /// Calls f(t0_us, t1_us, u) for the consecutive pieces of [ta_us, tb_us) over which the value
  /// in force is constant (u: pointer to its nu values, valid during the call): the same pieces
  /// and values as stepping with NextChange and At, but walking the records forward,
  /// O(log n + pieces).
  template <typename F>
  void ForEachPiece(std::int64_t ta_us, std::int64_t tb_us, F&& f) const {
    const Slot* p = FirstAfter(ta_us);
    for (std::int64_t t = ta_us; t < tb_us;) {
      std::int64_t next = p != end() ? p->effect_us : INT64_MAX;
      const double* u = ValueAt(ActiveBefore(p), t, &next);
      const std::int64_t t1 = next < tb_us ? next : tb_us;
      f(t, t1, u);
      t = t1;
      while (p != end() && p->effect_us <= t) ++p;
    }
  }

 private:
  struct Slot {
    std::uint64_t seq = 0;
    std::int64_t ref_us = 0;
    std::int64_t effect_us = 0;
    std::int64_t horizon_dt_us = 0;
    std::int64_t valid_us = 0;
    std::int64_t last_index = 0;  // horizon_len + steps of the end-of-horizon rule
    VecU u;
    std::uint64_t best_seq = 0;  // in force among this and all earlier records (if has_best)
    std::int64_t best_effect_us = 0;
    std::int32_t pool = -1;      // horizon slot, -1 without horizon
    std::int16_t horizon_len = 0;
    CommandEntry::State state = CommandEntry::State::kPlanned;
    bool on_arrival = false;
    bool has_best = false;
  };
  Slot* begin() { return buf_.data() + head_; }
  Slot* end() { return buf_.data() + head_ + size_; }
  const Slot* begin() const { return buf_.data() + head_; }
  const Slot* end() const { return buf_.data() + head_ + size_; }
  // The record in force at t_us, or nullptr.
  const Slot* Active(std::int64_t t_us) const { return ActiveBefore(FirstAfter(t_us)); }
  // First record taking effect after t_us.
  const Slot* FirstAfter(std::int64_t t_us) const;
  // The record in force given the records before p (those in effect), or nullptr.
  const Slot* ActiveBefore(const Slot* p) const;
  // Values (nu) of `r` (nullptr: none) in force at t_us; lowers *next to its next own change.
  const double* ValueAt(const Slot* r, std::int64_t t_us, std::int64_t* next) const;
  // Recomputes the running "in force" marks from index i on; records after changed_until
  // did not change themselves, so it stops at the first unchanged mark past it.
  void UpdateBest(std::size_t i, std::size_t changed_until);
  void Erase(std::size_t i);
  // Value index in force at t (0: u, 1..H: horizon entry k - 1, beyond: step k - H of the
  // end-of-horizon rule), counted from ref.
  static std::int64_t IndexAt(const Slot& r, std::int64_t t_us);
  std::size_t capacity_;
  int nu_;
  VecU safe_;
  EndOfHorizon end_rule_ = EndOfHorizon::kHold;
  std::int64_t ramp_us_ = 0;
  mutable VecU ramp_value_;   // ValueAt's result on a ramp step (valid until its next call)
  std::vector<Slot> buf_;     // 2 capacity; the records are [head_, head_ + size_)
  std::size_t head_ = 0, size_ = 0;
  std::vector<double> pool_;     // capacity * nu * kMaxHorizon
  std::vector<std::int32_t> free_;  // free horizon slots (a stack)
};

}  // namespace aemc::control
