// Engine: topic -> session routing, unknown-plant accounting, timed work.
#include "aemc/server/engine.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <limits>

namespace aemc::server {

namespace {
constexpr std::int64_t kUnknownLogIntervalUs = 10000000;

// The {id} of {prefix}/plant/{id}/meas or .../target with a valid id, else empty; a view
// into `topic` (proto::parse_plant_topic copies the id).
std::string_view PlantIdOfInput(std::string_view topic, std::string_view prefix) {
  constexpr std::string_view kPlant = "/plant/";
  if (topic.size() <= prefix.size() + kPlant.size() || topic.substr(0, prefix.size()) != prefix ||
      topic.substr(prefix.size(), kPlant.size()) != kPlant) {
    return {};
  }
  const std::string_view rest = topic.substr(prefix.size() + kPlant.size());
  const auto slash = rest.find('/');
  if (slash == std::string_view::npos) return {};
  const std::string_view id = rest.substr(0, slash);
  const std::string_view kind = rest.substr(slash + 1);
  if (kind != "meas" && kind != "target") return {};
  return proto::is_valid_id(id) ? id : std::string_view();
}

std::vector<std::size_t> All(const ServerConfig& c) {
  std::vector<std::size_t> v(c.plants.size());
  for (std::size_t i = 0; i < v.size(); ++i) v[i] = i;
  return v;
}
}  // namespace

Engine::Engine(const ServerConfig& config, std::int64_t start_us,
               std::uint64_t first_command_seq)
    : Engine(config, All(config), start_us, first_command_seq) {}

Engine::Engine(const ServerConfig& config, const std::vector<std::size_t>& plants,
               std::int64_t start_us, std::uint64_t first_command_seq)
    : topics_(config.topic_prefix),
      state_rate_hz_(config.state_rate_hz),
      checkpoint_(config.checkpoint) {
  for (std::size_t i : plants) {
    const PlantConfig& p = config.plants.at(i);
    sessions_.push_back(std::make_shared<PlantSession>(p, topics_, sessions_.size(), state_rate_hz_,
                                                       start_us, first_command_seq));
    if (checkpoint_.rate_hz > 0.0) sessions_.back()->EnableCheckpoints(checkpoint_, start_us);
  }
  Rebuild();
  if (config.counters_log_period_s > 0.0) {
    log_period_us_ = std::max<std::int64_t>(1, std::llround(config.counters_log_period_s * 1e6));
    next_log_us_ = start_us + log_period_us_;
  }
}

void Engine::Rebuild() {
  by_id_.clear();
  auto routes = std::make_shared<std::vector<Route>>();
  for (std::size_t i = 0; i < sessions_.size(); ++i) {
    PlantSession& s = *sessions_[i];
    s.set_index(i);
    by_id_.emplace_back(s.id(), i);
    routes->push_back(Route{topics_.meas(s.id()), i, Route::Kind::kMeas});
    routes->push_back(Route{topics_.target(s.id()), i, Route::Kind::kTarget});
    if (s.checkpoints_enabled()) {
      routes->push_back(Route{topics_.checkpoint(s.id()), i, Route::Kind::kCheckpoint});
    }
  }
  std::sort(by_id_.begin(), by_id_.end());
  std::sort(routes->begin(), routes->end(),
            [](const Route& a, const Route& b) { return a.topic < b.topic; });
  std::atomic_store(&routes_, std::shared_ptr<const std::vector<Route>>(std::move(routes)));
}

PlantSession& Engine::Add(const PlantConfig& plant, std::int64_t now_us, std::uint64_t first_seq) {
  auto s = std::make_shared<PlantSession>(plant, topics_, sessions_.size(), state_rate_hz_, now_us,
                                          first_seq);
  if (checkpoint_.rate_hz > 0.0) s->EnableCheckpoints(checkpoint_, now_us);
  sessions_.push_back(std::move(s));
  Rebuild();
  return *sessions_.back();
}

std::shared_ptr<PlantSession> Engine::Remove(std::string_view id) {
  const auto it =
      std::find_if(sessions_.begin(), sessions_.end(),
                   [&](const std::shared_ptr<PlantSession>& s) { return s->id() == id; });
  if (it == sessions_.end()) return nullptr;
  std::shared_ptr<PlantSession> gone = std::move(*it);
  sessions_.erase(it);
  Rebuild();
  return gone;
}

PlantSession* Engine::Find(std::string_view id) {
  const auto it = std::lower_bound(
      by_id_.begin(), by_id_.end(), id,
      [](const std::pair<std::string, std::size_t>& e, std::string_view k) { return e.first < k; });
  if (it == by_id_.end() || it->first != id) return nullptr;
  return sessions_[it->second].get();
}

const Engine::Route* Engine::FindRoute(const std::vector<Route>& routes, std::string_view topic) {
  const auto route = std::lower_bound(
      routes.begin(), routes.end(), topic,
      [](const Route& r, std::string_view t) { return std::string_view(r.topic) < t; });
  return route != routes.end() && route->topic == topic ? &*route : nullptr;
}

bool Engine::Serves(std::string_view topic) const {
  const std::shared_ptr<const std::vector<Route>> routes = std::atomic_load(&routes_);
  return FindRoute(*routes, topic) != nullptr;
}

std::size_t Engine::SessionOf(std::string_view topic) const {
  const std::shared_ptr<const std::vector<Route>> routes = std::atomic_load(&routes_);
  const Route* r = FindRoute(*routes, topic);
  return r != nullptr ? r->session : static_cast<std::size_t>(-1);
}

void Engine::Handle(std::string_view topic, std::string_view payload, std::int64_t recv_us,
                    std::int64_t now_us, bool retained, Outbox* out) {
  // The engine's own thread (the only writer): routes_ read without the atomic.
  if (const Route* route = FindRoute(*routes_, topic)) {
    PlantSession& s = *sessions_[route->session];
    switch (route->kind) {
      case Route::Kind::kMeas:
        s.OnMeasurement(payload, retained, recv_us, now_us, out);
        break;
      case Route::Kind::kTarget:
        s.OnTarget(payload, now_us);
        break;
      case Route::Kind::kCheckpoint:
        s.OnCheckpoint(payload, now_us);
        break;
    }
    return;
  }
  CountUnserved(topic, now_us);
}

void Engine::CountUnserved(std::string_view topic, std::int64_t now_us) {
  const std::string_view id = PlantIdOfInput(topic, topics_.prefix());
  if (id.empty()) {
    unknown_topic_.fetch_add(1, std::memory_order_relaxed);
    return;
  }
  unknown_plant_.fetch_add(1, std::memory_order_relaxed);
  std::int64_t allowed = unknown_log_allowed_us_.load(std::memory_order_relaxed);
  if (now_us < allowed || !unknown_log_allowed_us_.compare_exchange_strong(
                              allowed, now_us + kUnknownLogIntervalUs, std::memory_order_relaxed)) {
    unknown_log_suppressed_.fetch_add(1, std::memory_order_relaxed);
    return;
  }
  spdlog::warn("message for undeclared plant \"{}\" dropped ({} more not logged)", id,
               unknown_log_suppressed_.exchange(0, std::memory_order_relaxed));
}

void Engine::Tick(std::int64_t now_us, Outbox* out) {
  for (auto& s : sessions_) {
    if (now_us >= s->next_deadline_us()) s->Tick(now_us, out);
  }
  if (log_period_us_ > 0 && now_us >= next_log_us_) {
    LogCounters();
    next_log_us_ += log_period_us_;
    if (next_log_us_ <= now_us) next_log_us_ = now_us + log_period_us_;
  }
}

std::int64_t Engine::next_deadline_us() const {
  std::int64_t t = log_period_us_ > 0 ? next_log_us_ : std::numeric_limits<std::int64_t>::max();
  for (const auto& s : sessions_) t = std::min(t, s->next_deadline_us());
  return t;
}

void Engine::OnPublished(const Publication& p, bool ok) {
  if (p.plant < sessions_.size()) sessions_[p.plant]->OnPublished(p, ok);
}

void Engine::LogCounters() const {
  for (const auto& s : sessions_) {
    std::string line;
    s->counters().ForEach([&](const char* name, std::uint64_t v) {
      if (v == 0) return;
      line += ' ';
      line += name;
      line += '=';
      line += std::to_string(v);
    });
    const control::DelayEstimator& d = s->delay();
    spdlog::info("plant {}:{}{}", s->id(), line.empty() ? " no traffic" : line,
                 d.learned() ? fmt::format(" delay_s={:.4f}", d.loop_delay_s()) : std::string());
  }
}

}  // namespace aemc::server
