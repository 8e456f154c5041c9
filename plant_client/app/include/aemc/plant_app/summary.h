// What one aemc-plant run did: counts, pacing, fallback, tracking error and T_i statistics,
// as text for the console and as JSON (--summary-json).
#pragma once

#include <chrono>
#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <ostream>
#include <string>
#include <vector>

#include "aemc/plant_app/config.h"

namespace aemc::plant_app {

/// One sample as the loop handled it.
struct SampleRecord {
  std::uint64_t seq = 0;
  int ch = 0;                          ///< sensor channel (config `sensors`; 0 otherwise)
  std::int64_t t_us = 0;               ///< plant time of the sample
  std::int64_t clock_us = 0;           ///< plant clock = t_us + plant_clock_offset_us
  std::optional<std::uint32_t> ticks;  ///< rotary: the raw stamp counter
  double y = 0.0;            ///< the measurement (with sensor noise / encoder quantisation)
  double position = 0.0;     ///< true position (m) or angle (rad)
  double velocity = 0.0;     ///< true velocity (m/s) or angular rate (rad/s)
  double u = 0.0;            ///< the input in force (N or N m)
  bool has_applied = false;  ///< the measurement carries the `applied` echo
  std::uint64_t applied_seq = 0;
  std::int64_t applied_t_us = 0;
  bool fallback = true;  ///< the safe command is in force (before the first command too)
  std::chrono::steady_clock::time_point wall;  ///< when it was handled
};

/// Count, mean, standard deviation (population), min, max and 99th percentile (nearest rank)
/// of intervals; NaN (JSON null) when there are none.
struct IntervalStats {
  std::uint64_t n = 0;
  double mean_s = 0.0, std_s = 0.0, min_s = 0.0, max_s = 0.0, p99_s = 0.0;
  /// From whole-microsecond intervals (exact sums, so 40 ms steps give a 40 ms mean exactly).
  static IntervalStats From(std::vector<std::int64_t> intervals_us);
  nlohmann::json ToJson() const;
};

struct LinkSummary {
  std::uint64_t submitted = 0;
  std::uint64_t delivered = 0;  ///< deliveries that came due (copies included)
  std::uint64_t duplicated = 0;
  std::uint64_t reordered = 0;
  /// Dropped, per reason: loss_bernoulli, loss_ge_good, loss_ge_bad (the Link); for the uplink
  /// also not_connected, backpressure, error (the transport refused the publish).
  std::map<std::string, std::uint64_t> dropped;
  std::uint64_t dropped_total = 0;
  /// Deliveries still scheduled when the run ended (never published / never submitted).
  std::uint64_t pending_at_end = 0;
  /// Uplink: deliveries the transport could not take (not connected) that were kept in the
  /// offline buffer, how many of them were published later, and how many were still in it at
  /// the end; delivered = published + dropped by the transport + offline_at_end.
  std::uint64_t offline_buffered = 0;
  std::uint64_t offline_sent = 0;
  std::uint64_t offline_at_end = 0;
  nlohmann::json ToJson() const;
};

/// One sensor channel of a plant with `sensors` (ch = its index): its samples, what was
/// published and what its own uplink did (the totals are in Summary::samples, published and
/// uplink). samples + uplink.duplicated = published + uplink.dropped_total +
/// uplink.pending_at_end + uplink.offline_at_end.
struct ChannelSummary {
  std::uint64_t samples = 0;
  std::uint64_t published = 0;  ///< copies included
  std::uint64_t published_duplicates = 0;
  LinkSummary uplink;
  nlohmann::json ToJson() const;
};

struct Summary {
  std::string version;
  std::string plant_id;
  PlantKind kind = PlantKind::kMass;
  double pace = 1.0;
  std::uint64_t seed = 1;
  std::string stopped_by;                       ///< "duration" or "stop" (signal / RequestStop)
  double duration_s = 0.0;                      ///< plant time covered
  double wall_s = 0.0;                          ///< steady-clock time of the paced loop
  std::chrono::steady_clock::time_point start;  ///< plant time 0 (not in the JSON)
  std::int64_t plant_clock_offset_us = 0;

  std::uint64_t samples = 0;
  std::uint64_t published = 0;  ///< measurements handed to the transport, copies included
  std::uint64_t published_duplicates = 0;  ///< of which second copies (uplink duplication)
  LinkSummary uplink;                      ///< with sensors: the sum over the sensors' uplinks
  LinkSummary downlink;
  /// Per sensor channel (config `sensors`); empty for a single-sensor plant.
  std::vector<ChannelSummary> channels;

  struct Commands {
    std::uint64_t received = 0;  ///< messages on the command topic
    std::uint64_t decoded = 0;   ///< passed decoding, handed to the downlink link
    /// Rejected before the link: the codec's reasons (malformed_json, wrong_size, non_finite,
    /// ...), retained (a retained command is stale by construction), wrong_topic.
    std::map<std::string, std::uint64_t> rejected;
    std::uint64_t rejected_total = 0;
    // The command buffer's verdicts on the delivered ones:
    std::uint64_t accepted = 0, stale = 0, invalid = 0, expired = 0, superseded = 0, overflow = 0,
                  late_applied = 0, horizon_steps_used = 0;
    std::uint64_t took_effect = 0;  ///< distinct commands that were in force at some time
  } commands;

  struct Fallback {
    std::uint64_t count = 0;  ///< times a command ran out of validity (safe command took over)
    double total_s = 0.0;     ///< plant time in fallback after a command had been in force
    double waiting_s = 0.0;   ///< plant time on the safe command before the first command
    bool at_end = true;       ///< on the safe command when the run ended
  } fallback;

  /// Changes of the value in force, and samples, at which the command in force was past its
  /// apply reference + valid_us (checked from the commands as submitted, independently of the
  /// buffer). Must be 0.
  std::uint64_t applied_after_validity = 0;

  struct Pacing {
    std::uint64_t events = 0;
    std::uint64_t overruns = 0;
    double tolerance_ms = 0.0;
    double max_lateness_ms = 0.0;
    double p99_lateness_ms = 0.0;
  } pacing;

  struct Tracking {
    bool has_target = false;
    double target = 0.0;
    std::string mode = "position";
    double last_change_s = 0.0;  ///< plant time of the last target change
    double settle_after_s = 0.0;
    std::uint64_t samples = 0;    ///< samples in the window
    double rms = 0.0, max = 0.0;  ///< of (true position or velocity) - target
  } tracking;

  struct Targets {
    std::uint64_t received = 0, rejected = 0, changes = 0;
  } targets;

  IntervalStats ti_sampled;    ///< between consecutive samples
  IntervalStats ti_published;  ///< between the stamps of the samples published, in stamp order

  std::uint64_t inbox_overflow = 0;  ///< inbound messages dropped because the loop fell behind
  std::uint64_t connects = 0, connection_losses = 0;
  std::string connect_error;  ///< why the newest connection attempt failed (empty: none did)

  /// "matrices" plants: the true state at the end, and the largest |u_k| in force per input
  /// over the run (checked at every change of the value in force); in the JSON only then.
  std::vector<double> final_state;
  std::vector<double> u_max_abs;

  nlohmann::json ToJson() const;
  void WriteText(std::ostream& os) const;
};

}  // namespace aemc::plant_app
