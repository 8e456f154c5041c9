// Server: each worker's engine on its connection's delivery thread, a timer per worker, the
// main thread reports.
#include "aemc/server/server.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <functional>
#include <limits>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <thread>

#include "aemc/cluster/fencing.h"
#include "aemc/cluster/ownership.h"
#include "aemc/cluster/shards.h"
#include "aemc/mqtt/paho_transport.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/topics.h"
#include "aemc/server/engine.h"
#include "aemc/server/systemd.h"
#include "aemc/server/version.h"

namespace aemc::server {

std::int64_t SteadyNowUs() {
  return std::chrono::duration_cast<std::chrono::microseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

std::uint64_t CommandSeqBaseNow() {
  const std::int64_t us = std::chrono::duration_cast<std::chrono::microseconds>(
                              std::chrono::system_clock::now().time_since_epoch())
                              .count();
  return us > 0 ? static_cast<std::uint64_t>(us) : 1;
}

namespace {

// The timer and Run() turn at least this often, so Live() sees them turning.
constexpr std::int64_t kHeartbeatUs = 1000000;

// Waits are capped at a minute, so a deadline of "never" does not overflow the clock.
std::chrono::steady_clock::time_point ToTimePoint(std::int64_t us) {
  const std::int64_t cap = SteadyNowUs() + 60 * 1000000LL;
  return std::chrono::steady_clock::time_point(std::chrono::microseconds(std::min(us, cap)));
}

std::string StatusPayload(std::vector<std::string> ids, proto::Status::State state,
                          std::int64_t t_us) {
  proto::Status s;
  s.state = state;
  s.version = Version();
  s.plants = std::move(ids);
  s.t_us = t_us;
  return proto::encode(s);
}

}  // namespace

// One worker: the Engine of its plants, run on its connection's delivery thread, and a timer
// thread for the engine's timed work; mu_ serialises the two.
class Server::Worker {
 public:
  Worker(Server& server, std::size_t index, const std::vector<std::size_t>& plants,
         std::unique_ptr<mqtt::Transport> transport, std::int64_t start_us, std::uint64_t first_seq)
      : server_(server),
        index_(index),
        engine_(server.config_, plants, start_us, first_seq),
        transport_(std::move(transport)) {
    if (!transport_)
      throw std::invalid_argument("worker " + std::to_string(index) + ": no transport");
    if (server.view_) {
      for (std::size_t i : plants) shard_.push_back(server.plant_shard_[i]);
      // Nothing is held yet: the sessions keep the owners' checkpoints until acquired.
      for (std::size_t i = 0; i < engine_.size(); ++i) engine_.session(i).Park(start_us);
    }
    plants_.store(engine_.size(), std::memory_order_relaxed);
  }

  ~Worker() { StopTimer(); }

  /// Subscriptions and handlers; `watch_all`: every plant's topics instead of its own.
  void SetUp(bool watch_all) {
    transport_->SetMessageHandler([this](mqtt::Message&& m) { OnMessage(m); });
    transport_->SetConnectionHandler([this](bool connected, const std::string& cause) {
      server_.OnConnection(index_, connected, cause);
    });
    transport_->SetSubscribedHandler([this] { server_.OnSubscribed(index_); });
    const proto::Topics& topics = engine_.topics();
    // Checkpoints first: a retained one then arrives before the plant's first measurement.
    if (server_.config_.checkpoint.rate_hz > 0.0) {
      for (std::size_t i = 0; i < engine_.size(); ++i) {
        transport_->Subscribe(engine_.session(i).checkpoint_topic(), 0);
      }
    }
    if (watch_all) {
      transport_->Subscribe(topics.plant_filter(proto::TopicKind::kMeas), 0);
      transport_->Subscribe(topics.plant_filter(proto::TopicKind::kTarget), 1);
      filter_others_ = server_.workers_.size() > 1;
      return;
    }
    if (server_.view_) return;  // cluster mode: on acquisition (SubscribeShard)
    for (std::size_t i = 0; i < engine_.size(); ++i) {
      transport_->Subscribe(topics.meas(engine_.session(i).id()), 0);
      transport_->Subscribe(topics.target(engine_.session(i).id()), 1);
    }
  }

  /// Cluster mode: the one place where the sessions of a newly owned shard's plants start,
  /// fresh, their commands numbered from the claim's epoch (cluster::FirstSeqOfEpoch). A warm
  /// start from a checkpoint belongs here. The view is set by the caller once every worker's
  /// sessions are restarted, and the topics subscribed after that (SubscribeShard).
  void StartOwnedSessions(int shard, std::uint64_t first_seq) {
    std::lock_guard<std::mutex> lock(mu_);
    const std::int64_t now = SteadyNowUs();
    for (std::size_t i = 0; i < shard_.size(); ++i) {
      if (shard_[i] == shard) engine_.session(i).Acquire(now, first_seq);
    }
    cv_.notify_one();  // the timer's next deadline may have moved
  }

  /// Cluster mode, a shard released: its plants' sessions are parked (a fresh loop that
  /// commands nothing before a measurement, and none comes: they are unsubscribed next). Taking
  /// the lock also fences: a message being handled finishes first, and no command of the shard
  /// is published after this returns (the view no longer holds it).
  void ParkSessions(int shard) {
    std::lock_guard<std::mutex> lock(mu_);
    const std::int64_t now = SteadyNowUs();
    for (std::size_t i = 0; i < shard_.size(); ++i) {
      if (shard_[i] == shard) engine_.session(i).Park(now);
    }
  }

  /// A graceful stop, after the timer stopped and before the shards are released: the newest
  /// checkpoint of every plant served (held, in cluster mode), so that a successor starts from
  /// the state of the last command sent rather than one up to 1 / rate_hz older.
  std::size_t PublishLastCheckpoints() {
    std::lock_guard<std::mutex> lock(mu_);
    const std::int64_t now = SteadyNowUs();
    std::size_t n = 0;
    for (std::size_t i = 0; i < engine_.size(); ++i) n += PublishLastCheckpoint(i, now) ? 1 : 0;
    return n;
  }

  /// A reload's new plant: a session numbered from `retired_seq` if the plant was served here
  /// before (so its buffer takes the new commands), subscribed to its topics, or in cluster
  /// mode parked and subscribed on acquisition when its shard is not held. Called with the
  /// server's reload_mu_ held, so no shard event runs at the same time.
  void AddPlant(const PlantConfig& p, std::uint64_t retired_seq) {
    bool serve = true;
    {
      std::lock_guard<std::mutex> lock(mu_);
      const std::int64_t now = SteadyNowUs();
      std::uint64_t first = std::max(CommandSeqBaseNow(), retired_seq);
      int shard = -1;
      if (server_.view_) {
        shard = cluster::ShardOf(p.id, server_.view_->shards());
        const std::int64_t epoch = server_.view_->Epoch(shard);
        // Epoch 0: not held (an epoch beyond the seqs is never set in the view).
        const std::optional<std::uint64_t> f =
            epoch != 0 ? cluster::FirstSeqOfEpoch(epoch) : std::nullopt;
        serve = f.has_value();
        first = serve ? *f : 1;
        if (serve && cluster::EpochOfSeq(retired_seq) == epoch)
          first = std::max(first, retired_seq);
      }
      PlantSession& s = engine_.Add(p, now, first);
      if (server_.view_) {
        shard_.push_back(shard);
        if (!serve) s.Park(now);
      }
      plants_.store(engine_.size(), std::memory_order_relaxed);
      cv_.notify_one();
    }
    const proto::Topics& topics = engine_.topics();
    if (server_.config_.checkpoint.rate_hz > 0.0) transport_->Subscribe(topics.checkpoint(p.id), 0);
    if (serve) {
      transport_->Subscribe(topics.meas(p.id), 0);
      transport_->Subscribe(topics.target(p.id), 1);
    }
  }

  /// A reload's removed plant: its last checkpoint (if served and checkpoints are on, so a
  /// later re-add warms), the session dropped, its topics unsubscribed. Returns the seq its
  /// next command would have had (0: not here).
  std::uint64_t RemovePlant(const std::string& id) {
    std::uint64_t next = 0;
    {
      std::lock_guard<std::mutex> lock(mu_);
      const std::size_t i = IndexOf(id);
      if (i == kNone) return 0;
      PublishLastCheckpoint(i, SteadyNowUs());
      next = engine_.session(i).next_command_seq();
      if (server_.view_) shard_.erase(shard_.begin() + static_cast<std::ptrdiff_t>(i));
      engine_.Remove(id);
      plants_.store(engine_.size(), std::memory_order_relaxed);
    }
    const proto::Topics& topics = engine_.topics();
    transport_->Unsubscribe(topics.meas(id));
    transport_->Unsubscribe(topics.target(id));
    if (server_.config_.checkpoint.rate_hz > 0.0) transport_->Unsubscribe(topics.checkpoint(id));
    return next;
  }

  /// A reload's changed plant: a new session with the new config replaces the old one on the
  /// same topics (subscriptions kept), numbered on from the old one's next seq. With
  /// checkpoints on, the old session's last checkpoint is published and handed to the new
  /// one, which restores it at its first measurement if compatible (the restore refuses by
  /// field: a cold start, counted). Cluster mode, shard not held: the new session is parked.
  void ReplacePlant(const PlantConfig& p) {
    std::lock_guard<std::mutex> lock(mu_);
    const std::size_t i = IndexOf(p.id);
    if (i == kNone) return;
    const std::int64_t now = SteadyNowUs();
    const std::optional<mqtt::Message> last = PublishLastCheckpoint(i, now);
    const std::uint64_t first = engine_.session(i).next_command_seq();
    const int shard = server_.view_ ? shard_[i] : -1;
    const bool held = !server_.view_ || server_.view_->Epoch(shard) != 0;
    // The new session first (should its controller throw, nothing changed), then the old one
    // goes: it is the first of the two with this id (index i, the new one is last).
    PlantSession& s = engine_.Add(p, now, first);
    if (server_.view_) shard_.push_back(shard);
    engine_.Remove(p.id);
    if (server_.view_) shard_.erase(shard_.begin() + static_cast<std::ptrdiff_t>(i));
    if (!held) {
      s.Park(now);
    } else if (last) {
      s.OnCheckpoint(last->payload, now);
    }
    cv_.notify_one();
  }

  /// Number of sessions (updated under the lock; read without).
  std::size_t plants() const { return plants_.load(std::memory_order_relaxed); }
  /// The ids of this worker's sessions.
  std::vector<std::string> Ids() {
    std::lock_guard<std::mutex> lock(mu_);
    std::vector<std::string> ids;
    for (std::size_t i = 0; i < engine_.size(); ++i) ids.push_back(engine_.session(i).id());
    return ids;
  }

  /// Subscribes to (true) or unsubscribes from (false) the topics of the shard's plants.
  /// Returns the number of this worker's plants in the shard.
  std::size_t SubscribeShard(int shard, bool subscribe) {
    const proto::Topics& topics = engine_.topics();
    std::vector<std::string> ids;
    {
      std::lock_guard<std::mutex> lock(mu_);
      for (std::size_t i = 0; i < shard_.size(); ++i) {
        if (shard_[i] == shard) ids.push_back(engine_.session(i).id());
      }
    }
    for (const std::string& id : ids) {
      if (subscribe) {
        transport_->Subscribe(topics.meas(id), 0);
        transport_->Subscribe(topics.target(id), 1);
      } else {
        transport_->Unsubscribe(topics.meas(id));
        transport_->Unsubscribe(topics.target(id));
      }
    }
    return ids.size();
  }

  void StartTimer() {
    // Turned at the start: liveness asks whether the timer stalled for longer than the bound,
    // and a thread the scheduler has not run yet has not (left at 0, /livez raced the thread's
    // first turn and said "not turned for ever" right after Start()).
    heartbeat_us_.store(SteadyNowUs(), std::memory_order_relaxed);
    timer_ = std::thread([this] { TimerLoop(); });
  }

  /// Ends the timer thread; afterwards no message is handled (stopping_ is set first).
  void StopTimer() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
    }
    cv_.notify_one();
    if (timer_.joinable()) timer_.join();
  }

