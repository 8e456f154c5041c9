// The daemon at run time: a transport, a fixed pool of worker threads that own the plant
// sessions (a plant always on the same worker, so its messages stay in order), timers, the
// server status and the shutdown sequence.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "aemc/mqtt/transport.h"
#include "aemc/server/config.h"

namespace aemc::server {

struct ServerOptions {
  /// Start() fails unless connected within broker_wait (the CLI's --require-broker).
  bool require_broker = false;
  std::chrono::milliseconds broker_wait{5000};
  /// Inbound messages waiting per worker; beyond it new ones are dropped (queue_dropped).
  std::size_t queue_capacity = 65536;
  /// Budget of Stop() for the offline status, in-flight publishes and the disconnect.
  std::chrono::milliseconds stop_timeout{3000};
};

/// Server-wide counters (plant counters are in each plant's state topic).
struct ServerCounters {
  std::uint64_t unknown_plant = 0;     ///< messages for a plant id not declared
  std::uint64_t unknown_topic = 0;     ///< messages on a topic that is not meas/target
  std::uint64_t queue_dropped = 0;     ///< a worker queue was full
  std::uint64_t dropped_stopping = 0;  ///< arrived while shutting down
  mqtt::TransportCounters transport;
};

class Server {
 public:
  /// The transport is not owned and must outlive the server.
  /// @throws std::invalid_argument from a plant's controller.
  Server(ServerConfig config, mqtt::Transport& transport, ServerOptions options = {});
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// Subscribes, starts the workers and the transport. Returns false (and stops everything
  /// again) when options.require_broker and no connection came within broker_wait.
  bool Start();
  /// Blocks until RequestStop(): logs connection events and server counters, publishes the
  /// server counters topic every counters_log_period_s.
  void Run();
  /// Makes Run() return. Thread-safe (not async-signal-safe: use a signal-waiting thread).
  void RequestStop();
  /// Drops new input, drains the worker queues (their commands still go out), publishes the
  /// retained "offline" status and disconnects. Idempotent; called by the destructor.
  void Stop();

  ServerCounters counters() const;
  /// The counters topic payload: {"v":1,"t_us":...,"server":{...},"plants":{id:{...}}}.
  std::string CountersJson(std::int64_t now_us) const;
  const ServerConfig& config() const { return config_; }
  /// {prefix}/server/{sid}/status and {prefix}/server/{sid}/counters.
  const std::string& status_topic() const { return status_topic_; }
  const std::string& counters_topic() const { return counters_topic_; }
  /// Index of the worker that handles `plant_id` (declared plants round-robin in config
  /// order, others by hash).
  std::size_t WorkerOf(std::string_view plant_id) const;

 private:
  class Worker;
  void OnMessage(mqtt::Message&& m);
  void OnConnection(bool connected, const std::string& cause);

  ServerConfig config_;
  mqtt::Transport& transport_;
  ServerOptions options_;
  std::string status_topic_, counters_topic_;
  std::vector<std::pair<std::string, std::size_t>> worker_of_;  // sorted by id
  std::vector<std::unique_ptr<Worker>> workers_;

  std::atomic<bool> started_{false};
  std::atomic<bool> stopping_{false};
  std::atomic<bool> stopped_{false};
  std::atomic<std::uint64_t> queue_dropped_{0}, dropped_stopping_{0};

  std::mutex run_mu_;  // guards the fields below
  std::condition_variable run_cv_;
  bool stop_requested_ = false;
  std::vector<std::pair<bool, std::string>> connection_events_;
};

/// Steady clock [us], the server's clock for recv, send and command times.
std::int64_t SteadyNowUs();
/// First command seq of sessions created now: the wall clock (system_clock) in microseconds
/// since the epoch, at least 1. A restarted daemon numbers above its predecessor as long as the
/// predecessor sent fewer commands per plant than microseconds passed since it started, and
/// the wall clock was not set back by more than the restart took.
std::uint64_t CommandSeqBaseNow();

}  // namespace aemc::server
