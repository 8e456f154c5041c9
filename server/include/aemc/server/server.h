// The daemon at run time: workers that each own a share of the plant sessions and their own
// broker connection, the server status and the shutdown sequence.
//
// Threads. A worker's engine runs on its connection's delivery thread: a measurement is
// decoded, controlled and its command published in the transport's callback, with no queue and
// no hand-over in between. Timed work (periodic commands, states, the counters log) runs on one
// timer thread per worker. The two are serialised by the worker's mutex, uncontended except
// when a tick and a message coincide; a tick is short (one session's command or state), so a
// message waits microseconds at worst. The timer sleeps until the engine's next deadline, and
// is woken when a message brings that deadline forward. A plant always belongs to the same
// worker and so to one connection: its messages arrive, and are handled, in the order the
// broker forwards them.
//
// Connections. Worker k's transport has the client id <client_id>-w<k> (the factory's job) and
// subscribes to the meas and target topics of its plants. Worker 0's is the control
// connection: it carries the retained online status, the last will and the counters topic, and
// only with ServerConfig::watch_undeclared_plants subscribes to every plant's topics to count
// messages for undeclared plants, dropping those another worker receives. By default the
// broker never delivers a message for an undeclared plant: a flood of them costs the daemon
// nothing.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "aemc/mqtt/transport.h"
#include "aemc/server/config.h"

namespace aemc::server {

struct ServerOptions {
  /// Start() fails unless connected within broker_wait (the CLI's --require-broker).
  bool require_broker = false;
  std::chrono::milliseconds broker_wait{5000};
  /// Budget of Stop() for the offline status, in-flight publishes and the disconnect.
  std::chrono::milliseconds stop_timeout{3000};
  /// Live() fails when a worker's timer or the Run() loop has not turned for this long (they
  /// turn at least once a second).
  std::chrono::milliseconds live_bound{5000};
  /// systemd's notification (sd_notify: READY=1 once ready, WATCHDOG=1 from Run() while
  /// Live(), STOPPING=1); it does nothing without NOTIFY_SOCKET. Tests replace it.
  std::function<void(const std::string& state)> notify;
};

/// A cluster instance's ownership (ServerConfig::cluster; all zero without).
struct ClusterCounters {
  bool enabled = false;
  bool may_publish = false;        ///< the lease cannot have expired (publish deadline ahead)
  std::uint64_t owned_shards = 0;  ///< held now
  std::uint64_t owned_plants = 0;  ///< declared plants of the held shards
  std::int64_t lease_id = 0;       ///< the lease granted last (0: none yet)
  std::uint64_t members = 0;       ///< live instances at the last poll
  std::uint64_t acquired = 0;      ///< shard acquisitions (claimed or adopted)
  std::uint64_t released = 0;      ///< shard releases, whatever the reason
  /// Commands not published because the plant's shard was not owned at that moment (not
  /// held, past the publish deadline, or of an older claim's session).
  std::uint64_t commands_withheld = 0;
  /// Messages for a declared plant whose shard is not held (in flight when it was released).
  std::uint64_t messages_not_owned = 0;
  /// Acquisitions whose epoch no command seq can carry (beyond cluster::kMaxSeqEpoch): the
  /// shard is held but its plants get no command.
  std::uint64_t epoch_overflow = 0;
  std::uint64_t lease_grants = 0;
  std::uint64_t lease_grant_failures = 0;
  std::uint64_t leases_lost = 0;
  std::uint64_t keepalive_failures = 0;
  std::uint64_t poll_failures = 0;
  std::uint64_t claim_conflicts = 0;
  std::uint64_t duplicate_id = 0;
};

/// Server-wide counters (plant counters are in each plant's state topic).
struct ServerCounters {
  std::uint64_t unknown_plant = 0;     ///< messages for a plant id not declared
  std::uint64_t unknown_topic = 0;     ///< messages on a topic that is not meas/target
  std::uint64_t queue_dropped = 0;     ///< always 0: no queues (kept for the counters topic)
  std::uint64_t dropped_stopping = 0;  ///< arrived while shutting down
  std::uint64_t config_reloads = 0;    ///< reloads applied (Server::Reload)
  std::uint64_t config_reloads_failed = 0;  ///< reloads refused: nothing changed
  mqtt::TransportCounters transport;   ///< sums over the workers' connections
  ClusterCounters cluster;
};

/// Makes the connection of worker `worker` (0 is the control connection). Called once per
/// worker by the Server's constructor; may throw std::invalid_argument.
using TransportFactory = std::function<std::unique_ptr<mqtt::Transport>(std::size_t worker)>;

/// The daemon's factory: Paho transports with `base`'s options, the client id
/// base.client_id + "-w" + worker, and the last will on worker 0 only.
TransportFactory PahoTransportFactory(mqtt::ClientOptions base);

class PlantSession;
struct PlantGauges;

}  // namespace aemc::server

