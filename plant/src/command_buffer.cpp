// CommandBuffer: time-ordered activation, horizon stepping, hold and fallback of commands.
#include "aemc/plant/command_buffer.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "validate.h"

namespace aemc::plant {

namespace {
constexpr std::int64_t kNever = std::numeric_limits<std::int64_t>::max();

bool all_finite(const std::vector<double>& v) {
  return std::all_of(v.begin(), v.end(), [](double x) { return std::isfinite(x); });
}

// In the order of EndOfHorizon.
constexpr const char* kRuleNames[] = {"hold", "ramp", "safe"};
constexpr std::size_t kRules = sizeof kRuleNames / sizeof kRuleNames[0];
}  // namespace

const char* to_string(EndOfHorizon rule) {
  const auto i = static_cast<std::size_t>(rule);
  return i < kRules ? kRuleNames[i] : "invalid";
}

std::optional<EndOfHorizon> parse_end_of_horizon(const std::string& text) {
  for (std::size_t i = 0; i < kRules; ++i) {
    if (text == kRuleNames[i]) return static_cast<EndOfHorizon>(i);
  }
  return std::nullopt;
}

const char* to_string(SubmitResult r) {
  switch (r) {
    case SubmitResult::kAccepted:
      return "accepted";
    case SubmitResult::kStale:
      return "stale";
    case SubmitResult::kInvalid:
      return "invalid";
    case SubmitResult::kExpired:
      return "expired";
  }
  return "invalid";
}

void CommandBufferConfig::validate(const std::string& field) const {
  detail::require_range(field + ".nu", static_cast<std::int64_t>(nu), 1, 64);
  detail::require_range(field + ".max_horizon", static_cast<std::int64_t>(max_horizon), 0, 4096);
  detail::require_range(field + ".max_pending", static_cast<std::int64_t>(max_pending), 1, 1024);
  if (!safe_u.empty() && safe_u.size() != nu) {
    detail::fail(field + ".safe_u", "(size " + std::to_string(safe_u.size()) + ")",
                 "must be empty or have size nu = " + std::to_string(nu));
  }
  for (std::size_t i = 0; i < safe_u.size(); ++i) {
    detail::require_finite(field + ".safe_u[" + std::to_string(i) + "]", safe_u[i]);
  }
  if (static_cast<std::size_t>(end_of_horizon) >= kRules) {
    detail::fail(field + ".end_of_horizon", std::to_string(static_cast<int>(end_of_horizon)),
                 "must be hold, ramp or safe");
  }
  detail::require_range(field + ".ramp_us", ramp_us, 0, 3600LL * 1000000);
}

namespace {
CommandBufferConfig validated(const CommandBufferConfig& c) {
  c.validate();
  CommandBufferConfig out = c;
  if (out.safe_u.empty()) out.safe_u.assign(out.nu, 0.0);
  return out;
}
}  // namespace

CommandBuffer::CommandBuffer(const CommandBufferConfig& config)
    : config_(validated(config)),
      slots_(config_.max_pending + 1),
      active_(slots_.size()),
      current_(config_.safe_u),
      now_us_(std::numeric_limits<std::int64_t>::min()) {
  for (Slot& s : slots_) s.values.assign((1 + config_.max_horizon) * config_.nu, 0.0);
}

bool CommandBuffer::valid(const Command& cmd) const {
  if (cmd.u.size() != config_.nu || !all_finite(cmd.u)) return false;
  if (cmd.apply_at_us < 0 || cmd.valid_us <= 0) return false;
  if (cmd.horizon_u.size() > config_.max_horizon) return false;
  if (cmd.horizon_dt_us < 0 || (!cmd.horizon_u.empty() && cmd.horizon_dt_us == 0)) return false;
  for (const std::vector<double>& row : cmd.horizon_u) {
    if (row.size() != config_.nu || !all_finite(row)) return false;
  }
  return true;
}

bool CommandBuffer::valid(const CommandView& cmd) const {
  if (cmd.nu != config_.nu || cmd.u == nullptr) return false;
  if (!std::all_of(cmd.u, cmd.u + cmd.nu, [](double x) { return std::isfinite(x); })) return false;
  if (cmd.apply_at_us < 0 || cmd.valid_us <= 0) return false;
  if (cmd.horizon_len > config_.max_horizon) return false;
  if (cmd.horizon_len > 0 && cmd.horizon == nullptr) return false;
  if (cmd.horizon_dt_us < 0 || (cmd.horizon_len > 0 && cmd.horizon_dt_us == 0)) return false;
  const double* h_end = cmd.horizon + cmd.horizon_len * cmd.nu;
  return cmd.horizon_len == 0 ||
         std::all_of(cmd.horizon, h_end, [](double x) { return std::isfinite(x); });
}

std::size_t CommandBuffer::end_steps(std::int64_t dt_us, std::size_t horizon_len) const {
  if (horizon_len == 0 || config_.end_of_horizon == EndOfHorizon::kHold) return 0;
  if (config_.end_of_horizon == EndOfHorizon::kSafe || config_.ramp_us <= dt_us) return 1;
  // The first step m with m dt >= ramp_us applies the safe command.
  return static_cast<std::size_t>((config_.ramp_us + dt_us - 1) / dt_us);
}

std::int64_t CommandBuffer::entry_time(const Slot& s, std::size_t index) const {
  return detail::saturating_add(s.ref_us,
                                detail::saturating_mul(static_cast<std::int64_t>(index), s.dt_us));
}

std::size_t CommandBuffer::index_at(const Slot& s, std::int64_t t_us) const {
  if (s.horizon_len == 0 || t_us < s.ref_us) return 0;
  std::int64_t since = 0;
  if (__builtin_sub_overflow(t_us, s.ref_us, &since)) return s.last_index;
  const std::int64_t q = since / s.dt_us;
  return q >= static_cast<std::int64_t>(s.last_index) ? s.last_index : static_cast<std::size_t>(q);
}

void CommandBuffer::set_current(const Slot& s, std::size_t index) {
  const std::size_t nu = config_.nu;
  const std::size_t entry = std::min(index, s.horizon_len);
  applied_.horizon_index = entry;
  applied_.end_step = index - entry;
  const auto first = s.values.begin() + static_cast<std::ptrdiff_t>(entry * nu);
  if (index == entry) {
    std::copy(first, first + static_cast<std::ptrdiff_t>(nu), current_.begin());
    return;
  }
  // Ramp step m = index - H: the line from the last entry (at the end of its step) to the safe
  // command (ramp_us later), taken at the end of step m; kSafe and the last step: safe.
  const double m = static_cast<double>(index - entry);
  const double frac = config_.end_of_horizon == EndOfHorizon::kRamp && config_.ramp_us > 0
                          ? m * static_cast<double>(s.dt_us) / static_cast<double>(config_.ramp_us)
                          : 1.0;
  for (std::size_t j = 0; j < nu; ++j) {
    const double last = first[static_cast<std::ptrdiff_t>(j)];
    current_[j] = frac < 1.0 ? last + (config_.safe_u[j] - last) * frac : config_.safe_u[j];
  }
}

std::int64_t CommandBuffer::next_change_us() const {
  std::int64_t next = kNever;
  for (const Slot& s : slots_) {
    if (s.pending) next = std::min(next, s.effect_us);
  }
  if (active_ < slots_.size() && !applied_.fallback) {
    const Slot& a = slots_[active_];
    next = std::min(next, a.expiry_us);
    const std::size_t index = applied_.horizon_index + applied_.end_step;
    if (index < a.last_index) next = std::min(next, entry_time(a, index + 1));
  }
  return next;
}

std::size_t CommandBuffer::pending() const {
  return static_cast<std::size_t>(
      std::count_if(slots_.begin(), slots_.end(), [](const Slot& s) { return s.pending; }));
}

void CommandBuffer::count_step(const Slot& s, std::size_t index) {
  if (index >= 1 && index <= s.horizon_len) ++counters_.horizon_steps_used;
  // The rule takes over once per command, also when a late command starts in it.
  if (index > s.horizon_len && applied_.end_step == 0) ++counters_.horizon_ends;
}

void CommandBuffer::activate(std::size_t slot, std::int64_t t_us) {
  active_ = slot;
  const Slot& s = slots_[slot];
  const std::size_t k = index_at(s, t_us);
  applied_.has_command = true;
  applied_.seq = s.seq;
  applied_.t_us = t_us;
  applied_.fallback = false;
  applied_.since_us = t_us;
  applied_.end_step = 0;  // a new command: its rule has not taken over yet
  count_step(s, k);
  if (s.late) ++counters_.late_applied;
  set_current(s, k);
}

void CommandBuffer::process(std::int64_t t_us) {
  for (std::int64_t next = next_change_us(); next <= t_us && next != kNever;
       next = next_change_us()) {
    // Activations due now, oldest effect time first, then lowest seq.
    while (true) {
      std::size_t best = slots_.size();
      for (std::size_t i = 0; i < slots_.size(); ++i) {
        const Slot& s = slots_[i];
        if (!s.pending || s.effect_us > next) continue;
        if (best == slots_.size() || s.effect_us < slots_[best].effect_us ||
            (s.effect_us == slots_[best].effect_us && s.seq < slots_[best].seq)) {
          best = i;
        }
      }
      if (best == slots_.size()) break;
      slots_[best].pending = false;
      if (active_ < slots_.size() && slots_[best].seq <= slots_[active_].seq) {
        ++counters_.superseded;
        continue;
      }
      activate(best, slots_[best].effect_us);
    }
    // Then expiry or the next horizon entry of the command in force.
    if (active_ < slots_.size() && !applied_.fallback) {
      const Slot& a = slots_[active_];
      if (next >= a.expiry_us) {
        applied_.fallback = true;
        applied_.since_us = next;
        ++counters_.fallbacks;
        std::copy(config_.safe_u.begin(), config_.safe_u.end(), current_.begin());
      } else if (const std::size_t index = applied_.horizon_index + applied_.end_step;
                 index < a.last_index && next >= entry_time(a, index + 1)) {
        applied_.since_us = next;
        count_step(a, index + 1);
        set_current(a, index + 1);
      }
    }
  }
}

void CommandBuffer::shift_clock(std::int64_t delta_us) {
  for (Slot& s : slots_) {
    s.ref_us += delta_us;
    s.effect_us += delta_us;
    s.expiry_us += delta_us;
  }
  applied_.t_us += delta_us;
  applied_.since_us += delta_us;
  if (now_us_ != std::numeric_limits<std::int64_t>::min()) now_us_ += delta_us;
}

void CommandBuffer::advance(std::int64_t t_us) {
  if (t_us < now_us_) t_us = now_us_;
  process(t_us);
  now_us_ = t_us;
}

const std::vector<double>& CommandBuffer::at(std::int64_t t_us) {
  advance(t_us);
  return current_;
}

SubmitResult CommandBuffer::submit(const Command& cmd, std::int64_t arrival_us) {
  advance(arrival_us);
  if (!valid(cmd)) {
    ++counters_.invalid;
    return SubmitResult::kInvalid;
  }
  return accept(cmd.seq, cmd.apply_at_us, cmd.u.data(), cmd.horizon_dt_us, cmd.horizon_u.size(),
                cmd.valid_us, now_us_, [&](std::size_t i) { return cmd.horizon_u[i].data(); });
}

SubmitResult CommandBuffer::submit(const CommandView& cmd, std::int64_t arrival_us) {
  advance(arrival_us);
  if (!valid(cmd)) {
    ++counters_.invalid;
    return SubmitResult::kInvalid;
  }
  return accept(cmd.seq, cmd.apply_at_us, cmd.u, cmd.horizon_dt_us, cmd.horizon_len,
                cmd.valid_us, now_us_, [&](std::size_t i) { return cmd.horizon + i * cmd.nu; });
}

template <typename Entry>
SubmitResult CommandBuffer::accept(std::uint64_t seq, std::int64_t apply_at_us, const double* u,
                                   std::int64_t dt_us, std::size_t horizon_len,
                                   std::int64_t valid_us, std::int64_t arrival, Entry entry) {
  if (has_accepted_ && seq <= highest_seq_) {
    ++counters_.stale;
    return SubmitResult::kStale;
  }
  const std::int64_t ref = apply_at_us != 0 ? apply_at_us : arrival;
  const std::int64_t expiry = detail::saturating_add(ref, valid_us);
  if (arrival >= expiry) {
    ++counters_.expired;
    return SubmitResult::kExpired;
  }
  ++counters_.accepted;
  has_accepted_ = true;
  highest_seq_ = seq;

  std::size_t free = slots_.size();
  if (pending() >= config_.max_pending) {  // full: drop the least recent waiting command
    for (std::size_t i = 0; i < slots_.size(); ++i) {
      if (slots_[i].pending && (free == slots_.size() || slots_[i].seq < slots_[free].seq)) {
        free = i;
      }
    }
    ++counters_.overflow;
  } else {
    for (std::size_t i = 0; i < slots_.size(); ++i) {
      if (i != active_ && !slots_[i].pending) {
        free = i;
        break;
      }
    }
  }
  Slot& s = slots_[free];
  s.seq = seq;
  s.ref_us = ref;
  s.effect_us = std::max(arrival, ref);
  s.expiry_us = expiry;
  s.dt_us = dt_us;
  s.horizon_len = horizon_len;
  s.last_index = horizon_len + end_steps(dt_us, horizon_len);
  s.late = apply_at_us != 0 && arrival > apply_at_us;
  s.pending = true;
  const auto nu = static_cast<std::ptrdiff_t>(config_.nu);
  std::copy(u, u + nu, s.values.begin());
  for (std::size_t i = 0; i < s.horizon_len; ++i) {
    const double* row = entry(i);
    std::copy(row, row + nu, s.values.begin() + static_cast<std::ptrdiff_t>(i + 1) * nu);
  }
  process(arrival);  // takes effect now if due now
  return SubmitResult::kAccepted;
}

}  // namespace aemc::plant