  /// Waits for a message being handled to finish (the caller has set stopping_).
  void Fence() { std::lock_guard<std::mutex> lock(mu_); }

  const Engine& engine() const { return engine_; }
  mqtt::Transport& transport() { return *transport_; }
  const mqtt::Transport& transport() const { return *transport_; }
  /// The timer's last turn (steady us; 0: not started).
  std::int64_t heartbeat_us() const { return heartbeat_us_.load(std::memory_order_relaxed); }

  /// Every session, and its gauges at now_us, under the lock; the sessions stay valid after
  /// it (a reload may drop them from the engine meanwhile).
  std::vector<std::pair<std::shared_ptr<const PlantSession>, PlantGauges>> Sessions(
      std::int64_t now_us) {
    std::vector<std::pair<std::shared_ptr<const PlantSession>, PlantGauges>> g;
    std::lock_guard<std::mutex> lock(mu_);
    g.reserve(engine_.size());
    for (std::size_t i = 0; i < engine_.size(); ++i) {
      g.emplace_back(engine_.shared_session(i), engine_.session(i).Gauges(now_us));
    }
    return g;
  }

 private:
  static constexpr std::size_t kNone = static_cast<std::size_t>(-1);

  // With mu_ held: the index of the session of `id`, or kNone.
  std::size_t IndexOf(const std::string& id) const {
    for (std::size_t i = 0; i < engine_.size(); ++i) {
      if (engine_.session(i).id() == id) return i;
    }
    return kNone;
  }

