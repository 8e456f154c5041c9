// Plant-side command buffer: applies commands at their apply time, steps through the command
// horizon when later commands are missing, rejects stale ones, holds, then falls back.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace aemc::plant {

/// What the plant applies once a command's horizon has run out (after the step of its last
/// horizon entry) while the command is still valid and no newer one has taken effect. Only
/// commands with a horizon (H >= 1) have an end; a command without one is held for its
/// validity. See docs/protocol.md, "After the horizon".
enum class EndOfHorizon {
  kHold,  ///< keep the last horizon entry until the validity ends
  kRamp,  ///< step linearly from the last horizon entry to the safe command over ramp_us
  kSafe,  ///< the safe command at once
};

/// "hold", "ramp", "safe".
const char* to_string(EndOfHorizon rule);
/// The rule named by to_string(), nullopt for any other text.
std::optional<EndOfHorizon> parse_end_of_horizon(const std::string& text);

struct CommandBufferConfig {
  /// Number of inputs (size of u).
  std::size_t nu = 1;
  /// Longest horizon kept; longer horizons are rejected as invalid.
  std::size_t max_horizon = 32;
  /// Accepted commands waiting for their apply time; when full, the pending command with the
  /// lowest seq is dropped (counted as overflow).
  std::size_t max_pending = 16;
  /// Command applied when nothing valid is in force; empty means zeros(nu).
  std::vector<double> safe_u;
  /// After the horizon: the default ramps to the safe command over 200 ms, so that a plan that
  /// ends without a newer command never leaves its last (possibly large) entry applied for
  /// the whole validity. Must equal the server's command.end_of_horizon (its model of the
  /// plant).
  EndOfHorizon end_of_horizon = EndOfHorizon::kRamp;
  /// Ramp time (kRamp) [us]: the ramp advances in steps of the command's horizon_dt_us, each
  /// step applying the straight line's value at the end of the step, so the safe command is
  /// in force by the end of the last horizon entry's step + ramp_us; <= horizon_dt_us is kSafe.
  std::int64_t ramp_us = 200000;

  /// @throws std::invalid_argument naming `field`.<member>: nu in [1, 64], max_horizon in
  /// [0, 4096], max_pending in [1, 1024], safe_u empty or of size nu and finite, ramp_us in
  /// [0, 3600 s].
  void validate(const std::string& field = "command_buffer") const;
};

/// A command as the plant receives it (protocol v1 `cmd`).
struct Command {
  std::uint64_t seq = 0;
  /// Plant time (us) at which u is to take effect; 0 = on arrival.
  std::int64_t apply_at_us = 0;
  std::vector<double> u;  ///< size nu
  /// Horizon: entry i (size nu) takes over at apply_at + (i + 1) horizon_dt_us if no newer
  /// command has taken effect by then. horizon_dt_us > 0 when the horizon is not empty.
  std::int64_t horizon_dt_us = 0;
  std::vector<std::vector<double>> horizon_u;
  /// Validity after the reference time (> 0): from apply_at + valid_us the safe command; before
  /// it, once the horizon ran out, the configured end-of-horizon rule.
  std::int64_t valid_us = 0;
};

/// The same command without owning storage: u is `nu` values, the horizon `horizon_len`
/// entries of `nu` values each, stored one after the other (a column-major nu x H matrix).
/// Hosts with fixed-capacity types (the loop core's Eigen messages) submit through it without
/// allocating.
struct CommandView {
  std::uint64_t seq = 0;
  std::int64_t apply_at_us = 0;
  const double* u = nullptr;
  std::size_t nu = 0;
  std::int64_t horizon_dt_us = 0;
  const double* horizon = nullptr;
  std::size_t horizon_len = 0;
  std::int64_t valid_us = 0;
};

enum class SubmitResult {
  kAccepted,
  kStale,    ///< seq <= the highest seq accepted so far
  kInvalid,  ///< wrong sizes, non-finite values, horizon too long, bad times
  kExpired,  ///< arrived at or after apply_at + valid_us (or arrival + valid_us)
};

const char* to_string(SubmitResult r);

/// What is in force now; the plant echoes {seq, t_us} in each measurement.
struct AppliedCommand {
  bool has_command = false;  ///< false until the first command takes effect
  std::uint64_t seq = 0;     ///< seq of the command in force (or of the last one, in fallback)
  std::int64_t t_us = 0;     ///< plant time that command took effect
  /// 0: the command's u; k >= 1: horizon entry k - 1 (the last one, H, once the horizon ran
  /// out).
  std::size_t horizon_index = 0;
  /// 0 within the horizon; m >= 1: step m of the end-of-horizon rule (kHold never gets there;
  /// kSafe has one step; kRamp as many as its ramp takes). The command is still the one in
  /// force (echoed), not a fallback.
  std::size_t end_step = 0;
  /// The safe command is applied because nothing valid is in force (always true before the
  /// first command). The end-of-horizon rule's safe command is not a fallback: the command is
  /// still in force and echoed.
  bool fallback = true;
  /// Plant time the value now in force (u, horizon entry or safe command) took over.
  std::int64_t since_us = 0;
};

