// The recent measurement seqs of one plant with their stamps: duplicate detection and the
// check that stamp order agrees with seq order.
#pragma once

#include <cstddef>
#include <cstdint>
#include <utility>
#include <vector>

namespace aemc::loop {

class SeqWindow {
 public:
  enum class Verdict : std::uint8_t {
    kNew,             ///< not seen, stamp between its seq neighbours' stamps
    kDuplicate,       ///< seq seen before
    kTooOld,          ///< below every seq of a full window: cannot be checked
    kStampBackwards,  ///< stamp not strictly between the stamps of its seq neighbours
  };

  /// @throws std::invalid_argument unless capacity >= 2.
  explicit SeqWindow(std::size_t capacity);

  Verdict Check(std::uint64_t seq, std::int64_t t_us) const;
  /// True if exactly (seq, t_us) was recorded: a repeat of a known measurement.
  bool Holds(std::uint64_t seq, std::int64_t t_us) const;
  /// Highest seq recorded (0 when empty).
  std::uint64_t max_seq() const { return entries_.empty() ? 0 : entries_.back().first; }
  /// Records an accepted measurement; the lowest seq is dropped beyond the capacity.
  /// @pre Check(seq, t_us) == kNew.
  void Insert(std::uint64_t seq, std::int64_t t_us);
  void Clear() { entries_.clear(); }
  std::size_t size() const { return entries_.size(); }

 private:
  std::size_t capacity_;
  std::vector<std::pair<std::uint64_t, std::int64_t>> entries_;  // sorted by seq
};

}  // namespace aemc::loop