  // With mu_ held: publishes session i's newest checkpoint if checkpoints are on and the
  // plant is served (held, in cluster mode); returns the message (nullopt: none).
  std::optional<mqtt::Message> PublishLastCheckpoint(std::size_t i, std::int64_t now) {
    PlantSession& s = engine_.session(i);
    if (!s.checkpoints_enabled()) return std::nullopt;
    if (server_.view_ && server_.view_->Epoch(shard_[i]) == 0) return std::nullopt;
    const std::optional<proto::Checkpoint> c = s.MakeCheckpoint(now);
    if (!c) return std::nullopt;
    Publication p;
    p.kind = Publication::Kind::kCheckpoint;
    p.plant = i;
    p.message = s.CheckpointMessage(*c);
    engine_.OnPublished(p, transport_->Publish(p.message) == mqtt::PublishResult::kOk);
    return p.message;
  }

  // The connection's delivery thread.
  void OnMessage(const mqtt::Message& m) {
    const std::int64_t recv_us = SteadyNowUs();
    if (filter_others_ && !Mine(m.topic)) return;  // its owner gets it on its own connection
    if (!engine_.Serves(m.topic)) {
      // Undeclared plants and stray topics (the wildcard watch): counted without the lock, so
      // a flood of them does not hold up the timer or cost the served plants more than this.
      engine_.CountUnserved(m.topic, recv_us);
      return;
    }
    std::lock_guard<std::mutex> lock(mu_);
    if (server_.stopping_.load(std::memory_order_relaxed)) {
      server_.dropped_stopping_.fetch_add(1, std::memory_order_relaxed);
      return;
    }
    const std::size_t session = engine_.SessionOf(m.topic);
    if (session == kNone) {
      // Its plant was removed by a reload after the check above.
      engine_.CountUnserved(m.topic, recv_us);
      return;
    }
    if (server_.view_ && server_.view_->Epoch(shard_[session]) == 0 && !IsCheckpoint(m.topic)) {
      // In flight when its shard was released (or the wildcard watch): not ours to control.
      // Checkpoints are the exception: a parked session keeps the owner's newest.
      server_.not_owned_.fetch_add(1, std::memory_order_relaxed);
      return;
    }
    engine_.Handle(m.topic, m.payload, recv_us, SteadyNowUs(), m.retained, &out_);
    Flush(recv_us);
    if (engine_.next_deadline_us() < timer_wake_us_) cv_.notify_one();
  }

  static bool IsCheckpoint(std::string_view topic) {
    constexpr std::string_view kSuffix = "/checkpoint";
    return topic.size() > kSuffix.size() &&
           topic.compare(topic.size() - kSuffix.size(), kSuffix.size(), kSuffix) == 0;
  }

  // For the control connection's wildcard: false for a declared plant of another worker.
  bool Mine(std::string_view topic) const {
    const std::string_view prefix = server_.config_.topic_prefix;
    if (topic.size() <= prefix.size() + 7 || topic.compare(0, prefix.size(), prefix) != 0 ||
        topic.compare(prefix.size(), 7, "/plant/") != 0) {
      return true;  // not a plant topic: counted here
    }
    const std::string_view rest = topic.substr(prefix.size() + 7);
    const std::size_t owner = server_.DeclaredOwner(rest.substr(0, rest.find('/')));
    return owner == index_ || owner == static_cast<std::size_t>(-1);
  }

  void TimerLoop() {
    std::unique_lock<std::mutex> lock(mu_);
    while (!stop_) {
      // At least once a second, with the lock: a worker stuck in a message stops the heartbeat.
      heartbeat_us_.store(SteadyNowUs(), std::memory_order_relaxed);
      timer_wake_us_ = std::min(engine_.next_deadline_us(), SteadyNowUs() + kHeartbeatUs);
      cv_.wait_until(lock, ToTimePoint(timer_wake_us_));
      if (stop_) break;
      const std::int64_t now = SteadyNowUs();
      if (now >= engine_.next_deadline_us()) {
        engine_.Tick(now, &out_);
        Flush(now);
      }
    }
  }

  // With mu_ held. `start_us`: arrival of the message, or start of the tick, whose commands
  // these are: the control step time is observed from it for each command.
  void Flush(std::int64_t start_us) {
    for (const Publication& p : out_) {
      if (server_.view_ && !Owned(p)) {
        if (p.kind == Publication::Kind::kCommand) {
          server_.withheld_.fetch_add(1, std::memory_order_relaxed);
          engine_.OnPublished(p, false);  // never reaches the plant: the loop must know
        }
        continue;
      }
      // States are for watchers: none while disconnected, and no failure counted for them.
      if (p.kind == Publication::Kind::kState && !transport_->connected()) continue;
      engine_.OnPublished(p, transport_->Publish(p.message) == mqtt::PublishResult::kOk);
      if (p.kind == Publication::Kind::kCommand) {
        engine_.session(p.plant).histograms().control_step.Observe(
            static_cast<double>(SteadyNowUs() - start_us) * 1e-6);
      }
    }
    out_.Clear();  // keeps the slots and their strings for the next message
  }

