// The time-driven core of the plant side: no clock and no thread of its own. The caller gives
// it what arrived (commands, connects, losses) with their times and steps it to a time; it
// decodes the commands (every bad one counted by reason), runs them through the one
// loop::PlantStation, stamps and publishes the samples with their seq and echo, keeps them
// while disconnected and sends them in order once the server listens again. PlantClient (the
// steady clock, the user's sensors and actuators) and aemc-plant (a paced simulated plant with
// impairment links, traces and a summary) are both callers of it.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <limits>
#include <map>
#include <mutex>
#include <optional>
#include <queue>
#include <string>
#include <vector>

#include "aemc/loop/plant_station.h"
#include "aemc/mqtt/transport.h"
#include "aemc/plant_sdk/command_intake.h"
#include "aemc/plant_sdk/rate_limiter.h"

namespace aemc::plant_sdk {

constexpr std::int64_t kNeverUs = std::numeric_limits<std::int64_t>::max();

/// What the transport's thread hands to the core's thread: a message, a connect or a loss,
/// with the steady-clock time it arrived.
struct Inbound {
  enum class Kind { kMessage, kConnected, kLost } kind = Kind::kMessage;
  mqtt::Message message;
  std::string cause;
  std::chrono::steady_clock::time_point at;
};

/// The only state shared with the transport's thread: its handlers enqueue (bounded, the
/// overflow counted), the core's thread drains and sleeps on it.
class Inbox {
 public:
  using Clock = std::chrono::steady_clock;
  /// Points the transport's message and connection handlers at this inbox.
  void Attach(mqtt::Transport& transport);
  void Enqueue(Inbound&& in);
  /// Moves everything queued to the back of `out`; true if RequestStop() was called.
  bool Drain(std::deque<Inbound>& out);
  /// Sleeps until `deadline`, something arrives or RequestStop(); true if woken by one of them.
  bool WaitUntil(Clock::time_point deadline);
  void RequestStop();
  bool stop_requested() const;
  std::uint64_t overflow() const;

 private:
  static constexpr std::size_t kMax = 10'000;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::deque<Inbound> queue_;
  bool stop_ = false;
  std::uint64_t overflow_ = 0;
};

/// The impairment boundary of one direction (none = every message delivered at once).
class LinkModel {
 public:
  virtual ~LinkModel() = default;
  /// Delivery times of a message sent at t_us: none = lost, two = duplicated. `ch` is the
  /// sensor channel of a measurement (0 for a command).
  virtual std::vector<std::int64_t> Submit(std::int64_t t_us, std::uint64_t seq, int ch) = 0;
};

/// A measurement on its way to the transport.
struct UplinkItem {
  std::int64_t t_us = 0;  ///< delivery (publish) time
  std::uint64_t order = 0;
  std::uint64_t seq = 0;
  int copy = 0;               ///< 0 original, 1 duplicate (the uplink duplicated it)
  std::int64_t stamp_us = 0;  ///< sample time (host time)
  int ch = 0;
  std::string payload;
  bool operator>(const UplinkItem& o) const {
    return t_us != o.t_us ? t_us > o.t_us : order > o.order;
  }
};

/// The caller's side, all optional: its own plant events, merged by the core in time order
/// with the core's, and what it wants to know for its accounting and traces.
class CoreHooks {
 public:
  virtual ~CoreHooks() = default;
  // ---- the plant ----
  /// Next sample the caller takes on its own schedule; TakeSample(t) is called at it (and
  /// calls PlantCore::Sample). Ranks after the command buffer, before the uplink, on ties.
  virtual std::int64_t NextSampleUs() const { return kNeverUs; }
  virtual void TakeSample(std::int64_t /*t_us*/) {}
  /// A continuous model's next event at or before `limit` (an encoder edge), handled by
  /// AdvanceTo(); ranks after every other event at the same time.
  virtual std::int64_t NextModelEventUs(std::int64_t /*limit*/) const { return kNeverUs; }
  /// Brings the plant to t_us (its own events before t_us handled) before the input may change.
  virtual void AdvanceTo(std::int64_t /*t_us*/) {}
  /// After the station advanced to t_us (the value in force may have changed).
  virtual void AfterAdvance(std::int64_t /*t_us*/) {}
  // ---- accounting ----
  /// An event of the core due at t_us is being handled (what: "command delivery", "command
  /// buffer change", "measurement publish"): the caller measures its lateness.
  virtual void OnDue(std::int64_t /*t_us*/, const char* /*what*/) {}
  /// A message on a topic other than the command topic; false = taken as a command anyway
  /// (the intake counts it wrong_topic).
  virtual bool OnOtherMessage(const mqtt::Message& /*m*/, std::int64_t /*t_us*/) { return false; }
  /// A command delivered to the station at t_us and what the buffer said.
  virtual void OnCommandDelivered(const loop::Command& /*c*/, std::int64_t /*t_us*/,
                                  plant::SubmitResult /*r*/) {}
  /// A measurement reached the transport side (before the publish or the offline buffer).
  virtual void OnUplinkDelivered(const UplinkItem& /*u*/) {}
  /// A publish the transport answered (kOk, or a drop other than a kept one).
  virtual void OnPublished(const UplinkItem& /*u*/, mqtt::PublishResult /*r*/,
                           bool /*from_offline*/) {}
  /// Kept while disconnected; and the oldest kept one dropped for room (not_connected).
  virtual void OnKept(const UplinkItem& /*u*/) {}
  virtual void OnKeptDropped(const UplinkItem& /*u*/) {}
};

struct CoreConfig {
  std::string plant_id;
  std::string topic_prefix = "aemc/v1";
  proto::Limits limits;  ///< sizes the command decoder
  loop::StationConfig station;
  std::size_t offline_buffer = 0;  ///< measurements kept while disconnected (0 = dropped)
  /// After a connect, the kept ones go out at the first command or after this [s].
  double offline_flush_wait_s = 0.0;
  std::string broker_uri;  ///< for the log lines
  double reject_log_interval_s = 1.0;
  std::string log_prefix;  ///< in front of every log line ("plant cil1: ")
};

struct CoreCounters {
  std::uint64_t published = 0, offline_sent = 0;
  std::uint64_t connects = 0, connection_losses = 0;
  /// Measurements dropped by the transport side: not_connected (offline buffer full or off),
  /// backpressure, error.
  std::map<std::string, std::uint64_t> dropped;
};

/// Host time: the caller's axis, in us (the steady clock since start for PlantClient, the
/// paced plant time for aemc-plant); the plant clock is host time + the station's offset.
/// Single-threaded: every call from the caller's thread.
class PlantCore {
 public:
  /// `model` (the actuators or a simulated plant), `hooks`, `downlink`, `uplink` may be null
  /// and must outlive the core; so must `transport`.
  PlantCore(const CoreConfig& config, loop::PlantModel* model, mqtt::Transport& transport,
            CoreHooks* hooks = nullptr, LinkModel* downlink = nullptr, LinkModel* uplink = nullptr);

