// Learning the downlink clock offset and the loop delay from command echoes, without clock
// synchronisation (architecture.md section 4), robust to bad echoes and self-healing.
#pragma once

#include <cstdint>
#include <vector>

namespace aemc::control {

/// What the stamps prove about an echo "command seq took effect at plant time t".
enum class EchoVerdict : std::uint8_t {
  kOk,
  kUnknown,          ///< seq never sent or no longer remembered (nothing to check it against)
  kAfterSample,      ///< t after the stamp of the sample that echoes it (it was in force there)
  kBeforeAnswered,   ///< t before the stamp of the measurement the command answered
  kBeforeApplyAt,    ///< a scheduled command cannot take effect before its apply_at
  kAcrossClockStep,  ///< sent before a detected plant clock step: its time is on the old clock
};
const char* to_string(EchoVerdict v) noexcept;

/// Echoes refused by the plausibility gate, by reason, and the self-healing events.
struct DelayCounters {
  std::uint64_t echo_after_sample = 0;
  std::uint64_t echo_before_answered = 0;
  std::uint64_t echo_before_apply_at = 0;
  std::uint64_t echo_across_clock_step = 0;
  /// A scheduled command was still not in force stale_after after its apply time (the echo kept
  /// naming an older command, or none): the offset was dropped and re-learned from probes.
  std::uint64_t commands_not_applied = 0;
};

/// The plant echoes, in each measurement, the seq of the command in force and the plant time
/// it took effect, max(arrival, apply_at). With the server's send time of that seq this gives
///   offset_down = (plant arrival time - server send time)
/// = plant/server clock offset + the downlink delay, and the loop delay
///   delay = plant apply time - plant stamp of the measurement the command answered,
/// both on one clock. A command to be applied as early as reliably possible is then stamped
/// apply_at = server_now + offset_down + margin (plant clock).
///
/// The echoed time is the arrival only when the command was sent "apply on arrival"
/// (apply_at = 0) or arrived after its apply_at; a command applied on time only bounds its
/// arrival from above. Taking such bounds as samples would ratchet the offset up by the margin
/// every window, so only exact samples count, and when none came for a window of commands the
/// next command is sent as an on-arrival probe, which keeps a delay that shrinks tracked as well
/// as one that grows.
///
/// Bad evidence: every echo is first checked against what the stamps prove (Check()); the
/// offset is not the minimum of the exact samples but their (trim+1)-th smallest, trim =
/// max(1, window/8), so up to `trim` samples below the truth, by any amount, move it only to
/// another correct sample; it is learned once trim+1 samples are in.
///
/// Self-healing: OnSample() notices a scheduled command that should have been in force for
/// stale_after but is not (scheduled into the plant's past: the offset is wrong, or the plant
/// clock stepped), and Suspect() then sends on-arrival probes at once; the first exact samples
/// after it replace the window.
class DelayEstimator {
 public:
  /// `window`: how many recent distinct echoes the estimates run over.
  /// @throws std::invalid_argument if window < 1 or > 65536.
  explicit DelayEstimator(std::size_t window = 64);