  // Cluster mode, at the moment of publishing: the plant's shard is held, the lease cannot
  // have expired, and a command belongs to the session of the claim held now (its seq carries
  // that claim's epoch), so no command of a lost or older claim goes out.
  bool Owned(const Publication& p) const {
    const int shard = shard_[p.plant];
    const std::int64_t epoch = server_.view_->Epoch(shard);
    if (epoch == 0 || !server_.view_->MayPublish(std::chrono::steady_clock::now())) return false;
    return p.kind != Publication::Kind::kCommand || cluster::EpochOfSeq(p.seq) == epoch;
  }

  Server& server_;
  const std::size_t index_;
  bool filter_others_ = false;
  std::mutex mu_;  // engine_, out_, timer_wake_us_, stop_
  std::vector<int> shard_;  // cluster mode: the shard of each session; empty without
  Engine engine_;
  std::atomic<std::size_t> plants_{0};  // engine_.size(), for readers without the lock
  std::unique_ptr<mqtt::Transport> transport_;
  Outbox out_;  // reused by every message and tick
  std::condition_variable cv_;
  std::int64_t timer_wake_us_ = std::numeric_limits<std::int64_t>::min();
  std::atomic<std::int64_t> heartbeat_us_{0};
  bool stop_ = false;
  std::thread timer_;
};

TransportFactory PahoTransportFactory(mqtt::ClientOptions base) {
  return [base = std::move(base)](std::size_t worker) {
    mqtt::ClientOptions o = base;
    o.client_id = base.client_id + "-w" + std::to_string(worker);
    if (worker != 0) o.will.reset();
    return mqtt::MakePahoTransport(o);
  };
}

Server::Server(ServerConfig config, const TransportFactory& make_transport, ServerOptions options)
    : config_(std::move(config)), options_(options) {
  const proto::Topics topics(config_.topic_prefix);
  status_topic_ = topics.server_status(config_.server_id);
  counters_topic_ = config_.topic_prefix + "/server/" + config_.server_id + "/counters";
  const std::size_t n = std::max<std::size_t>(
      1, std::min(static_cast<std::size_t>(std::max(1, config_.workers)), config_.plants.size()));
  std::vector<std::vector<std::size_t>> share(n);
  for (std::size_t i = 0; i < config_.plants.size(); ++i) {
    share[i % n].push_back(i);
    worker_of_.emplace_back(config_.plants[i].id, i % n);
  }
  std::sort(worker_of_.begin(), worker_of_.end());
  plant_count_ = config_.plants.size();
  if (config_.cluster) {
    // Validates the section again (a config built in code skips the parser).
    ownership_ = std::make_unique<cluster::Ownership>(
        *config_.cluster, [this](const cluster::ShardEvent& e) { OnShardEvent(e); });
    view_ = std::make_unique<cluster::OwnershipView>(config_.cluster->shards);
    for (const PlantConfig& p : config_.plants) {
      plant_shard_.push_back(cluster::ShardOf(p.id, config_.cluster->shards));
    }
  }
  const std::int64_t start = SteadyNowUs();
  // Sessions are created now: their command seqs start at the wall clock (us since the epoch).
  const std::uint64_t first_seq = CommandSeqBaseNow();
  for (std::size_t w = 0; w < n; ++w) {
    workers_.push_back(
        std::make_unique<Worker>(*this, w, share[w], make_transport(w), start, first_seq));
  }
}

Server::~Server() { Stop(); }

void Server::OnShardEvent(const cluster::ShardEvent& e) {
  // Not while a reload adds or removes sessions: each sees the other's whole work.
  std::lock_guard<std::mutex> reload_lock(reload_mu_);
  std::size_t plants = 0;
  if (e.kind == cluster::ShardEvent::Kind::kAcquired) {
    const std::optional<std::uint64_t> first = cluster::FirstSeqOfEpoch(e.epoch);
    if (!first) {
      // Held, but no seq can carry this epoch: its plants get no command (counted).
      epoch_overflow_.fetch_add(1, std::memory_order_relaxed);
      spdlog::error(
          "cluster: shard {} acquired with epoch {}, beyond the {} a command seq can "
          "carry: its plants are not served (see docs/protocol.md)",
          e.shard, e.epoch, cluster::kMaxSeqEpoch);
      return;
    }
    for (auto& w : workers_) w->StartOwnedSessions(e.shard, *first);
    view_->Set(e.shard, e.epoch);
    for (auto& w : workers_) plants += w->SubscribeShard(e.shard, true);
    acquired_.fetch_add(1, std::memory_order_relaxed);
  } else {
    // Before the key is deleted: no command of this shard goes out after the fences (a
    // message being handled finishes first), so none can follow the next owner's first.
    view_->Clear(e.shard);
    for (auto& w : workers_) w->ParkSessions(e.shard);
    for (auto& w : workers_) plants += w->SubscribeShard(e.shard, false);
    released_.fetch_add(1, std::memory_order_relaxed);
  }
  spdlog::info("cluster: {} shard {} (epoch {}, {}): {} plant(s)",
               e.kind == cluster::ShardEvent::Kind::kAcquired ? "acquired" : "released", e.shard,
               e.epoch, cluster::ToString(e.reason), plants);
}