  /// Something that arrived at host time t_us; handled in time order by Tick().
  void Receive(Inbound&& in, std::int64_t t_us);
  /// Handles every event due up to `limit` in time order (arrivals, command deliveries, changes
  /// of the value in force, the caller's samples and model events, publishes).
  void Tick(std::int64_t limit);
  /// Host time of the next event up to `limit` (kNeverUs if none).
  std::int64_t NextEventUs(std::int64_t limit) const;
  /// The station to t_us: the caller's AdvanceTo, the station's changes, AfterAdvance.
  void Advance(std::int64_t t_us);
  /// A sample taken at t_us: stamped (or `ticks` as the stamp), encoded and sent through the
  /// uplink (published now without one). Returns its measurement.
  loop::Measurement Sample(std::int64_t t_us, const control::VecY& y, int ch = 0,
                           std::optional<std::uint64_t> ticks = std::nullopt);
  /// Sends the kept measurements if connected and the server listens (a command since the
  /// connect) or offline_flush_wait_s has passed since the connect.
  void MaybeFlush();

  loop::PlantStation& station() { return station_; }
  const loop::PlantStation& station() const { return station_; }
  const CommandIntake& intake() const { return intake_; }
  const CoreCounters& counters() const { return counters_; }
  RateLimiter& limiter() { return limiter_; }
  bool link_up() const { return link_up_; }
  std::int64_t last_us() const { return last_t_; }
  /// Kept while disconnected, oldest first.
  const std::deque<UplinkItem>& offline() const { return offline_; }
  /// Ends a run: the kept ones and those still in the uplink (in delivery order) handed back,
  /// the number still in the downlink.
  std::deque<UplinkItem> TakeOffline();
  std::vector<UplinkItem> TakePendingUplink();
  std::size_t pending_downlink() const { return down_q_.size(); }

 private:
  using Clock = std::chrono::steady_clock;
  struct DownItem {
    std::int64_t t_us;
    std::uint64_t order;
    loop::Command cmd;
    bool operator>(const DownItem& o) const {
      return t_us != o.t_us ? t_us > o.t_us : order > o.order;
    }
  };
  template <typename T>
  using MinQueue = std::priority_queue<T, std::vector<T>, std::greater<T>>;
  struct Arrival {
    Inbound in;
    std::int64_t t_us;
  };
  enum class Ev { kNone, kInbound, kDown, kBuffer, kSample, kModel, kUp };
  struct Next {
    std::int64_t t = kNeverUs;
    Ev kind = Ev::kNone;
  };
  Next NextOf(std::int64_t limit) const;
  void HandleInbound(const Inbound& in, std::int64_t t);
  void HandleCommand(const mqtt::Message& m, std::int64_t t);
  void HandleDown(const DownItem& d);
  void HandleUp(const UplinkItem& u);
  enum class UpResult { kSent, kKeep, kDropped };
  UpResult PublishUp(const UplinkItem& u, bool from_offline);
  void FlushOffline();

  CoreConfig config_;
  mqtt::Transport& transport_;
  CoreHooks no_hooks_;
  CoreHooks* hooks_;
  LinkModel* downlink_;
  LinkModel* uplink_;
  std::string meas_topic_;
  CommandIntake intake_;
  loop::PlantStation station_;
  RateLimiter limiter_;
  CoreCounters counters_;

  std::int64_t last_t_ = 0;  // latest host time handled
  std::uint64_t order_ = 0;
  std::deque<Arrival> arrivals_;
  MinQueue<DownItem> down_q_;
  MinQueue<UplinkItem> up_q_;
  std::deque<UplinkItem> offline_;  // not published for want of a connection, oldest first
  bool link_up_ = false;
  // The kept measurements go out once the server is known to listen again (a command arrived
  // since the connect) or offline_flush_wait_s after the connect: published before the server
  // has resubscribed, the broker would drop them.
  bool server_heard_ = false;
  Clock::time_point flush_at_{};
};

}  // namespace aemc::plant_sdk
