// The C++ plant SDK: protocol v1's plant side over MQTT around a user's own sensors and
// actuators. The user reads the sensors and writes the actuators; the SDK stamps each sample
// on a monotonic clock, publishes it with its seq and the echo of the command in force,
// decodes the commands (every bad one counted by reason), runs them through the one
// loop::PlantStation (apply at apply_at_us, horizon, validity, safe command on expiry) and
// keeps the retained online/offline status, the reconnects and the offline buffer. It is the
// time-driven PlantCore (plant_core.h) on the steady clock, with the user's actuators as the
// station's model.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "aemc/loop/plant_station.h"
#include "aemc/mqtt/transport.h"
#include "aemc/plant/command_buffer.h"
#include "aemc/plant_sdk/broker.h"
#include "aemc/plant_sdk/command_intake.h"
#include "aemc/plant_sdk/pacer.h"
#include "aemc/plant_sdk/plant_core.h"
#include "aemc/plant_sdk/rate_limiter.h"

namespace aemc::plant_sdk {

/// Version of the SDK (the project version).
const char* Version() noexcept;

struct PlantClientConfig {
  std::string plant_id = "cil1";
  std::string topic_prefix = "aemc/v1";
  /// The client id defaults to "aemc-plant-<plant_id>" in the JSON form.
  BrokerConfig broker;
  /// Outputs per sample, in [1, 4] (the loop core's capacity).
  std::size_t ny = 1;
  /// The plant's command buffer: nu (in [1, 3]), the safe command safe_u, the longest horizon
  /// (at most the protocol's 32), the end-of-horizon rule (must match the server's).
  plant::CommandBufferConfig command_buffer;
  /// Sample period of Run() [us].
  std::int64_t period_us = 40'000;
  /// A sample handled later than this after its deadline is an overrun [us].
  std::int64_t overrun_tolerance_us = 2'000;
  /// Plant clock = steady clock since the client was made + this [us]; any epoch will do
  /// (there is no clock synchronisation with the server), it only has to be monotonic.
  std::int64_t plant_clock_offset_us = 0;
  /// At most one log line per rejection reason per interval [s].
  double reject_log_interval_s = 1.0;

  /// @throws std::invalid_argument naming the field and its value.
  void Validate() const;
};

/// Parses the JSON form (docs/connect-your-plant.md): every field checked, unknown ones
/// rejected. @throws std::invalid_argument "<field>: <problem> (got <value>)".
PlantClientConfig ParsePlantClientConfig(const nlohmann::json& j);
/// Reads and parses a file. @throws std::invalid_argument prefixed with the file name.
PlantClientConfig LoadPlantClientConfig(const std::string& file);

/// One reading of the sensors.
struct Reading {
  std::vector<double> y;  ///< ny outputs
  /// A raw hardware counter as the stamp (the server's clock model maps it to time) instead of
  /// the SDK's monotonic clock.
  std::optional<std::uint64_t> ticks;
};

/// What the client did, since it was made. Balances: samples = published + kept_offline +
/// dropped (every reason); commands.received = commands.decoded + commands.rejected_total;
/// commands.decoded = buffer.accepted + stale + invalid + expired.
struct ClientCounters {
  std::uint64_t samples = 0;
  std::uint64_t published = 0;     ///< measurements handed to the transport
  std::uint64_t offline_sent = 0;  ///< of which kept while disconnected, sent after
  std::uint64_t kept_offline = 0;  ///< in the offline buffer now
  /// Measurements dropped per reason: not_connected (offline buffer full or off),
  /// backpressure, error (the transport refused the publish).
  std::map<std::string, std::uint64_t> dropped;
  struct Commands {
    std::uint64_t received = 0, decoded = 0, rejected_total = 0;
    std::map<std::string, std::uint64_t> rejected;  ///< per reason, every reason present
  } commands;
  plant::CommandBufferCounters buffer;
  std::uint64_t actuator_writes = 0;  ///< calls of write_actuators
  std::uint64_t connects = 0, connection_losses = 0;
  std::uint64_t inbox_overflow = 0;  ///< inbound messages dropped: the user's thread fell behind
  std::uint64_t periods = 0, overruns = 0, skipped = 0;  ///< Run()'s pacing
  nlohmann::json ToJson() const;
};

/// One plant on one broker connection. Start(), Poll(), Publish(), Run(), Stop() and
/// counters() are called from one thread (the user's); RequestStop() from any.
///
/// Callback style: Run(read_sensors) samples every period_us, and write_actuators(u) is
/// called with the value in force whenever it changes (a command's apply time, a horizon
/// step, an expiry: the SDK wakes for each), and once with the safe command at Start().
/// Polling style: call Poll() often (it handles the commands received and calls
/// write_actuators when the value changed) and Publish(reading) at each sample; NextChangeUs()
/// says when the value in force changes next without a new command, WaitForInput() sleeps until
/// then or a message.
class PlantClient {
 public:
  using ReadSensors = std::function<Reading()>;
  using WriteActuators = std::function<void(const std::vector<double>& u)>;
  /// Called after each sample is stamped, with its measurement (logging, traces).
  using SampleHook = std::function<void(const loop::Measurement& m)>;

