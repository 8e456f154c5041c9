// Server: transport callbacks enqueue, workers process and publish, the main thread reports.
#include "aemc/server/server.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <deque>
#include <functional>
#include <limits>
#include <nlohmann/json.hpp>
#include <thread>

#include "aemc/proto/codec.h"
#include "aemc/proto/topics.h"
#include "aemc/server/engine.h"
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

// Waits are capped at a minute, so a deadline of "never" does not overflow the clock.
std::chrono::steady_clock::time_point ToTimePoint(std::int64_t us) {
  const std::int64_t cap = SteadyNowUs() + 60 * 1000000LL;
  return std::chrono::steady_clock::time_point(std::chrono::microseconds(std::min(us, cap)));
}

std::string StatusPayload(const ServerConfig& c, proto::Status::State state, std::int64_t t_us) {
  proto::Status s;
  s.state = state;
  s.version = Version();
  std::vector<std::string> ids;
  for (const auto& p : c.plants) ids.push_back(p.id);
  s.plants = std::move(ids);
  s.t_us = t_us;
  return proto::encode(s);
}

}  // namespace

// One worker thread: a queue of inbound messages and the Engine of its plants.
class Server::Worker {
 public:
  struct Inbound {
    std::string topic;
    std::string payload;
    std::int64_t recv_us = 0;
    bool retained = false;
  };

  Worker(const ServerConfig& config, const std::vector<std::size_t>& plants,
         mqtt::Transport& transport, std::size_t capacity, std::int64_t start_us,
         std::uint64_t first_seq)
      : engine_(config, plants, start_us, first_seq), transport_(transport), capacity_(capacity) {}

  ~Worker() { StopAndJoin(); }

  void Start() {
    thread_ = std::thread([this] { Loop(); });
  }

  /// Called on the transport's thread: must not block beyond the queue lock.
  bool Push(Inbound&& m) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (stop_ || queue_.size() >= capacity_) return false;
      queue_.push_back(std::move(m));
    }
    cv_.notify_one();
    return true;
  }

  /// Processes what is queued, then ends the thread.
  void StopAndJoin() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
    }
    cv_.notify_one();
    if (thread_.joinable()) thread_.join();
  }

  const Engine& engine() const { return engine_; }

 private:
  void Loop() {
    std::deque<Inbound> batch;
    std::unique_lock<std::mutex> lock(mu_);
    for (;;) {
      if (queue_.empty()) {
        if (stop_) break;
        // engine_ is only touched by this thread; its deadline needs no lock.
        const auto deadline = ToTimePoint(engine_.next_deadline_us());
        cv_.wait_until(lock, deadline, [this] { return !queue_.empty() || stop_; });
      }
      batch.swap(queue_);
      lock.unlock();
      for (Inbound& m : batch) {
        engine_.Handle(m.topic, m.payload, m.recv_us, SteadyNowUs(), m.retained, &out_);
        Flush();
      }
      batch.clear();
      const std::int64_t now = SteadyNowUs();
      if (now >= engine_.next_deadline_us()) {
        engine_.Tick(now, &out_);
        Flush();
      }
      lock.lock();
    }
  }

  void Flush() {
    for (const Publication& p : out_) {
      // States are for watchers: none while disconnected, and no failure counted for them.
      if (p.kind == Publication::Kind::kState && !transport_.connected()) continue;
      engine_.OnPublished(p, transport_.Publish(p.message) == mqtt::PublishResult::kOk);
    }
    out_.clear();
  }

  Engine engine_;
  mqtt::Transport& transport_;
  std::size_t capacity_;
  std::vector<Publication> out_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<Inbound> queue_;
  bool stop_ = false;
  std::thread thread_;
};

Server::Server(ServerConfig config, mqtt::Transport& transport, ServerOptions options)
    : config_(std::move(config)), transport_(transport), options_(options) {
  const proto::Topics topics(config_.topic_prefix);
  status_topic_ = topics.server_status(config_.server_id);
  counters_topic_ = config_.topic_prefix + "/server/" + config_.server_id + "/counters";
  const std::size_t n = static_cast<std::size_t>(std::max(1, config_.workers));
  std::vector<std::vector<std::size_t>> share(n);
  for (std::size_t i = 0; i < config_.plants.size(); ++i) {
    share[i % n].push_back(i);
    worker_of_.emplace_back(config_.plants[i].id, i % n);
  }
  std::sort(worker_of_.begin(), worker_of_.end());
  const std::int64_t start = SteadyNowUs();
  // Sessions are created now: their command seqs start at the wall clock (us since the epoch).
  const std::uint64_t first_seq = CommandSeqBaseNow();
  for (std::size_t w = 0; w < n; ++w) {
    workers_.push_back(std::make_unique<Worker>(config_, share[w], transport_,
                                                options_.queue_capacity, start, first_seq));
  }
}

Server::~Server() { Stop(); }

std::size_t Server::WorkerOf(std::string_view plant_id) const {
  const auto it = std::lower_bound(
      worker_of_.begin(), worker_of_.end(), plant_id,
      [](const std::pair<std::string, std::size_t>& e, std::string_view k) { return e.first < k; });
  if (it != worker_of_.end() && it->first == plant_id) return it->second;
  return std::hash<std::string_view>{}(plant_id) % workers_.size();
}

