// The daemon's single-threaded core: routes inbound messages to plant sessions by topic and
// collects what they publish. The session entry point for tests and the fuzzer.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "aemc/proto/topics.h"
#include "aemc/server/config.h"
#include "aemc/server/session.h"

namespace aemc::server {

/// A set of plant sessions (all of a config's plants, or one worker's share). Not
/// thread-safe, except Serves(), CountUnserved(), unknown_plant() and unknown_topic(), and the
/// sessions' counters.
class Engine {
 public:
  /// Sessions for every plant of `config`; `start_us` on the steady clock. Each session's first
  /// command has seq `first_command_seq` (the daemon: CommandSeqBaseNow(); tests and the fuzzer
  /// keep the default, so the engine stays deterministic).
  /// @throws std::invalid_argument from a controller.
  explicit Engine(const ServerConfig& config, std::int64_t start_us = 0,
                  std::uint64_t first_command_seq = 1);
  /// Sessions for config.plants[i], i in `plants`.
  Engine(const ServerConfig& config, const std::vector<std::size_t>& plants, std::int64_t start_us,
         std::uint64_t first_command_seq = 1);

  /// One inbound message: its topic, payload bytes, and when it reached the server (steady
  /// clock, us); `now_us` is when it is processed. Adds what it publishes to *out (the caller
  /// clears it). Never throws, whatever the bytes. Topics: {prefix}/plant/{id}/meas and
  /// .../target of a declared plant; anything else is counted (unknown_plant, unknown_topic)
  /// and dropped. A measurement, from topic to command payload, allocates nothing on the heap
  /// once the session and *out are warmed up (tests/server/no_alloc_path_test.cpp).
  void Handle(std::string_view topic, std::string_view payload, std::int64_t recv_us,
              std::int64_t now_us, bool retained, Outbox* out);
  /// The fuzzer's form: processed at its receive time, not retained; returns the publications
  /// (copies, so this form allocates).
  std::vector<Publication> Handle(std::string_view topic, std::string_view payload,
                                  std::int64_t recv_us) {
    Outbox out;
    Handle(topic, payload, recv_us, recv_us, false, &out);
    return std::vector<Publication>(out.begin(), out.end());
  }

  /// True for the meas, target or (checkpoints on) checkpoint topic of one of this engine's
  /// plants. Thread-safe (the routes are an immutable table that Add() and Remove() replace
  /// atomically), no allocation.
  bool Serves(std::string_view topic) const;
  /// The index of the session whose meas or target topic `topic` is, or npos. Thread-safe
  /// like Serves().
  std::size_t SessionOf(std::string_view topic) const;
  /// Counts a message on a topic this engine does not serve (unknown_plant, or unknown_topic
  /// when it is not a plant's meas or target topic at all) and logs one line per 10 s with the
  /// number not logged. Thread-safe without a lock, and allocates nothing unless it logs: the
  /// cost of a flood for undeclared plants (Handle() comes here too).
  void CountUnserved(std::string_view topic, std::int64_t now_us);

  /// Timed work due at now_us (periodic commands, states, the counters log).
  void Tick(std::int64_t now_us, Outbox* out);
  /// When Tick() has work next (INT64_MAX: never).
  std::int64_t next_deadline_us() const;
  /// Tells the session of `p` what the transport did with it.
  void OnPublished(const Publication& p, bool ok);

  /// A session for `plant` (a reload's new or changed plant), its commands numbered from
  /// `first_seq`, with the engine's state rate and checkpoints; it is the last index. Returns it.
  /// @throws std::invalid_argument from the controller (the engine is then unchanged).
  PlantSession& Add(const PlantConfig& plant, std::int64_t now_us, std::uint64_t first_seq);
  /// Drops the session of `id` (the first one, if its replacement was added before it goes);
  /// the ones after it move down one index; nullptr if none. The session lives on as long as
  /// the caller (or a scrape) holds it.
  std::shared_ptr<PlantSession> Remove(std::string_view id);

  std::size_t size() const { return sessions_.size(); }
  PlantSession& session(std::size_t i) { return *sessions_[i]; }
  const PlantSession& session(std::size_t i) const { return *sessions_[i]; }
  /// Shared ownership of session i, for a reader that outlives the caller's lock.
  std::shared_ptr<const PlantSession> shared_session(std::size_t i) const { return sessions_[i]; }
  /// nullptr if `id` is not one of this engine's plants.
  PlantSession* Find(std::string_view id);
  const proto::Topics& topics() const { return topics_; }

  std::uint64_t unknown_plant() const { return unknown_plant_.load(std::memory_order_relaxed); }
  std::uint64_t unknown_topic() const { return unknown_topic_.load(std::memory_order_relaxed); }

  /// Logs every plant's non-zero counters (spdlog info).
  void LogCounters() const;

 private:
  proto::Topics topics_;
  double state_rate_hz_ = 0.0;
  CheckpointConfig checkpoint_;
  std::vector<std::shared_ptr<PlantSession>> sessions_;
  std::vector<std::pair<std::string, std::size_t>> by_id_;  // sorted
  // The meas and target topics of every session, sorted by topic: a declared plant's message
  // is routed by one look-up of its whole topic, with no parsing (and no copy of the id).
  struct Route {
    enum class Kind : std::uint8_t { kMeas, kTarget, kCheckpoint };
    std::string topic;
    std::size_t session = 0;
    Kind kind = Kind::kMeas;
  };
  // Replaced whole (std::atomic_store) by Add() and Remove(), read with std::atomic_load.
  std::shared_ptr<const std::vector<Route>> routes_;
  void Rebuild();  // by_id_ and routes_ from sessions_, whose indices it sets
  // The route of `topic` in `routes`, or nullptr.
  static const Route* FindRoute(const std::vector<Route>& routes, std::string_view topic);
  std::int64_t log_period_us_ = 0;
  std::int64_t next_log_us_ = 0;
  std::atomic<std::uint64_t> unknown_plant_{0};
  std::atomic<std::uint64_t> unknown_topic_{0};
  std::atomic<std::int64_t> unknown_log_allowed_us_{0};
  std::atomic<std::uint64_t> unknown_log_suppressed_{0};
};

}  // namespace aemc::server