void Server::ClusterLoop() {
  using Clock = std::chrono::steady_clock;
  // Step() keeps its own keep-alive and poll times; turning more often than the poll only
  // makes it meet them on time.
  const auto turn =
      std::chrono::milliseconds(std::clamp(config_.cluster->poll_interval_ms / 4, 5, 50));
  std::string last_error;
  std::unique_lock<std::mutex> lock(cluster_mu_);
  while (!cluster_stop_) {
    lock.unlock();
    ownership_->Step(Clock::now());
    // After the step: the deadline only moves later in it, so the old one was conservative.
    view_->SetDeadline(ownership_->publish_deadline());
    const cluster::OwnershipCounters& oc = ownership_->counters();
    ClusterCounters c;
    c.enabled = true;
    c.lease_id = ownership_->lease_id();
    c.members = ownership_->members().size();
    c.lease_grants = oc.lease_grants;
    c.lease_grant_failures = oc.lease_grant_failures;
    c.leases_lost = oc.leases_lost;
    c.keepalive_failures = oc.keepalive_failures;
    c.poll_failures = oc.poll_failures;
    c.claim_conflicts = oc.claim_conflicts;
    c.duplicate_id = oc.duplicate_id;
    if (ownership_->last_error() != last_error) {
      last_error = ownership_->last_error();
      if (!last_error.empty()) spdlog::warn("cluster: {}", last_error);
    }
    lock.lock();
    cluster_snapshot_ = c;
    cluster_error_ = ownership_->last_error();
    cluster_cv_.wait_for(lock, turn, [this] { return cluster_stop_; });
  }
}

std::size_t Server::DeclaredOwner(std::string_view plant_id) const {
  std::lock_guard<std::mutex> lock(table_mu_);
  const auto it = std::lower_bound(
      worker_of_.begin(), worker_of_.end(), plant_id,
      [](const std::pair<std::string, std::size_t>& e, std::string_view k) { return e.first < k; });
  if (it != worker_of_.end() && it->first == plant_id) return it->second;
  return static_cast<std::size_t>(-1);
}

std::size_t Server::WorkerOf(std::string_view plant_id) const {
  const std::size_t w = DeclaredOwner(plant_id);
  return w == static_cast<std::size_t>(-1) ? 0 : w;
}

std::vector<std::string> Server::PlantIds() const {
  std::lock_guard<std::mutex> lock(table_mu_);
  std::vector<std::string> ids;
  for (const PlantConfig& p : config_.plants) ids.push_back(p.id);
  return ids;
}

Server::ReloadResult Server::RefuseReload(const std::string& why) {
  reloads_failed_.fetch_add(1, std::memory_order_relaxed);
  spdlog::error("config reload refused, nothing changed: {}", why);
  ReloadResult r;
  r.message = why;
  return r;
}

Server::ReloadResult Server::Reload(ServerConfig next) {
  std::unique_lock<std::mutex> reload_lock(reload_mu_);
  if (!started_.load() || stopping_.load()) return RefuseReload("the server is not running");
  const std::vector<std::string> restart = RestartOnlyChanges(config_, next);
  if (!restart.empty()) {
    std::string names;
    for (const std::string& f : restart) names += (names.empty() ? "" : ", ") + f;
    return RefuseReload("field(s) " + names +
                        " changed: only \"plants\" can change at run time, the others need a "
                        "restart");
  }
  // Only this thread writes config_.plants (under reload_mu_): read here without table_mu_.
  const auto find = [](const std::vector<PlantConfig>& v, const std::string& id) {
    return std::find_if(v.begin(), v.end(), [&](const PlantConfig& p) { return p.id == id; });
  };
  ReloadResult r;
  std::vector<const PlantConfig*> added, changed;
  for (const PlantConfig& p : next.plants) {
    const auto old = find(config_.plants, p.id);
    if (old == config_.plants.end()) {
      added.push_back(&p);
    } else if (old->source != p.source) {
      changed.push_back(&p);
    } else {
      ++r.unchanged;
    }
  }
  for (const PlantConfig& p : config_.plants) {
    if (find(next.plants, p.id) == next.plants.end()) r.removed.push_back(p.id);
  }
  // Every new session is built once before anything changes, so a controller that refuses its
  // design refuses the reload as a whole.
  const proto::Topics topics(config_.topic_prefix);
  for (const std::vector<const PlantConfig*>* list : {&added, &changed}) {
    for (const PlantConfig* p : *list) {
      try {
        PlantSession trial(*p, topics, 0, config_.state_rate_hz, SteadyNowUs(), 1);
      } catch (const std::invalid_argument& e) {
        return RefuseReload("plant \"" + p->id + "\": " + e.what());
      }
    }
  }
  for (const std::string& id : r.removed) {
    const std::uint64_t seq = workers_[WorkerOf(id)]->RemovePlant(id);
    retired_seq_[id] = seq;
  }
  for (const PlantConfig* p : changed) {
    workers_[WorkerOf(p->id)]->ReplacePlant(*p);
    r.changed.push_back(p->id);
  }
  for (const PlantConfig* p : added) {
    // The worker with the fewest plants (the lowest index of those): the spread of the
    // start's round robin, kept as plants come and go.
    std::size_t w = 0;
    for (std::size_t k = 1; k < workers_.size(); ++k) {
      if (workers_[k]->plants() < workers_[w]->plants()) w = k;
    }
    const auto retired = retired_seq_.find(p->id);
    workers_[w]->AddPlant(*p, retired != retired_seq_.end() ? retired->second : 0);
    r.added.push_back(p->id);
  }
  std::vector<std::pair<std::string, std::size_t>> worker_of;
  for (std::size_t k = 0; k < workers_.size(); ++k) {
    for (std::string& id : workers_[k]->Ids()) worker_of.emplace_back(std::move(id), k);
  }
  std::sort(worker_of.begin(), worker_of.end());
  {
    std::lock_guard<std::mutex> lock(table_mu_);
    config_.plants = next.plants;
    worker_of_ = std::move(worker_of);
    plant_shard_.clear();
    if (config_.cluster) {
      for (const PlantConfig& p : config_.plants) {
        plant_shard_.push_back(cluster::ShardOf(p.id, config_.cluster->shards));
      }
    }
    plant_count_ = config_.plants.size();
  }
  reload_lock.unlock();
  reloads_.fetch_add(1, std::memory_order_relaxed);
  r.ok = true;
  const auto join = [](const std::vector<std::string>& v) {
    std::string s;
    for (const std::string& e : v) s += (s.empty() ? "" : ",") + e;
    return s.empty() ? std::string("-") : s;
  };
  r.message = "added " + join(r.added) + ", removed " + join(r.removed) + ", changed " +
              join(r.changed) + ", unchanged " + std::to_string(r.unchanged);
  spdlog::info("config reloaded: {}", r.message);
  // The retained online status lists the plants: published again with the new list. Not under
  // run_mu_: Paho's callback thread holds Paho's own lock when it enters OnSubscribed, which
  // takes run_mu_, so publishing with run_mu_ held here deadlocked the two (seen in the cluster
  // reload test under ASan). A status OnSubscribed publishes meanwhile has the new list too.
  bool republish = false;
  {
    std::lock_guard<std::mutex> lock(run_mu_);
    republish = online_published_ && !stopping_.load();
  }
  if (republish) {
    workers_[0]->transport().Publish(mqtt::Message{
        status_topic_, StatusPayload(PlantIds(), proto::Status::State::kOnline, SteadyNowUs()), 1,
        true, 0});
  }
  return r;
}

