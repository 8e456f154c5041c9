// SeqWindow: a sorted vector of (seq, stamp), small enough that insertion by move is cheap.
#include "aemc/loop/seq_window.h"

#include <algorithm>
#include <stdexcept>
#include <string>

namespace aemc::loop {

SeqWindow::SeqWindow(std::size_t capacity) : capacity_(capacity) {
  if (capacity < 2) {
    throw std::invalid_argument("seq window capacity = " + std::to_string(capacity) +
                                ": must be >= 2");
  }
  entries_.reserve(capacity + 1);
}

SeqWindow::Verdict SeqWindow::Check(std::uint64_t seq, std::int64_t t_us) const {
  if (entries_.empty()) return Verdict::kNew;
  const auto it = std::lower_bound(
      entries_.begin(), entries_.end(), seq,
      [](const std::pair<std::uint64_t, std::int64_t>& e, std::uint64_t s) { return e.first < s; });
  if (it != entries_.end() && it->first == seq) return Verdict::kDuplicate;
  if (it == entries_.begin() && entries_.size() >= capacity_) return Verdict::kTooOld;
  if (it != entries_.begin() && !(std::prev(it)->second < t_us)) return Verdict::kStampBackwards;
  if (it != entries_.end() && !(t_us < it->second)) return Verdict::kStampBackwards;
  return Verdict::kNew;
}

bool SeqWindow::Holds(std::uint64_t seq, std::int64_t t_us) const {
  const auto it = std::lower_bound(
      entries_.begin(), entries_.end(), seq,
      [](const std::pair<std::uint64_t, std::int64_t>& e, std::uint64_t s) { return e.first < s; });
  return it != entries_.end() && it->first == seq && it->second == t_us;
}

void SeqWindow::Insert(std::uint64_t seq, std::int64_t t_us) {
  const auto it = std::lower_bound(
      entries_.begin(), entries_.end(), seq,
      [](const std::pair<std::uint64_t, std::int64_t>& e, std::uint64_t s) { return e.first < s; });
  entries_.insert(it, {seq, t_us});
  if (entries_.size() > capacity_) entries_.erase(entries_.begin());
}

}  // namespace aemc::loop
