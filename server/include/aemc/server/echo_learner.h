// Learning the downlink offset and the loop delay from the plant's command echoes, without
// clock synchronisation (architecture.md section 4).
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <vector>

namespace aemc::server {

/// The plant applies a command at max(arrival, apply_at_us) (apply_at_us = 0: on arrival) and
/// echoes, in each measurement, the seq and plant time of the command in force. With the
/// server's send time of that seq:
///  - offset_down = min over the last `window` informative echoes of (applied - send): the
///    plant/server clock offset plus the fastest downlink delay. Only echoes of commands that
///    were applied on arrival (apply_at_us = 0, or applied after apply_at_us: arrived late) are
///    informative; a command applied at its apply_at_us only says it arrived in time, and
///    learning from it would feed the margin back into the offset (apply_at = send + offset +
///    margin gives applied - send = offset + margin, and the offset would creep up by the
///    margin every window).
///  - delay = median over the last `window` echoes of (applied - stamp of the measurement the
///    command answered), both plant clock: the sample-to-actuation delay, buffering included.
class EchoLearner {
 public:
  /// @throws std::invalid_argument unless 1 <= window <= 4096.
  explicit EchoLearner(std::size_t window = 64);

  /// Command `seq` sent at server time `send_us`, to be applied at plant time `apply_at_us`
  /// (0 = on arrival), in reply to the measurement stamped `reply_stamp_us` (plant clock).
  void OnSent(std::uint64_t seq, std::int64_t send_us, std::int64_t apply_at_us,
              std::int64_t reply_stamp_us);
  /// Echo of command `seq` applied at plant time `applied_us`. True the first time a
  /// remembered seq is echoed; repeats and unknown seqs change nothing.
  bool OnEcho(std::uint64_t seq, std::int64_t applied_us);

  bool offset_learned() const { return offset_count_ > 0; }
  /// @pre offset_learned().
  std::int64_t offset_down_us() const;
  /// Median sample-to-apply delay [s]; nullopt until an echo was learned from.
  std::optional<double> delay_s() const;
  /// The same in microseconds, 0 until learned.
  std::int64_t delay_us() const;
  /// Forgets everything (the plant restarted: its clock changed).
  void Reset();

 private:
  struct Sent {
    std::uint64_t seq = 0;
    std::int64_t send_us = 0;
    std::int64_t apply_at_us = 0;
    std::int64_t stamp_us = 0;
    bool valid = false;
    bool echoed = false;
  };
  static void Push(std::vector<std::int64_t>* ring, std::size_t* next, std::size_t* count,
                   std::int64_t v);

  std::size_t window_;
  std::vector<Sent> sent_;  // indexed by seq % size
  std::vector<std::int64_t> offsets_, delays_;
  std::size_t offset_next_ = 0, offset_count_ = 0;
  std::size_t delay_next_ = 0, delay_count_ = 0;
  std::int64_t delay_median_us_ = 0;  // recomputed on every delay sample
  std::vector<std::int64_t> scratch_;
};

}  // namespace aemc::server