void Server::OnMessage(mqtt::Message&& m) {
  const std::int64_t recv_us = SteadyNowUs();
  if (stopping_.load()) {
    dropped_stopping_.fetch_add(1, std::memory_order_relaxed);
    return;
  }
  // Route by the plant id level; anything unparsable goes to worker 0, which counts it.
  std::size_t w = 0;
  const std::string_view prefix = config_.topic_prefix;
  const std::string_view t = m.topic;
  if (t.size() > prefix.size() + 7 && t.compare(0, prefix.size(), prefix) == 0 &&
      t.compare(prefix.size(), 7, "/plant/") == 0) {
    const std::string_view rest = t.substr(prefix.size() + 7);
    w = WorkerOf(rest.substr(0, rest.find('/')));
  }
  Worker::Inbound in{std::move(m.topic), std::move(m.payload), recv_us, m.retained};
  if (!workers_[w]->Push(std::move(in))) queue_dropped_.fetch_add(1, std::memory_order_relaxed);
}

void Server::OnConnection(bool connected, const std::string& cause) {
  {
    std::lock_guard<std::mutex> lock(run_mu_);
    if (connection_events_.size() < 64) connection_events_.emplace_back(connected, cause);
  }
  run_cv_.notify_all();
}

bool Server::Start() {
  if (started_.exchange(true)) return true;
  const proto::Topics topics(config_.topic_prefix);
  transport_.SetMessageHandler([this](mqtt::Message&& m) { OnMessage(std::move(m)); });
  transport_.SetConnectionHandler(
      [this](bool connected, const std::string& cause) { OnConnection(connected, cause); });
  transport_.Subscribe(topics.plant_filter(proto::TopicKind::kMeas), 0);
  transport_.Subscribe(topics.plant_filter(proto::TopicKind::kTarget), 1);
  transport_.SetOnlineMessage(mqtt::Message{
      status_topic_, StatusPayload(config_, proto::Status::State::kOnline, SteadyNowUs()), 1, true,
      0});
  for (auto& w : workers_) w->Start();
  transport_.Start();
  spdlog::info("aemc-server {} ({}): {} plant(s) on {} worker(s), prefix {}", Version(),
               config_.server_id, config_.plants.size(), workers_.size(), config_.topic_prefix);
  if (options_.require_broker && !transport_.WaitConnected(options_.broker_wait)) {
    spdlog::error("no connection to the broker {} within {} ms", config_.broker.uri,
                  options_.broker_wait.count());
    stopping_ = true;
    for (auto& w : workers_) w->StopAndJoin();
    transport_.Stop(std::nullopt, std::chrono::milliseconds(500));
    stopped_ = true;
    return false;
  }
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
  std::unique_lock<std::mutex> lock(run_mu_);
  while (!stop_requested_) {
    run_cv_.wait_until(lock, next,
                       [this] { return stop_requested_ || !connection_events_.empty(); });
    std::vector<std::pair<bool, std::string>> events;
    events.swap(connection_events_);
    lock.unlock();
    for (const auto& e : events) {
      if (e.first) {
        spdlog::info("connected to {} ({})", config_.broker.uri, e.second);
      } else {
        spdlog::warn("no connection to {}: {}", config_.broker.uri,
                     e.second.empty() ? "connection lost" : e.second);
      }
    }
    if (report && std::chrono::steady_clock::now() >= next) {
      const ServerCounters c = counters();
      spdlog::info(
          "server: unknown_plant={} unknown_topic={} queue_dropped={} published={} "
          "not_connected={} backpressure={} connects={} losses={}",
          c.unknown_plant, c.unknown_topic, c.queue_dropped, c.transport.published,
          c.transport.publish_not_connected, c.transport.publish_backpressure, c.transport.connects,
          c.transport.connection_losses);
      transport_.Publish(counters_topic_, CountersJson(SteadyNowUs()), 0, false);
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
  for (auto& w : workers_) w->StopAndJoin();  // drains: queued measurements still answered
  transport_.Publish(counters_topic_, CountersJson(SteadyNowUs()), 0, false);
  transport_.Stop(
      mqtt::Message{status_topic_,
                    StatusPayload(config_, proto::Status::State::kOffline, SteadyNowUs()), 1, true,
                    0},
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
  c.queue_dropped = queue_dropped_.load();
  c.dropped_stopping = dropped_stopping_.load();
  c.transport = transport_.counters();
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
                 {"subscribe_failures", c.transport.subscribe_failures}};
  nlohmann::json plants = nlohmann::json::object();
  for (const auto& w : workers_) {
    const Engine& e = w->engine();
    for (std::size_t i = 0; i < e.size(); ++i) {
      nlohmann::json pc = nlohmann::json::object();
      // Atomic counters: safe to read while the worker updates them.
      e.session(i).counters().ForEach([&](const char* name, std::uint64_t v) { pc[name] = v; });
      plants[e.session(i).id()] = std::move(pc);
    }
  }
  j["plants"] = std::move(plants);
  return j.dump();
}

}  // namespace aemc::server