  /// `transport`: null = a Paho transport made from config.broker (owned); else the caller's,
  /// which must outlive the client (a test fake, a decorator that impairs the link).
  /// @throws std::invalid_argument from config.Validate() or the client options.
  PlantClient(const PlantClientConfig& config, WriteActuators write_actuators,
              mqtt::Transport* transport = nullptr);
  /// Stop()s.
  ~PlantClient();
  PlantClient(const PlantClientConfig&) = delete;
  PlantClient& operator=(const PlantClient&) = delete;

  /// Subscribes to the command topic, sets the retained online status (the offline one is the
  /// last will), starts connecting and writes the safe command. Call once.
  void Start();
  /// Waits up to `timeout` for the broker connection.
  bool WaitConnected(std::chrono::milliseconds timeout);

  /// Plant clock now [us] (monotonic: the steady clock).
  std::int64_t NowUs() const;
  /// Handles what arrived (commands at their receive times, connects, losses), advances the
  /// command buffer to now and calls write_actuators if the value in force changed.
  void Poll();
  /// A sample taken now: Poll()s, stamps it (or uses reading.ticks), and publishes it with the
  /// next seq and the echo of the command in force (kept while disconnected). Returns the
  /// measurement; nullopt for a reading with a non-finite value (counted as dropped
  /// non_finite_reading; no seq used). @throws std::invalid_argument if reading.y is not of
  /// size ny (a programming error, not a sensor fault).
  std::optional<loop::Measurement> Publish(const Reading& reading);
  /// Plant clock of the next change of the value in force without a new command, INT64_MAX if
  /// none.
  std::int64_t NextChangeUs() const;
  /// Sleeps until `deadline`, a message arrives or RequestStop(); true if woken by one of them.
  bool WaitForInput(std::chrono::steady_clock::time_point deadline);

  /// The callback loop: samples every period_us on a Pacer until RequestStop() or duration_s
  /// (0 = until RequestStop()), then returns (the client stays connected until Stop()).
  void Run(const ReadSensors& read_sensors, double duration_s = 0.0);
  /// Ends Run() and WaitForInput() soon. Thread-safe.
  void RequestStop();
  /// Publishes the retained offline status and disconnects. Idempotent.
  void Stop();

  void SetSampleHook(SampleHook hook) { sample_hook_ = std::move(hook); }
  ClientCounters counters() const;
  /// The value in force (size nu), what write_actuators was last given.
  const std::vector<double>& input() const { return core_->station().input(); }
  const loop::PlantStation& station() const { return core_->station(); }
  /// The time-driven core under this client (host time = HostUs of the steady clock).
  const PlantCore& core() const { return *core_; }
  const PlantClientConfig& config() const { return config_; }

 private:
  using Clock = std::chrono::steady_clock;
  // The station calls SetInput() exactly when the value in force changes: the actuators.
  class Actuators final : public loop::PlantModel {
   public:
    explicit Actuators(PlantClient* c) : c_(c) {}
    void AdvanceTo(std::int64_t) override {}
    void SetInput(const std::vector<double>& u) override;

   private:
    PlantClient* c_;
  };
  std::int64_t HostUs(Clock::time_point t) const;

  PlantClientConfig config_;
  WriteActuators write_;
  std::unique_ptr<mqtt::Transport> owned_;
  mqtt::Transport* transport_;
  mqtt::Message offline_status_;
  Actuators actuators_{this};
  std::optional<PlantCore> core_;
  SampleHook sample_hook_;
  Clock::time_point epoch_;
  Inbox inbox_;  // shared with the transport's thread
  std::deque<Inbound> arrived_;

  // The user's thread.
  bool started_ = false, stopped_ = false;
  ClientCounters counters_;
};

}  // namespace aemc::plant_sdk
