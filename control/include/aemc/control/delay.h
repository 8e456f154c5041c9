// Learning the downlink clock offset and the loop delay from command echoes, without clock
// synchronisation (architecture.md section 4).
#pragma once

#include <cstdint>
#include <vector>

namespace aemc::control {

/// The plant echoes, in each measurement, the seq of the command in force and the plant time
/// it took effect, max(arrival, apply_at). With the server's send time of that seq this gives
///   offset_down = min over recent commands of (plant arrival time - server send time)
/// = plant/server clock offset + the fastest downlink delay, and the loop delay
///   delay = plant apply time - plant stamp of the measurement the command answered,
/// both on one clock. A command to be applied as early as reliably possible is then stamped
/// apply_at = server_now + offset_down + margin (plant clock).
///
/// The echoed time is the arrival only when the command was sent "apply on arrival"
/// (apply_at = 0) or arrived after its apply_at; a command applied on time only bounds its
/// arrival from above. Taking such bounds as samples would ratchet the offset up by the margin
/// every window, so only exact samples enter the minimum, and when none came for a window of
/// commands the next command is sent as an on-arrival probe, which keeps a delay that shrinks
/// tracked as well as one that grows.
class DelayEstimator {
 public:
  /// `window`: how many recent distinct echoes the minima run over.
  /// @throws std::invalid_argument if window < 1 or > 65536.
  explicit DelayEstimator(std::size_t window = 64);

  /// A command was sent at server time `server_send_us` in reply to the measurement stamped
  /// `meas_stamp_us` (plant clock), asking for `apply_at_us` (0 = on arrival).
  void OnSent(std::uint64_t seq, std::int64_t server_send_us, std::int64_t meas_stamp_us,
              std::int64_t apply_at_us);
  /// Echo of command `seq` applied at plant time `applied_us`. Returns true the first time a
  /// seq is echoed (later echoes of the same command repeat it and change nothing), false for
  /// a seq never sent or no longer remembered.
  bool OnEcho(std::uint64_t seq, std::int64_t applied_us);

  bool learned() const { return count_offsets_ > 0; }
  /// Minimum of (apply - send) over the window [us]; 0 before anything is learned.
  std::int64_t offset_down_us() const;
  /// Plant time at which a command sent now can be applied: server_now + offset + margin;
  /// 0 ("apply on arrival") before anything is learned and when a probe is due.
  std::int64_t ApplyAt(std::int64_t server_now_us, std::int64_t margin_us) const;
  /// Plant time a command sent now arrives, by the learned offset (0 before learned).
  std::int64_t ExpectedArrival(std::int64_t server_now_us) const {
    return learned() ? server_now_us + offset_down_us() : 0;
  }
  /// True when no exact offset sample came in the last `window` commands sent.
  bool probe_due() const { return sent_since_exact_ >= window_; }
  std::uint64_t probes() const { return probes_; }
  /// Shortest loop delay (sample to actuation) over the window [s]; 0 before learned. The
  /// minimum, like the offset, because gaps (lost measurements, a periodic server answering
  /// with an older sample) only ever lengthen individual delays.
  double loop_delay_s() const;
  /// Clears everything (plant restarted: its clock changed).
  void Reset();

 private:
  struct Sent {
    std::uint64_t seq = 0;
    std::int64_t send_us = 0;
    std::int64_t stamp_us = 0;
    std::int64_t apply_at_us = 0;
    bool echoed = false;
    bool valid = false;
  };
  std::size_t window_;
  std::vector<Sent> sent_;  // ring indexed by seq % size
  std::vector<std::int64_t> offsets_;  // exact arrival - send samples
  std::vector<std::int64_t> delays_;
  std::size_t next_offset_ = 0, count_offsets_ = 0;
  std::size_t next_ = 0;
  std::size_t count_ = 0;
  std::size_t sent_since_exact_ = 0;
  std::uint64_t probes_ = 0;
};

}  // namespace aemc::control