struct CommandBufferCounters {
  std::uint64_t accepted = 0;
  std::uint64_t stale = 0;
  std::uint64_t invalid = 0;
  std::uint64_t expired = 0;
  /// Accepted but never in force: a newer command took effect before its apply time.
  std::uint64_t superseded = 0;
  /// Accepted but dropped because max_pending commands were already waiting.
  std::uint64_t overflow = 0;
  /// Took effect after its apply_at_us (arrived late).
  std::uint64_t late_applied = 0;
  /// Times a command ran out of validity and the safe command took over.
  std::uint64_t fallbacks = 0;
  /// Times a horizon entry became the value in force.
  std::uint64_t horizon_steps_used = 0;
  /// Times a command's horizon ran out and the end-of-horizon rule (kRamp, kSafe) took over.
  std::uint64_t horizon_ends = 0;
};

/// Semantics, for a command accepted at arrival time a with reference time
/// r = apply_at_us (or a when apply_at_us = 0):
/// - seq <= highest accepted seq: rejected as stale;
/// - takes effect at max(a, r) unless a command with a higher seq has already taken effect
///   (then it is superseded); a > r (non-zero apply_at) counts as late_applied;
/// - while in force: u, then horizon entry i from r + (i + 1) dt (a late command starts at the
///   entry due at its effect time); from r + (H + 1) dt (H >= 1) the end-of-horizon rule:
///   hold the last entry, ramp step m (from r + (H + m) dt) = last + (safe - last) *
///   min(1, m dt / ramp_us), or safe; at r + valid_us the safe command (fallback counted and
///   flagged) until a newer valid command takes effect. Without a horizon, u until r + valid_us.
/// Ties at one instant: a command taking effect wins over the expiry of the previous one.
///
/// Time is monotone: submit() and at() with a time before the latest one seen act at the
/// latest one. All storage is allocated in the constructor; submit() and at() never allocate
/// and never throw.
class CommandBuffer {
 public:
  /// @throws std::invalid_argument if config.validate() does.
  explicit CommandBuffer(const CommandBufferConfig& config);

  /// Offers a command that arrived at plant time arrival_us.
  SubmitResult submit(const Command& cmd, std::int64_t arrival_us);
  SubmitResult submit(const CommandView& cmd, std::int64_t arrival_us);

  /// Advances to t_us and returns the command in force then (size nu; the reference stays
  /// valid until the next call of a non-const member).
  const std::vector<double>& at(std::int64_t t_us);

  /// The value in force at now_us().
  const std::vector<double>& current() const { return current_; }
  const AppliedCommand& applied() const { return applied_; }
  const CommandBufferCounters& counters() const { return counters_; }
  /// Latest time seen by submit() or at() (INT64_MIN before any call).
  std::int64_t now_us() const { return now_us_; }
  /// The plant clock stepped by delta_us: every time held (apply, effect, expiry, the echo,
  /// now) moves with it, so the commands keep their real-time meaning (a validity stays a
  /// real-time bound, a backward step neither extends it nor freezes the buffer's time).
  void shift_clock(std::int64_t delta_us);
  /// The next time the value in force will change by itself (activation of a pending
  /// command, horizon step or expiry), INT64_MAX if none: the caller can stop its integration
  /// there and call at().
  std::int64_t next_change_us() const;
  std::size_t pending() const;
  /// Whether any command was accepted, and the highest seq accepted (0 before): a command with
  /// a seq not above it will be rejected as stale.
  bool has_accepted() const { return has_accepted_; }
  std::uint64_t highest_seq() const { return highest_seq_; }

 private:
  struct Slot {
    std::uint64_t seq = 0;
    std::int64_t ref_us = 0;     // apply_at, or arrival when apply_at == 0
    std::int64_t effect_us = 0;  // max(arrival, ref)
    std::int64_t expiry_us = 0;  // ref + valid
    std::int64_t dt_us = 0;
    std::size_t horizon_len = 0;
    std::size_t last_index = 0;  // horizon_len + steps of the end-of-horizon rule
    bool late = false;
    bool pending = false;
    std::vector<double> values;  // (1 + max_horizon) * nu: u, then the horizon entries
  };

  bool valid(const Command& cmd) const;
  bool valid(const CommandView& cmd) const;
  // The part of submit() after validation; `entry(i)` gives horizon entry i (nu values).
  template <typename Entry>
  SubmitResult accept(std::uint64_t seq, std::int64_t apply_at_us, const double* u,
                      std::int64_t dt_us, std::size_t horizon_len, std::int64_t valid_us,
                      std::int64_t arrival, Entry entry);
  void advance(std::int64_t t_us);
  void process(std::int64_t t_us);
  void activate(std::size_t slot, std::int64_t t_us);
  // Sets the value in force to value index `index` (0: u, 1..H: horizon, beyond: end rule)
  // and the applied command's index fields.
  void set_current(const Slot& s, std::size_t index);
  std::int64_t entry_time(const Slot& s, std::size_t index) const;
  // Steps of the end-of-horizon rule for a command with this horizon (0: none, kHold).
  std::size_t end_steps(std::int64_t dt_us, std::size_t horizon_len) const;
  // Counts the value index `index` of `s` becoming the value in force (before set_current).
  void count_step(const Slot& s, std::size_t index);
  std::size_t index_at(const Slot& s, std::int64_t t_us) const;

  CommandBufferConfig config_;
  std::vector<Slot> slots_;  // max_pending + 1 (the active one)
  std::size_t active_;       // index into slots_, or slots_.size() for none
  std::vector<double> current_;
  AppliedCommand applied_;
  CommandBufferCounters counters_;
  bool has_accepted_ = false;
  std::uint64_t highest_seq_ = 0;
  std::int64_t now_us_;
};

}  // namespace aemc::plant
