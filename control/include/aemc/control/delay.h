// Learning the downlink clock offset and the loop delay from command echoes, without clock
// synchronisation (architecture.md section 4).
#pragma once

#include <cstdint>
#include <vector>

namespace aemc::control {

/// The plant echoes, in each measurement, the seq of the command in force and the plant time
/// it took effect. With the server's send time of that seq this gives
///   offset_down = min over recent commands of (plant apply time - server send time)
/// = plant/server clock offset + the fastest downlink delay, and the loop delay
///   delay = plant apply time - plant stamp of the measurement the command answered,
/// both on one clock. A command to be applied as early as reliably possible is then stamped
/// apply_at = server_now + offset_down + margin (plant clock).
class DelayEstimator {
 public:
  /// `window`: how many recent distinct echoes the minimum and the median run over.
  /// @throws std::invalid_argument if window < 1 or > 65536.
  explicit DelayEstimator(std::size_t window = 64);

  /// A command was sent at server time `server_send_us` in reply to the measurement stamped
  /// `meas_stamp_us` (plant clock).
  void OnSent(std::uint64_t seq, std::int64_t server_send_us, std::int64_t meas_stamp_us);
  /// Echo of command `seq` applied at plant time `applied_us`. Returns true the first time a
  /// seq is echoed (later echoes of the same command repeat it and change nothing), false for
  /// a seq never sent or no longer remembered.
  bool OnEcho(std::uint64_t seq, std::int64_t applied_us);

  bool learned() const { return count_ > 0; }
  /// Minimum of (apply - send) over the window [us]; 0 before anything is learned.
  std::int64_t offset_down_us() const;
  /// Plant time at which a command sent now can be applied: server_now + offset + margin;
  /// 0 ("apply on arrival") before anything is learned.
  std::int64_t ApplyAt(std::int64_t server_now_us, std::int64_t margin_us) const;
  /// Median loop delay (sample to actuation) over the window [s]; 0 before learned.
  double loop_delay_s() const;
  /// Clears everything (plant restarted: its clock changed).
  void Reset();

 private:
  struct Sent {
    std::uint64_t seq = 0;
    std::int64_t send_us = 0;
    std::int64_t stamp_us = 0;
    bool echoed = false;
    bool valid = false;
  };
  std::size_t window_;
  std::vector<Sent> sent_;  // ring indexed by seq % size
  std::vector<std::int64_t> offsets_;
  std::vector<std::int64_t> delays_;
  std::size_t next_ = 0;
  std::size_t count_ = 0;
};

}  // namespace aemc::control