mqtt::Transport& Server::transport(std::size_t k) { return workers_.at(k)->transport(); }
const mqtt::Transport& Server::transport(std::size_t k) const {
  return workers_.at(k)->transport();
}

void Server::Notify(const std::string& state) const {
  if (options_.notify) {
    options_.notify(state);
  } else {
    SystemdNotify(state);
  }
}

Server::Health Server::Ready() const {
  Health h = Connected();
  if (!h.ok || !view_) return h;
  std::string error;
  ClusterCounters c;
  {
    std::lock_guard<std::mutex> lock(cluster_mu_);
    error = cluster_error_;
    c = cluster_snapshot_;
  }
  const std::string etcd =
      error.empty() ? std::string("etcd reachable") : "etcd unreachable or failing: " + error;
  const std::string shards = std::to_string(view_->held()) + " of " +
                             std::to_string(config_.cluster->shards) + " shard(s) held";
  if (!view_->MayPublish(std::chrono::steady_clock::now())) {
    return {false, "cluster instance " + config_.cluster->instance_id + ": no valid lease (" +
                       (c.lease_id == 0 ? std::string("none granted yet") : "expired or lost") +
                       "), commands withheld; " + shards + "; " + etcd};
  }
  h.reason += "; lease held, " + shards + ", " + std::to_string(c.members) + " member(s), " + etcd;
  return h;
}

Server::Health Server::Connected() const {
  if (!started_.load()) return {false, "not started"};
  if (stopping_.load()) return {false, "shutting down"};
  for (std::size_t k = 0; k < workers_.size(); ++k) {
    const mqtt::Transport& t = workers_[k]->transport();
    if (!t.connected()) {
      const std::string e = t.last_connect_error();
      return {false, "worker " + std::to_string(k) + ": not connected to the broker " +
                         config_.broker.uri + (e.empty() ? std::string() : ": " + e)};
    }
    if (!t.subscribed()) {
      return {false, "worker " + std::to_string(k) +
                         ": connected, its subscriptions to the "
                         "topics of its " +
                         std::to_string(workers_[k]->plants()) + " plant(s) not all granted (yet)"};
    }
  }
  const std::size_t plants = plant_count_.load();
  if (view_) {
    std::size_t owned = 0;
    {
      std::lock_guard<std::mutex> lock(table_mu_);
      for (const int shard : plant_shard_) owned += view_->Epoch(shard) != 0 ? 1 : 0;
    }
    return {true, "connected and subscribed: cluster instance " + config_.cluster->instance_id +
                      " serving " + std::to_string(owned) + " of " + std::to_string(plants) +
                      " plant(s) (the shards it owns) on " + std::to_string(workers_.size()) +
                      " worker(s)"};
  }
  return {true, "connected and subscribed: serving " + std::to_string(plants) + " plant(s) on " +
                    std::to_string(workers_.size()) + " worker(s)"};
}

Server::Health Server::Live(std::int64_t now_us) const {
  if (!started_.load()) return {false, "not started"};
  if (stopped_.load()) return {false, "stopped"};
  const std::int64_t bound_us =
      std::chrono::duration_cast<std::chrono::microseconds>(options_.live_bound).count();
  const auto stale = [&](std::int64_t beat) { return beat == 0 || now_us - beat > bound_us; };
  for (std::size_t k = 0; k < workers_.size(); ++k) {
    const std::int64_t beat = workers_[k]->heartbeat_us();
    if (stale(beat)) {
      return {false, "worker " + std::to_string(k) + ": its timer has not turned for " +
                         (beat == 0 ? std::string("ever")
                                    : std::to_string((now_us - beat) / 1000) + " ms") +
                         " (bound " + std::to_string(bound_us / 1000) + " ms)"};
    }
  }
  const std::int64_t beat = run_heartbeat_us_.load(std::memory_order_relaxed);
  if (stale(beat)) {
    return {false, beat == 0 ? std::string("the main loop is not running")
                             : "the main loop has not turned for " +
                                   std::to_string((now_us - beat) / 1000) + " ms"};
  }
  return {true, "alive: " + std::to_string(workers_.size()) +
                    " worker(s) and the main loop "
                    "turning"};
}

void Server::ForEachPlant(
    std::int64_t now_us,
    const std::function<void(const PlantSession&, const PlantGauges&)>& f) const {
  for (const auto& w : workers_) {
    for (const auto& [session, gauges] : w->Sessions(now_us)) f(*session, gauges);
  }
}

void Server::OnSubscribed(std::size_t worker) {
  (void)worker;
  {
    std::lock_guard<std::mutex> lock(run_mu_);
    if (online_published_ || stopping_.load() || !Connected().ok) return;
    online_published_ = true;
    ready_event_ = true;
    // Only now: every worker's broker has its subscriptions, so a plant that sees "online"
    // can be sure its measurements are delivered.
    workers_[0]->transport().Publish(mqtt::Message{
        status_topic_, StatusPayload(PlantIds(), proto::Status::State::kOnline, SteadyNowUs()), 1,
        true, 0});
  }
  run_cv_.notify_all();
}

