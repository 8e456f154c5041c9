// Wire protocol v1 messages as plain structs, one per payload type (see docs/protocol.md).
#pragma once

#include <complex>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace aemc::proto {

/// Protocol version carried in every payload as "v".
inline constexpr int kVersion = 1;
/// Most reference axes a target carries (one per input: control::kMaxInputs).
inline constexpr std::size_t kMaxTargetAxes = 3;

/// The command in force at a measurement's sample instant, echoed by the plant.
struct Applied {
  std::uint64_t seq = 0;  ///< Cmd::seq of that command.
  std::int64_t t_us = 0;  ///< When the plant applied it, plant clock [us], >= 0.
};

/// Measurement, plant -> server, topic {prefix}/plant/{id}/meas.
///
/// The sample instant is given either as plant-clock time (`t_us`) or as a raw hardware
/// counter value (`ticks`) that the server unwraps with the plant's configured tick length and
/// bit width: exactly one of the two is engaged.
struct Meas {
  std::uint64_t seq = 0;               ///< +1 per sample, per plant.
  std::optional<std::int64_t> t_us;    ///< Sample instant, plant clock [us], >= 0.
  std::optional<std::uint32_t> ticks;  ///< Raw counter value at the sample [ticks], < 2^32.
  std::vector<double> y;               ///< Measured outputs of channel `ch`; size Limits::ny.
  std::uint32_t ch = 0;                ///< Sensor channel, < 16; 0 is omitted on the wire.
  std::optional<Applied> applied;      ///< Command in force at the sample, if any yet.
};

/// Planned commands after the first one, for the plant to use when commands go missing.
struct Horizon {
  std::int64_t dt_us = 0;              ///< Spacing of the planned commands [us], > 0.
  std::vector<std::vector<double>> u;  ///< u[k] applies at apply_at_us + (k+1) dt_us; 1..max.
};

/// Command, server -> plant, topic {prefix}/plant/{id}/cmd.
struct Cmd {
  std::uint64_t seq = 0;           ///< +1 per command, per plant.
  std::uint64_t in_reply_to = 0;   ///< Meas::seq of the measurement it answers.
  std::int64_t t_us = 0;           ///< Send time, server clock [us].
  std::int64_t apply_at_us = 0;    ///< When to apply, plant clock [us], >= 0; 0 = on arrival.
  std::vector<double> u;           ///< Actuator command; size Limits::nu.
  std::optional<Horizon> horizon;  ///< Optional plan for the following steps.
  std::int64_t valid_us = 0;       ///< Validity after apply_at_us [us], > 0.
};

/// Optional motion limits of a target for the reference generator.
struct MotionLimits {
  std::optional<double> v_max;  ///< Speed limit [output unit/s], > 0.
  std::optional<double> a_max;  ///< Acceleration limit [output unit/s^2], > 0.
};

/// Target, operator -> server, topic {prefix}/plant/{id}/target (retained).
struct Target {
  enum class Mode { kPosition, kVelocity };
  double r = 0.0;                      ///< Target output (position, or velocity in kVelocity).
  /// A multi-input plant's targets, one per reference axis, when "r" is an array on the wire
  /// (r_axes[0] == r); empty when "r" is a number (axis 0 alone).
  std::vector<double> r_axes;
  Mode mode = Mode::kPosition;         ///< kPosition is omitted on the wire.
  std::optional<MotionLimits> limits;  ///< Overrides of the configured limits.
};

/// Controller state, server -> anyone, topic {prefix}/plant/{id}/state. For dashboards and
/// logs; sizes follow the plant model and are not checked beyond the rules below.
struct State {
  std::int64_t t_us = 0;        ///< Publish time, server clock [us].
  std::int64_t plant_t_us = 0;  ///< Stamp of the newest estimate, plant clock [us], >= 0.
  std::vector<double> x_hat;    ///< State estimate, non-empty.
  std::vector<double> d_hat;    ///< Disturbance estimate, may be empty.
  double T_s = 0.0;             ///< Latest sampling interval T_i [s], >= 0.
  std::vector<std::complex<double>> eig_obs;  ///< Current discrete observer eigenvalues.
  std::vector<std::complex<double>> eig_ctl;  ///< Current discrete control eigenvalues.
  std::optional<double> delay_s;  ///< Learned sample-to-apply delay [s]; null until learned.
  std::map<std::string, std::uint64_t> counters;  ///< Counter name -> count.
  /// Reference output(s) at plant_t_us (what the controller tracks there), non-empty; absent
  /// (omitted on the wire) until the controller has a reference.
  std::optional<std::vector<double>> r_ref;
};

/// Availability, plant or server -> anyone, topics {prefix}/plant/{id}/status and
/// {prefix}/server/{sid}/status (retained, and the MQTT last will with kOffline).
struct Status {
  enum class State { kOnline, kOffline };
  State state = State::kOnline;
  std::optional<std::string> version;              ///< Software version, any UTF-8 text.
  std::optional<std::vector<std::string>> plants;  ///< Plant ids served (server status).
  std::optional<std::int64_t> t_us;                ///< Time of the status, sender's clock [us].
};

