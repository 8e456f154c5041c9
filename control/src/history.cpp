// Measurement and command histories.
#include "aemc/control/history.h"

#include <algorithm>
#include <stdexcept>
#include <string>

namespace aemc::control {

MeasurementHistory::MeasurementHistory(std::size_t capacity) : capacity_(capacity) {
  if (capacity < 2) {
    throw std::invalid_argument("history: capacity = " + std::to_string(capacity) +
                                ": must be >= 2");
  }
  buf_.resize(2 * capacity);
}

std::size_t MeasurementHistory::UpperBound(std::int64_t t_us) const {
  const auto first = buf_.begin() + static_cast<std::ptrdiff_t>(head_);
  return static_cast<std::size_t>(
      std::upper_bound(first, first + static_cast<std::ptrdiff_t>(size_), t_us,
                       [](std::int64_t t, const HistoryEntry& e) { return t < e.t_us; }) -
      first);
}

std::size_t MeasurementHistory::Insert(std::size_t i, const HistoryEntry& e) {
  if (size_ == capacity_) {  // drop the oldest
    ++head_;
    --size_;
    if (i > 0) --i;
  }
  if (head_ + size_ == buf_.size()) {  // window at the end of the storage: compact
    std::move(buf_.begin() + static_cast<std::ptrdiff_t>(head_), buf_.end(), buf_.begin());
    head_ = 0;
  }
  const auto first = buf_.begin() + static_cast<std::ptrdiff_t>(head_);
  std::move_backward(first + static_cast<std::ptrdiff_t>(i),
                     first + static_cast<std::ptrdiff_t>(size_),
                     first + static_cast<std::ptrdiff_t>(size_ + 1));
  first[static_cast<std::ptrdiff_t>(i)] = e;
  ++size_;
  return i;
}

namespace {
bool Before(std::int64_t ta, std::uint64_t sa, std::int64_t tb, std::uint64_t sb) {
  return ta != tb ? ta < tb : sa < sb;
}
}  // namespace

CommandHistory::CommandHistory(std::size_t capacity, int nu)
    : capacity_(capacity), nu_(nu), safe_(VecU::Zero(nu)), ramp_value_(VecU::Zero(nu)) {
  if (capacity < 2 || capacity > 1u << 20) {
    throw std::invalid_argument("command history: capacity = " + std::to_string(capacity) +
                                ": allowed 2..1048576");
  }
  if (nu < 1 || nu > kMaxInputs) {
    throw std::invalid_argument("command history: nu = " + std::to_string(nu) +
                                ": allowed 1.." + std::to_string(kMaxInputs));
  }
  buf_.resize(2 * capacity);
  pool_.resize(capacity * static_cast<std::size_t>(nu) * kMaxHorizon);
  free_.reserve(capacity);
  Clear();
}

void CommandHistory::Clear() {
  head_ = size_ = 0;
  free_.clear();
  for (std::size_t i = capacity_; i-- > 0;) free_.push_back(static_cast<std::int32_t>(i));
}

void CommandHistory::Erase(std::size_t i) {
  Slot* first = begin();
  if (first[i].pool >= 0) free_.push_back(first[i].pool);
  if (i == 0) {
    ++head_;
  } else {
    std::move(first + i + 1, end(), first + i);
  }
  --size_;
  // Later marks may have named the erased record (Record renews those after a middle erase).
  if (i == 0 && size_ > 0) UpdateBest(0, 0);
}

std::int64_t CommandHistory::IndexAt(const Slot& r, std::int64_t t_us) {
  if (r.horizon_len == 0 || r.horizon_dt_us <= 0 || t_us < r.ref_us) return 0;
  return std::min<std::int64_t>((t_us - r.ref_us) / r.horizon_dt_us, r.last_index);
}

void CommandHistory::UpdateBest(std::size_t i, std::size_t changed_until) {
  Slot* first = begin();
  for (std::size_t k = i; k < size_; ++k) {
    Slot& r = first[k];
    const Slot old = r;
    const Slot* prev = k > 0 ? &first[k - 1] : nullptr;
    r.has_best = prev != nullptr && prev->has_best;
    if (r.has_best) {
      r.best_seq = prev->best_seq;
      r.best_effect_us = prev->best_effect_us;
    }
    // Never in force: lost, or echoed at/after its expiry (the plant rejects it as expired).
    const bool usable = r.state != CommandEntry::State::kLost &&
                        !(r.valid_us > 0 && r.effect_us >= r.ref_us + r.valid_us);
    if (usable && (!r.has_best || r.seq > r.best_seq)) {
      r.has_best = true;
      r.best_seq = r.seq;
      r.best_effect_us = r.effect_us;
    }
    // Past the changed records, an unchanged mark leaves every later one as it was.
    if (k >= changed_until && r.has_best == old.has_best && r.best_seq == old.best_seq &&
        r.best_effect_us == old.best_effect_us) {
      break;
    }
  }
}

void CommandHistory::Record(const CommandEntry& e) {
  // Older planned commands due at or after this one stay: the higher seq shadows them while
  // it is assumed to arrive, and if an echo shows it lost, one of them may be what the plant
  // applied (it arrived, the newer one did not).
  if (size_ == capacity_) Erase(0);
  if (head_ + size_ == buf_.size()) {  // window at the end of the storage: compact
    std::move(begin(), end(), buf_.data());
    head_ = 0;
  }
  Slot* first = begin();
  const std::size_t pos = static_cast<std::size_t>(
      std::upper_bound(first, end(), e,
                       [](const CommandEntry& a, const Slot& b) {
                         return Before(a.effect_us, a.seq, b.effect_us, b.seq);
                       }) -
      first);
  std::move_backward(first + pos, end(), end() + 1);
  ++size_;
  Slot& r = first[pos];
  r = Slot();
  r.seq = e.seq;
  r.ref_us = e.ref_us;
  r.effect_us = e.effect_us;
  r.valid_us = e.valid_us;
  r.u = e.u;
  r.state = e.state;
  r.on_arrival = e.on_arrival;
  const Eigen::Index H = std::min<Eigen::Index>(e.horizon.cols(), kMaxHorizon);
  if (H > 0 && e.horizon_dt_us > 0) {
    r.pool = free_.back();
    free_.pop_back();
    r.horizon_len = static_cast<std::int16_t>(H);
    r.horizon_dt_us = e.horizon_dt_us;
    // Steps of the end-of-horizon rule (as plant::CommandBuffer counts them): none to hold;
    // the safe command at once; a ramp until m dt >= ramp_us.
    std::int64_t steps = 0;
    if (end_rule_ == EndOfHorizon::kSafe ||
        (end_rule_ == EndOfHorizon::kRamp && ramp_us_ <= r.horizon_dt_us)) {
      steps = 1;
    } else if (end_rule_ == EndOfHorizon::kRamp) {
      steps = (ramp_us_ + r.horizon_dt_us - 1) / r.horizon_dt_us;
    }
    r.last_index = H + steps;
    double* dst = pool_.data() + static_cast<std::size_t>(r.pool) *
                                     static_cast<std::size_t>(nu_) * kMaxHorizon;
    for (Eigen::Index k = 0; k < H; ++k) {
      for (int j = 0; j < nu_; ++j) dst[k * nu_ + j] = e.horizon(j, k);
    }
  }
  UpdateBest(pos, pos);
}

std::int64_t CommandHistory::Confirm(std::uint64_t seq, std::int64_t t_us,
                                     std::int64_t sample_t_us, std::int64_t* changed_if_unknown) {
  std::int64_t changed = INT64_MAX;
  std::size_t dirty = size_;  // first record whose running mark may change
  std::size_t dirty_last = 0;  // last record whose own state changed
  std::size_t found = size_;
  Slot* first = begin();
  for (std::size_t i = 0; i < size_; ++i) {
    Slot& r = first[i];
    if (r.seq == seq) {
      found = i;
    } else if (r.seq > seq && r.effect_us <= sample_t_us &&
               r.state == CommandEntry::State::kPlanned) {
      r.state = CommandEntry::State::kLost;
      changed = std::min(changed, r.effect_us);
      dirty = std::min(dirty, i);
      dirty_last = i;
    }
  }
  if (found == size_) {
    // Unknown (dropped, superseded) but still news: the newer ones had not taken effect.
    if (dirty < size_) UpdateBest(dirty, dirty_last);
    if (changed_if_unknown != nullptr) *changed_if_unknown = changed;
    return INT64_MIN;
  }
  Slot& r = first[found];
  const bool moves = r.effect_us != t_us;
  if (moves || r.state == CommandEntry::State::kLost || (r.on_arrival && r.ref_us != t_us)) {
    changed = std::min({changed, r.effect_us, t_us});
    dirty = std::min(dirty, found);
    dirty_last = std::max(dirty_last, found);
  }
  r.state = CommandEntry::State::kConfirmed;
  if (r.on_arrival) r.ref_us = t_us;
  if (moves) {
    // Move the record to its place in (effect, seq) order.
    const Slot moved = r;
    std::size_t j = found;
    if (Before(t_us, seq, r.effect_us, seq)) {
      while (j > 0 && Before(t_us, seq, first[j - 1].effect_us, first[j - 1].seq)) {
        first[j] = first[j - 1];
        --j;
      }
    } else {
      while (j + 1 < size_ && Before(first[j + 1].effect_us, first[j + 1].seq, t_us, seq)) {
        first[j] = first[j + 1];
        ++j;
      }
    }
    first[j] = moved;
    first[j].effect_us = t_us;
    dirty = std::min({dirty, j, found});
    dirty_last = std::max({dirty_last, j, found});
  }
  if (dirty < size_) UpdateBest(dirty, dirty_last);
  return changed;
}

std::int64_t CommandHistory::ConfirmNone(std::int64_t sample_t_us) {
  std::int64_t changed = INT64_MAX;
  // Planned commands the model has in force at the sample cannot have taken effect (or not
  // by then): mark them lost until what remains in force is nothing, an expired command, or a
  // confirmed one (then the echo contradicts the model, which is left as it is).
  for (std::size_t guard = 0; guard <= size_; ++guard) {
    const Slot* a = Active(sample_t_us);
    if (a == nullptr || a->state != CommandEntry::State::kPlanned) break;
    if (a->valid_us > 0 && sample_t_us >= a->ref_us + a->valid_us) break;
    const std::size_t i = static_cast<std::size_t>(a - begin());
    begin()[i].state = CommandEntry::State::kLost;
    changed = std::min(changed, a->effect_us);
    UpdateBest(i, i);
  }
  return changed;
}

std::int64_t CommandHistory::MarkLost(std::uint64_t seq) {
  for (std::size_t i = 0; i < size_; ++i) {
    Slot& r = begin()[i];
    if (r.seq != seq) continue;
    if (r.state == CommandEntry::State::kLost) return INT64_MAX;
    r.state = CommandEntry::State::kLost;
    UpdateBest(i, i);
    return r.effect_us;
  }
  return INT64_MAX;
}

const CommandHistory::Slot* CommandHistory::FirstAfter(std::int64_t t_us) const {
  return std::upper_bound(begin(), end(), t_us,
                          [](std::int64_t t, const Slot& r) { return t < r.effect_us; });
}

const CommandHistory::Slot* CommandHistory::ActiveBefore(const Slot* p) const {
  const Slot* first = begin();
  if (p == first || !p[-1].has_best) return nullptr;
  const Slot& mark = p[-1];
  if (mark.seq == mark.best_seq && mark.effect_us == mark.best_effect_us) return &mark;
  // (effect, seq) is unique: the record in force is found by its key.
  return std::lower_bound(first, p, mark, [](const Slot& r, const Slot& m) {
    return Before(r.effect_us, r.seq, m.best_effect_us, m.best_seq);
  });
}

const double* CommandHistory::ValueAt(const Slot* r, std::int64_t t_us,
                                     std::int64_t* next) const {
  if (r == nullptr || (r->valid_us > 0 && t_us >= r->ref_us + r->valid_us)) return safe_.data();
  if (r->valid_us > 0) *next = std::min(*next, r->ref_us + r->valid_us);
  const std::int64_t k = IndexAt(*r, t_us);
  if (k < r->last_index) {
    *next = std::min(*next, r->ref_us + (k + 1) * r->horizon_dt_us);  // next step boundary
  }
  if (k == 0) return r->u.data();
  const std::int64_t entry = std::min<std::int64_t>(k, r->horizon_len);
  const double* last =
      pool_.data() +
      static_cast<std::size_t>(r->pool) * static_cast<std::size_t>(nu_) * kMaxHorizon +
      static_cast<std::size_t>((entry - 1) * nu_);
  if (k == entry) return last;
  // Step m = k - H of the rule: the line from the last entry to the safe command, ramp_us long,
  // at the end of the step (the plant's formula, operation for operation); kSafe: safe.
  const double m = static_cast<double>(k - entry);
  const double frac =
      end_rule_ == EndOfHorizon::kRamp && ramp_us_ > 0
          ? m * static_cast<double>(r->horizon_dt_us) / static_cast<double>(ramp_us_)
          : 1.0;
  if (frac >= 1.0) return safe_.data();
  for (int j = 0; j < nu_; ++j) ramp_value_(j) = last[j] + (safe_(j) - last[j]) * frac;
  return ramp_value_.data();
}

void CommandHistory::PruneBefore(std::int64_t t_us) {
  const Slot* a = Active(t_us);
  if (a == nullptr || a->state != CommandEntry::State::kConfirmed) return;
  const std::size_t n = static_cast<std::size_t>(a - begin());
  if (n == 0) return;
  for (std::size_t i = 0; i < n; ++i) {
    if (begin()[i].pool >= 0) free_.push_back(begin()[i].pool);
  }
  head_ += n;
  size_ -= n;
  // The first record is now the one in force: its mark no longer depends on earlier ones.
  UpdateBest(0, 0);
}

std::vector<CommandEntry> CommandHistory::Tail(std::int64_t t_us) const {
  std::size_t first = 0;
  for (std::size_t i = size_; i-- > 0;) {
    const Slot& r = begin()[i];
    if (r.effect_us <= t_us && r.state == CommandEntry::State::kConfirmed) {
      first = i;
      break;
    }
  }
  std::vector<CommandEntry> out;
  out.reserve(size_ - first);
  for (std::size_t i = first; i < size_; ++i) {
    const Slot& r = begin()[i];
    CommandEntry e;
    e.seq = r.seq;
    e.ref_us = r.ref_us;
    e.effect_us = r.effect_us;
    e.u = r.u;
    e.valid_us = r.valid_us;
    e.on_arrival = r.on_arrival;
    e.state = r.state;
    e.horizon.resize(nu_, r.horizon_len);
    if (r.pool >= 0) {
      e.horizon_dt_us = r.horizon_dt_us;
      const double* src = pool_.data() + static_cast<std::size_t>(r.pool) *
                                             static_cast<std::size_t>(nu_) * kMaxHorizon;
      for (Eigen::Index k = 0; k < r.horizon_len; ++k) {
        for (int j = 0; j < nu_; ++j) e.horizon(j, k) = src[k * nu_ + j];
      }
    }
    out.push_back(std::move(e));
  }
  return out;
}

VecU CommandHistory::At(std::int64_t t_us) const {
  std::int64_t next = INT64_MAX;
  return Eigen::Map<const VecU>(ValueAt(Active(t_us), t_us, &next), nu_);
}

std::int64_t CommandHistory::NextChange(std::int64_t t_us) const {
  const Slot* p = FirstAfter(t_us);
  std::int64_t next = p != end() ? p->effect_us : INT64_MAX;  // the next command taking effect
  ValueAt(ActiveBefore(p), t_us, &next);
  return next;
}

}  // namespace aemc::control