void Server::OnConnection(std::size_t worker, bool connected, const std::string& cause) {
  {
    std::lock_guard<std::mutex> lock(run_mu_);
    if (!connected) online_published_ = false;  // re-published once all are subscribed again
    if (connection_events_.size() < 64) connection_events_.push_back({worker, connected, cause});
  }
  run_cv_.notify_all();
}

bool Server::Start() {
  if (started_.exchange(true)) return true;
  for (std::size_t w = 0; w < workers_.size(); ++w) {
    workers_[w]->SetUp(w == 0 && config_.watch_undeclared_plants);
  }
  for (auto& w : workers_) w->StartTimer();
  for (auto& w : workers_) w->transport().Start();
  spdlog::info("aemc-server {} ({}): {} plant(s) on {} worker(s), one connection each, prefix {}",
               Version(), config_.server_id, config_.plants.size(), workers_.size(),
               config_.topic_prefix);
  const auto start_cluster = [this] {
    if (!ownership_) return;
    std::string endpoints;
    for (const std::string& e : config_.cluster->etcd_endpoints) {
      endpoints += (endpoints.empty() ? "" : ",") + e;
    }
    spdlog::info(
        "cluster: instance {} on etcd {}, {} shards, lease {} s: serving only the "
        "plants of the shards it owns",
        config_.cluster->instance_id, endpoints, config_.cluster->shards,
        config_.cluster->lease_ttl_s);
    cluster_thread_ = std::thread([this] { ClusterLoop(); });
  };
  if (options_.require_broker) {
    const auto deadline = std::chrono::steady_clock::now() + options_.broker_wait;
    bool all = true;
    for (auto& w : workers_) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          deadline - std::chrono::steady_clock::now());
      all = w->transport().WaitConnected(std::max(std::chrono::milliseconds(0), left)) && all;
    }
    if (!all) {
      std::string why;
      for (auto& w : workers_) {
        const std::string e = w->transport().last_connect_error();
        if (!e.empty()) {
          why = ": " + e;
          break;
        }
      }
      spdlog::error("no connection to the broker {} within {} ms{}", config_.broker.uri,
                    options_.broker_wait.count(), why);
      stopping_ = true;
      for (auto& w : workers_) w->StopTimer();
      for (auto& w : workers_) w->transport().Stop(std::nullopt, std::chrono::milliseconds(500));
      stopped_ = true;
      return false;
    }
  }
  start_cluster();
  return true;
}

void Server::RequestStop() {
  {
    std::lock_guard<std::mutex> lock(run_mu_);
    stop_requested_ = true;
  }
  run_cv_.notify_all();
}

void Server::Run() {
  const bool report = config_.counters_log_period_s > 0;
  // Without reports the loop only wakes for connection events (and once an hour).
  const auto period = std::chrono::microseconds(
      report ? std::max<std::int64_t>(1000, std::llround(config_.counters_log_period_s * 1e6))
             : 3600LL * 1000000);
  auto next = std::chrono::steady_clock::now() + period;
  // systemd's watchdog: WATCHDOG=1 every half of WATCHDOG_USEC while Live().
  const std::chrono::microseconds watchdog = SystemdWatchdogInterval();
  const auto turn = std::chrono::microseconds(
      watchdog.count() > 0 ? std::min<std::int64_t>(kHeartbeatUs, watchdog.count() / 2)
                           : kHeartbeatUs);
  auto next_watchdog = std::chrono::steady_clock::now();
  bool announced = false;
  std::string withheld;  // why the last watchdog ping was withheld
  std::unique_lock<std::mutex> lock(run_mu_);
  run_heartbeat_us_.store(SteadyNowUs(), std::memory_order_relaxed);
  while (!stop_requested_) {
    run_cv_.wait_until(lock, std::min(next, std::chrono::steady_clock::now() + turn), [this] {
      return stop_requested_ || !connection_events_.empty() || ready_event_;
    });
    run_heartbeat_us_.store(SteadyNowUs(), std::memory_order_relaxed);
    std::vector<ConnectionEvent> events;
    events.swap(connection_events_);
    const bool ready_now = ready_event_;
    ready_event_ = false;
    lock.unlock();
    if (watchdog.count() > 0 && std::chrono::steady_clock::now() >= next_watchdog) {
      const Health live = Live(SteadyNowUs());
      if (live.ok) {
        Notify("WATCHDOG=1");
        withheld.clear();
      } else if (live.reason != withheld) {
        spdlog::error("watchdog ping withheld: {}", live.reason);
        withheld = live.reason;
      }
      next_watchdog = std::chrono::steady_clock::now() + watchdog / 2;
    }
    for (const auto& e : events) {
      if (e.connected) {
        spdlog::info("connected to {} (worker {}: {})", config_.broker.uri, e.worker, e.cause);
      } else {
        spdlog::warn("no connection to {} (worker {}): {}", config_.broker.uri, e.worker,
                     e.cause.empty() ? "connection lost" : e.cause);
      }
    }
    // After the connection lines of the same turn, which came first.
    if (ready_now) {
      const Health h = Connected();
      spdlog::info("ready: {}", h.reason);
      if (!announced) Notify("READY=1\nSTATUS=" + h.reason);
      announced = true;
    }
    if (report && std::chrono::steady_clock::now() >= next) {
      const ServerCounters c = counters();
      spdlog::info(
          "server: unknown_plant={} unknown_topic={} published={} not_connected={} "
          "backpressure={} publish_error={} delivery_failures={} received={} connects={} "
          "losses={} nodelay_failures={}",
          c.unknown_plant, c.unknown_topic, c.transport.published,
          c.transport.publish_not_connected, c.transport.publish_backpressure,
          c.transport.publish_error, c.transport.delivery_failures, c.transport.received,
          c.transport.connects, c.transport.connection_losses, c.transport.nodelay_failures);
      workers_[0]->transport().Publish(counters_topic_, CountersJson(SteadyNowUs()), 0, false);
    }
    if (std::chrono::steady_clock::now() >= next) {
      next += period;
      if (next <= std::chrono::steady_clock::now())
        next = std::chrono::steady_clock::now() + period;
    }
    lock.lock();
  }
}