/// Most state entries, history entries and commands a checkpoint may carry (the codec's
/// bounds; the receiving loop checks them against its own configuration).
inline constexpr std::size_t kCheckpointMaxStates = 8;
inline constexpr std::size_t kCheckpointMaxHistory = 2;
inline constexpr std::size_t kCheckpointMaxCommands = 256;

/// A session checkpoint, server -> its successor, topic {prefix}/plant/{id}/checkpoint
/// (retained, with MQTT 5 message expiry): what a new owner of the plant needs to continue its
/// control without a transient (docs/protocol.md "Checkpoint"). Plant times are on the loop's
/// time axis (the plant clock less `shift_us`).
struct Checkpoint {
  /// One entry of the measurement history: the observer state right after a measurement.
  struct Entry {
    std::int64_t t_us = 0;   ///< Stamp [us], loop time.
    std::uint32_t ch = 0;    ///< Sensor channel of the measurement, < 16.
    double y = 0.0;          ///< Its value.
    std::vector<double> x;   ///< A priori estimate at t_us: states, then disturbances.
    double p = 0.0;          ///< Dynamic ESO noise state (0 for the static ESO).
    double e = 0.0;          ///< Pending innovation.
    std::uint32_t e_ch = 0;  ///< Channel of the pending innovation, < 16.
    double T_s = 0.0;        ///< Interval to the previous entry [s], >= 0.
  };
  /// The reference generator's plan: from (p, v, a) at t0_us, segments of duration dt[i] [s]
  /// and acceleration acc[i], towards target under v_max, a_max.
  struct Reference {
    std::int64_t t0_us = 0;
    double p = 0.0, v = 0.0, a = 0.0;
    std::vector<double> dt, acc;  ///< 3 each; dt >= 0
    double target = 0.0;
    Target::Mode mode = Target::Mode::kPosition;
    double v_max = 1.0, a_max = 1.0;  ///< > 0
  };
  /// One command of the history tail, as the plant's buffer applies it.
  struct Command {
    enum class State { kPlanned, kConfirmed, kLost };
    std::uint64_t seq = 0;
    std::int64_t ref_us = 0;     ///< Reference time (horizon and validity count from it).
    std::int64_t effect_us = 0;  ///< When it took (or is planned to take) effect.
    std::vector<double> u;       ///< Size Limits::nu.
    std::optional<Horizon> horizon;
    std::int64_t valid_us = 0;  ///< >= 0; 0 = never expires
    bool on_arrival = false;    ///< Sent with apply_at = 0.
    State state = State::kPlanned;
  };
  /// The delay learner's offset (downlink, on the sender's server clock) and least uplink lag
  /// (same clock), whose sum is clock-free, and the loop delay [us] (plant clock).
  struct Delay {
    std::int64_t offset_us = 0;
    std::int64_t uplink_us = 0;
    std::int64_t loop_us = 0;  ///< >= 0
  };
  std::int64_t t_us = 0;       ///< Publish time, sender's server clock [us].
  std::uint64_t seq = 1;       ///< Seq of the sender's next command, >= 1.
  std::uint64_t meas_seq = 0;  ///< Seq of the newest measurement.
  std::int64_t shift_us = 0;   ///< Plant clock - loop time [us].
  double T_s = 0.0;            ///< Interval the newest command gains were designed for.
  std::vector<Entry> hist;     ///< 1..kCheckpointMaxHistory, oldest first.
  Reference ref;
  std::vector<Command> cmds;   ///< 0..kCheckpointMaxCommands, in effect order.
  std::optional<Delay> delay;  ///< Absent until the delay is learned.
};

/// Member-wise equality (doubles compared with ==, so 0.0 == -0.0).
bool operator==(const Checkpoint& a, const Checkpoint& b);
inline bool operator!=(const Checkpoint& a, const Checkpoint& b) { return !(a == b); }
bool operator==(const Applied& a, const Applied& b);
bool operator==(const Meas& a, const Meas& b);
bool operator==(const Horizon& a, const Horizon& b);
bool operator==(const Cmd& a, const Cmd& b);
bool operator==(const MotionLimits& a, const MotionLimits& b);
bool operator==(const Target& a, const Target& b);
bool operator==(const State& a, const State& b);
bool operator==(const Status& a, const Status& b);
inline bool operator!=(const Applied& a, const Applied& b) { return !(a == b); }
inline bool operator!=(const Meas& a, const Meas& b) { return !(a == b); }
inline bool operator!=(const Horizon& a, const Horizon& b) { return !(a == b); }
inline bool operator!=(const Cmd& a, const Cmd& b) { return !(a == b); }
inline bool operator!=(const MotionLimits& a, const MotionLimits& b) { return !(a == b); }
inline bool operator!=(const Target& a, const Target& b) { return !(a == b); }
inline bool operator!=(const State& a, const State& b) { return !(a == b); }
inline bool operator!=(const Status& a, const Status& b) { return !(a == b); }

}  // namespace aemc::proto