namespace aemc::cluster {
class Ownership;
class OwnershipView;
struct ShardEvent;
}  // namespace aemc::cluster

namespace aemc::server {

class Server {
 public:
  /// A health check's answer: ok, or why not (for /livez and /readyz).
  struct Health {
    bool ok = false;
    std::string reason;
  };

  /// One worker per config.workers, fewer if there are fewer plants (at least one), each with
  /// a connection from `make_transport`.
  /// @throws std::invalid_argument from a plant's controller or the factory.
  Server(ServerConfig config, const TransportFactory& make_transport, ServerOptions options = {});
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// Subscribes, starts the timers and the transports. Returns false (and stops everything
  /// again) when options.require_broker and not every connection came up within broker_wait.
  bool Start();
  /// Blocks until RequestStop(): logs connection events and server counters, publishes the
  /// server counters topic every counters_log_period_s.
  void Run();
  /// Makes Run() return. Thread-safe (not async-signal-safe: use a signal-waiting thread).
  void RequestStop();
  /// Drops new input (a message being handled finishes and its command goes out), publishes
  /// the retained "offline" status last and disconnects. Idempotent; called by the destructor.
  void Stop();

  /// What a reload did (ok) or why it was refused (nothing changed).
  struct ReloadResult {
    bool ok = false;
    std::string message;
    std::vector<std::string> added, removed, changed;  ///< plant ids
    std::size_t unchanged = 0;
  };
  /// A new configuration (the SIGHUP reload, docs/config-server.md "Reload"): only the plants
  /// may differ. Refused, changing nothing and counted in config_reloads_failed, if any other
  /// top-level field differs (named: it needs a restart), a new or changed plant's controller
  /// is refused, or the server is not running. Otherwise: removed plants are unsubscribed and
  /// dropped (their last checkpoint published first, checkpoints on), changed ones restart
  /// their session with the new config (warm from the old one's checkpoint if compatible), new
  /// ones get a session on the worker with the fewest plants (cluster mode: served once their
  /// shard is held), unchanged ones are not touched; config_reloads counts it and the retained
  /// online status is published again with the new plant list. Thread-safe.
  ReloadResult Reload(ServerConfig next);
  /// A reload that failed before a configuration existed (unreadable file, parse error):
  /// logged and counted like a refused Reload().
  ReloadResult RefuseReload(const std::string& why);

  /// Connected() and, in cluster mode, the lease valid (commands may go out): /readyz. Its
  /// reason tells the cluster state (lease, shards held, members, etcd reachable or why not).
  Health Ready() const;
  /// Connected to the broker on every worker's connection, each with all its subscriptions
  /// granted (so every configured plant's meas and target topics reach the daemon), and not
  /// stopping. The retained online status and systemd's READY=1 go out when this turns true.
  Health Connected() const;
  /// Every worker's timer and the Run() loop turned within options.live_bound of now_us
  /// (steady clock), and the server is started and not stopped.
  Health Live(std::int64_t now_us) const;
  /// Calls f for every plant's session with its gauges at now_us; a worker's lock is held
  /// only while its sessions' gauges are copied, not while f runs.
  void ForEachPlant(std::int64_t now_us,
                    const std::function<void(const PlantSession&, const PlantGauges&)>& f) const;

