// The plant side of the loop: a plant model behind an interface, the command buffer, the echo
// and the measurement seq. aemc-plant, the simulator, the tests and the load generator all
// drive this one class, so the plant half of the protocol exists once.
#pragma once

#include <cstdint>
#include <vector>

#include "aemc/loop/messages.h"
#include "aemc/plant/command_buffer.h"

namespace aemc::loop {

/// What the station needs of a plant: integrate to a host time under the input last set, and
/// take a new input. Host time is the caller's time axis (simulated time in aemc-sim, the
/// paced run time in aemc-plant); the plant clock is host time + StationConfig::clock_offset_us.
class PlantModel {
 public:
  virtual ~PlantModel() = default;
  /// Integrates from the model's current time to t_us (never backwards).
  virtual void AdvanceTo(std::int64_t t_us) = 0;
  /// The input from now on (size nu). The station calls it once at its first Advance() and
  /// then only when the value in force changes, at the instant it changes.
  virtual void SetInput(const std::vector<double>& u) = 0;
};

struct StationConfig {
  plant::CommandBufferConfig buffer;
  /// Plant clock = host time + clock_offset_us (the plant's stamps and apply times use it).
  std::int64_t clock_offset_us = 0;
};

/// Single-threaded, deterministic, no clock of its own; never allocates or throws after
/// construction.
class PlantStation {
 public:
  /// `model` may be null (a host that only needs the buffer, the echo and the seq); it must
  /// outlive the station. @throws std::invalid_argument from the command buffer config.
  PlantStation(const StationConfig& config, PlantModel* model);

  /// Advances to host time t_us: every change of the value in force before t_us (a pending
  /// command taking effect, a horizon step, an expiry) is applied to the model at its own
  /// instant, the model integrated in between. Times before the latest one act at the latest.
  void Advance(std::int64_t t_us);
  /// A command arriving at host time t_us (advances to t_us first, then offers it to the
  /// buffer and sets the model's input if the value in force changed).
  plant::SubmitResult OnCommand(const Command& c, std::int64_t t_us);
  /// Host time of the next change of the value in force (INT64_MAX if none): a host that
  /// sleeps or schedules events wakes there and calls Advance().
  std::int64_t NextEventUs() const;

  /// The measurement of a sample taken at host time t_us with outputs y (advances first):
  /// next seq, stamp t_us + clock offset, channel, and the echo of the command in force. On the
  /// safe command (before the first command, or after the last one ran out of validity) no
  /// command is in force and there is no echo (protocol v1: `applied` is the command in force,
  /// when there is one).
  Measurement Sample(std::int64_t t_us, const control::VecY& y, int channel = 0);
  /// The same with a raw hardware counter value as the stamp (rotary encoder plants).
  Measurement SampleTicks(std::int64_t t_us, std::uint64_t ticks, const control::VecY& y,
                          int channel = 0);

  /// Value in force now (size nu), what the model was last given.
  const std::vector<double>& input() const { return buffer_.current(); }
  const plant::AppliedCommand& applied() const { return buffer_.applied(); }
  const plant::CommandBuffer& buffer() const { return buffer_; }
  const plant::CommandBufferCounters& counters() const { return buffer_.counters(); }
  /// Host time the station has advanced to (INT64_MIN before the first call).
  std::int64_t now_us() const { return now_us_; }
  std::int64_t PlantClock(std::int64_t host_us) const { return host_us + config_.clock_offset_us; }
  /// The plant clock steps by delta_us (an NTP step on the plant's host, fault injection): from
  /// now on stamps, arrival and apply times are on the new clock. The times already in the
  /// buffer move with it, as on a plant that schedules on a monotonic clock and only stamps on
  /// the stepping one (docs/protocol.md): a command keeps its real-time apply instant and
  /// validity. (Kept as they were, a backward step froze the buffer's time and stretched the
  /// validity in force by |delta| in real time.)
  void StepClock(std::int64_t delta_us) {
    config_.clock_offset_us += delta_us;
    buffer_.shift_clock(delta_us);
  }
  std::int64_t HostTime(std::int64_t plant_us) const { return plant_us - config_.clock_offset_us; }
  /// Seq the next sample will have (the first is 1).
  std::uint64_t next_seq() const { return next_seq_; }

 private:
  void Apply(std::int64_t t_us);

  StationConfig config_;
  PlantModel* model_;
  plant::CommandBuffer buffer_;
  std::vector<double> last_input_;  // what the model was last given
  bool input_set_ = false;
  std::uint64_t next_seq_ = 1;
  std::int64_t now_us_ = INT64_MIN;
};

}  // namespace aemc::loop