  /// A command was sent at server time `server_send_us` in reply to the measurement stamped
  /// `meas_stamp_us` (plant clock), asking for `apply_at_us` (0 = on arrival).
  void OnSent(std::uint64_t seq, std::int64_t server_send_us, std::int64_t meas_stamp_us,
              std::int64_t apply_at_us);
  /// Command `seq` never left (its publish failed): forgotten, so that neither its echo nor its
  /// absence is evidence; a probe that did not leave is due again.
  void OnNotSent(std::uint64_t seq);
  /// The plausibility gate for an echo of `seq` at applied_us carried by the sample stamped
  /// sample_us. Changes nothing; Count() records a refusal.
  EchoVerdict Check(std::uint64_t seq, std::int64_t applied_us, std::int64_t sample_us) const;
  void Count(EchoVerdict v);
  /// Echo of command `seq` applied at plant time `applied_us` (which passed Check()). Returns
  /// true the first time a seq is echoed (later echoes of the same command repeat it and
  /// change nothing), false for a seq never sent or no longer remembered.
  bool OnEcho(std::uint64_t seq, std::int64_t applied_us);
  /// Every accepted sample stamped sample_us that carries echo evidence: the seq in force, or
  /// none (in_force false). True when it proves a scheduled command overdue by stale_after_us
  /// (commands_not_applied counted, Suspect() done). stale_after_us <= 0: never.
  bool OnSample(bool in_force, std::uint64_t seq, std::int64_t sample_us,
                std::int64_t stale_after_us);
  /// The learned offset is in doubt: every command goes on arrival until trim+1 new exact
  /// samples are in, which replace the old ones. The old offset still predicts arrivals.
  void Suspect();
  /// The plant clock stepped (detected by the caller) while commands up to next_seq - 1 were
  /// out: their echoes are refused (kAcrossClockStep); Suspect().
  void ClockStepped(std::uint64_t next_seq);

  bool learned() const { return learned_; }
  /// The robust low estimate of (apply - send) over the window [us]; 0 before learned.
  std::int64_t offset_down_us() const { return learned_ ? offset_us_ : 0; }
  /// Plant time at which a command sent now can be applied: server_now + offset + margin;
  /// 0 ("apply on arrival") before anything is learned, when a probe is due, and while
  /// suspect.
  std::int64_t ApplyAt(std::int64_t server_now_us, std::int64_t margin_us) const;
  /// Plant time a command sent now arrives, by the learned offset (0 before learned).
  std::int64_t ExpectedArrival(std::int64_t server_now_us) const {
    return learned() ? server_now_us + offset_down_us() : 0;
  }
  /// True when no exact offset sample came in the last `window` commands sent.
  bool probe_due() const { return sent_since_exact_ >= window_; }
  bool suspect() const { return suspect_; }
  std::uint64_t probes() const { return probes_; }
  /// Shortest loop delay (sample to actuation) over the window [s]; 0 before learned. The
  /// minimum, like the offset, because gaps (lost measurements, a periodic server answering
  /// with an older sample) only ever lengthen individual delays; every echo passed the gate.
  double loop_delay_s() const;
  const DelayCounters& counters() const { return counters_; }
  std::size_t trim() const { return trim_; }
  /// Starts over from an offset learned elsewhere (a session checkpoint, already converted to
  /// this server's clock) and its loop delay [us]: as Reset(), then the offset is known but in
  /// doubt (suspect()): commands go on arrival, predicted to the arrival it tells, until trim+1
  /// exact samples on this server's own clock replace it. An offset of a clock it cannot check
  /// never schedules a command.
  void Seed(std::int64_t offset_us, std::int64_t loop_delay_us);
  /// Clears everything but the counters (plant restarted: its clock changed).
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
  const Sent* Find(std::uint64_t seq) const;
  void AddOffset(std::int64_t offset_us);

  std::size_t window_;
  std::size_t trim_;
  std::vector<Sent> sent_;  // ring indexed by seq % size
  std::vector<std::int64_t> offsets_;  // exact arrival - send samples
  std::vector<std::int64_t> scratch_;  // for the order statistic (no allocation per sample)
  std::vector<std::int64_t> delays_;
  std::size_t next_offset_ = 0, count_offsets_ = 0;
  std::size_t next_ = 0;
  std::size_t count_ = 0;
  std::size_t sent_since_exact_ = 0;
  std::int64_t offset_us_ = 0;
  bool learned_ = false;
  bool suspect_ = false;
  bool refilling_ = false;  // suspect, and the window restarted with new samples
  std::uint64_t first_valid_seq_ = 0;  // echoes of older seqs: across a clock step
  std::uint64_t newest_in_force_ = 0;  // newest seq an echo named
  std::uint64_t last_sent_ = 0;
  std::uint64_t probes_ = 0;
  DelayCounters counters_;
};

}  // namespace aemc::control