  ServerCounters counters() const;
  /// The counters topic payload: {"v":1,"t_us":...,"server":{...},"plants":{id:{...}}}.
  std::string CountersJson(std::int64_t now_us) const;
  /// The configuration; its plants change with Reload() (not to be read while one runs).
  const ServerConfig& config() const { return config_; }
  /// {prefix}/server/{sid}/status and {prefix}/server/{sid}/counters.
  const std::string& status_topic() const { return status_topic_; }
  const std::string& counters_topic() const { return counters_topic_; }
  /// Index of the worker that handles `plant_id` (declared plants round-robin in config
  /// order; undeclared ones go to worker 0, which counts them).
  std::size_t WorkerOf(std::string_view plant_id) const;
  std::size_t workers() const { return workers_.size(); }
  /// Worker k's connection (0: the control connection).
  mqtt::Transport& transport(std::size_t k);
  const mqtt::Transport& transport(std::size_t k) const;

 private:
  class Worker;
  struct ConnectionEvent {
    std::size_t worker;
    bool connected;
    std::string cause;
  };
  void OnConnection(std::size_t worker, bool connected, const std::string& cause);
  // A worker's connection has its SUBACKs: the online status when all have theirs.
  void OnSubscribed(std::size_t worker);
  void Notify(const std::string& state) const;
  // The worker owning a declared plant id, or npos.
  std::size_t DeclaredOwner(std::string_view plant_id) const;
  // Cluster mode: the thread stepping the ownership, and its events (on that thread).
  void ClusterLoop();
  void OnShardEvent(const cluster::ShardEvent& e);

  // The ids of the plants configured now (after the last reload), in config order.
  std::vector<std::string> PlantIds() const;

  // config_.plants changes on reload only (under reload_mu_ and table_mu_); its other fields
  // never change.
  ServerConfig config_;
  ServerOptions options_;
  // Serialises Reload() and the shard events (held across their work).
  std::mutex reload_mu_;
  // Guards config_.plants, worker_of_ and plant_shard_ (held briefly; nothing is called with it).
  mutable std::mutex table_mu_;
  std::atomic<std::size_t> plant_count_{0};
  std::atomic<std::uint64_t> reloads_{0}, reloads_failed_{0};
  // Next seq of plants removed by a reload, for a re-add (under reload_mu_).
  std::map<std::string, std::uint64_t> retired_seq_;
  std::string status_topic_, counters_topic_;
  std::vector<std::pair<std::string, std::size_t>> worker_of_;  // sorted by id
  std::vector<std::unique_ptr<Worker>> workers_;

  std::atomic<bool> started_{false};
  std::atomic<bool> stopping_{false};
  std::atomic<bool> stopped_{false};
  std::atomic<std::uint64_t> dropped_stopping_{0};
  std::atomic<std::int64_t> run_heartbeat_us_{0};  // Run()'s last turn, 0: not running

  std::mutex run_mu_;  // guards the fields below
  std::condition_variable run_cv_;
  bool stop_requested_ = false;
  std::vector<ConnectionEvent> connection_events_;
  bool online_published_ = false;  // since the last connection loss of any worker
  bool ready_event_ = false;       // Run() has a READY=1 to send

  // Cluster mode (config_.cluster): the view the workers read, the ownership its thread steps.
  std::unique_ptr<cluster::OwnershipView> view_;
  std::unique_ptr<cluster::Ownership> ownership_;
  std::vector<int> plant_shard_;  // by config plant index
  std::thread cluster_thread_;
  mutable std::mutex cluster_mu_;  // guards the fields below
  std::condition_variable cluster_cv_;
  bool cluster_stop_ = false;
  ClusterCounters cluster_snapshot_;  // the ownership's counters after its last step
  std::string cluster_error_;         // the ownership's last etcd error (empty: none)
  std::atomic<std::uint64_t> acquired_{0}, released_{0}, withheld_{0}, not_owned_{0},
      epoch_overflow_{0};
};

/// Steady clock [us], the server's clock for recv, send and command times.
std::int64_t SteadyNowUs();
/// First command seq of sessions created now: the wall clock (system_clock) in microseconds
/// since the epoch, at least 1. A restarted daemon numbers above its predecessor as long as the
/// predecessor sent fewer commands per plant than microseconds passed since it started, and
/// the wall clock was not set back by more than the restart took.
std::uint64_t CommandSeqBaseNow();

}  // namespace aemc::server