void Server::Stop() {
  if (!started_.load() || stopped_.exchange(true)) return;
  stopping_ = true;
  Notify("STOPPING=1");
  // A message being handled finishes (its command goes out); none is handled after.
  for (auto& w : workers_) w->Fence();
  for (auto& w : workers_) w->StopTimer();
  if (config_.checkpoint.rate_hz > 0.0) {
    std::size_t n = 0;
    for (auto& w : workers_) n += w->PublishLastCheckpoints();
    spdlog::info("stopping: published the last checkpoint of {} plant(s)", n);
  }
  if (cluster_thread_.joinable()) {
    {
      std::lock_guard<std::mutex> lock(cluster_mu_);
      cluster_stop_ = true;
    }
    cluster_cv_.notify_all();
    cluster_thread_.join();
    // Releases every shard and revokes the lease: the others take over at their next poll.
    ownership_->Stop(std::chrono::steady_clock::now());
    view_->SetDeadline({});
  }
  workers_[0]->transport().Publish(counters_topic_, CountersJson(SteadyNowUs()), 0, false);
  // The control connection last, so its offline status is the last word.
  for (std::size_t k = workers_.size(); k-- > 1;) {
    workers_[k]->transport().Stop(std::nullopt, options_.stop_timeout);
  }
  workers_[0]->transport().Stop(
      mqtt::Message{status_topic_,
                    StatusPayload(PlantIds(), proto::Status::State::kOffline, SteadyNowUs()), 1,
                    true, 0},
      options_.stop_timeout);
  for (const auto& w : workers_) w->engine().LogCounters();
  spdlog::info("aemc-server stopped");
}

ServerCounters Server::counters() const {
  ServerCounters c;
  for (const auto& w : workers_) {
    c.unknown_plant += w->engine().unknown_plant();
    c.unknown_topic += w->engine().unknown_topic();
  }
  c.dropped_stopping = dropped_stopping_.load();
  c.config_reloads = reloads_.load();
  c.config_reloads_failed = reloads_failed_.load();
  for (const auto& w : workers_) {
    const mqtt::TransportCounters t = w->transport().counters();
    c.transport.published += t.published;
    c.transport.publish_not_connected += t.publish_not_connected;
    c.transport.publish_backpressure += t.publish_backpressure;
    c.transport.publish_error += t.publish_error;
    c.transport.delivery_failures += t.delivery_failures;
    c.transport.received += t.received;
    c.transport.connects += t.connects;
    c.transport.connection_losses += t.connection_losses;
    c.transport.connect_failures += t.connect_failures;
    c.transport.subscribe_failures += t.subscribe_failures;
    c.transport.nodelay_failures += t.nodelay_failures;
  }
  if (view_) {
    {
      std::lock_guard<std::mutex> lock(cluster_mu_);
      c.cluster = cluster_snapshot_;
    }
    c.cluster.enabled = true;
    c.cluster.may_publish = view_->MayPublish(std::chrono::steady_clock::now());
    c.cluster.owned_shards = static_cast<std::uint64_t>(view_->held());
    std::lock_guard<std::mutex> lock(table_mu_);
    for (const int shard : plant_shard_) c.cluster.owned_plants += view_->Epoch(shard) != 0;
    c.cluster.acquired = acquired_.load();
    c.cluster.released = released_.load();
    c.cluster.commands_withheld = withheld_.load();
    c.cluster.messages_not_owned = not_owned_.load();
    c.cluster.epoch_overflow = epoch_overflow_.load();
  }
  return c;
}

std::string Server::CountersJson(std::int64_t now_us) const {
  const ServerCounters c = counters();
  nlohmann::json j;
  j["v"] = 1;
  j["t_us"] = now_us;
  j["server"] = {{"unknown_plant", c.unknown_plant},
                 {"unknown_topic", c.unknown_topic},
                 {"queue_dropped", c.queue_dropped},
                 {"dropped_stopping", c.dropped_stopping},
                 {"published", c.transport.published},
                 {"publish_not_connected", c.transport.publish_not_connected},
                 {"publish_backpressure", c.transport.publish_backpressure},
                 {"publish_error", c.transport.publish_error},
                 {"delivery_failures", c.transport.delivery_failures},
                 {"received", c.transport.received},
                 {"connects", c.transport.connects},
                 {"connection_losses", c.transport.connection_losses},
                 {"connect_failures", c.transport.connect_failures},
                 {"subscribe_failures", c.transport.subscribe_failures},
                 {"nodelay_failures", c.transport.nodelay_failures},
                 {"config_reloads", c.config_reloads},
                 {"config_reloads_failed", c.config_reloads_failed}};
  if (c.cluster.enabled) {
    const ClusterCounters& k = c.cluster;
    j["cluster"] = {{"instance_id", config_.cluster->instance_id},
                    {"may_publish", k.may_publish},
                    {"owned_shards", k.owned_shards},
                    {"owned_plants", k.owned_plants},
                    {"members", k.members},
                    {"acquired", k.acquired},
                    {"released", k.released},
                    {"commands_withheld", k.commands_withheld},
                    {"messages_not_owned", k.messages_not_owned},
                    {"epoch_overflow", k.epoch_overflow},
                    {"lease_grants", k.lease_grants},
                    {"lease_grant_failures", k.lease_grant_failures},
                    {"leases_lost", k.leases_lost},
                    {"keepalive_failures", k.keepalive_failures},
                    {"poll_failures", k.poll_failures},
                    {"claim_conflicts", k.claim_conflicts},
                    {"duplicate_id", k.duplicate_id}};
  }
  nlohmann::json plants = nlohmann::json::object();
  ForEachPlant(now_us, [&](const PlantSession& s, const PlantGauges&) {
    nlohmann::json pc = nlohmann::json::object();
    // Atomic counters: safe to read while the worker updates them.
    s.counters().ForEach([&](const char* name, std::uint64_t v) { pc[name] = v; });
    s.ForEachChannelCounter([&](const std::string& name, std::uint64_t v) { pc[name] = v; });
    plants[s.id()] = std::move(pc);
  });
  j["plants"] = std::move(plants);
  return j.dump();
}

}  // namespace aemc::server
