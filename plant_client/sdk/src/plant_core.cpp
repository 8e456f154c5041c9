// PlantCore: the plant side's events in time order on the caller's host time.
#include "aemc/plant_sdk/plant_core.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <utility>

#include "aemc/proto/codec.h"
#include "aemc/proto/loop_messages.h"
#include "aemc/proto/topics.h"

namespace aemc::plant_sdk {

namespace {
// Bound of one Tick() (every loop is bounded in count).
constexpr int kMaxEventsPerPass = 1'000'000;
}  // namespace

// ---------------------------------------------------------------------------------------------
// Inbox

void Inbox::Attach(mqtt::Transport& transport) {
  transport.SetMessageHandler([this](mqtt::Message&& m) {
    Enqueue(Inbound{Inbound::Kind::kMessage, std::move(m), {}, Clock::now()});
  });
  transport.SetConnectionHandler([this](bool connected, const std::string& cause) {
    Enqueue(Inbound{
        connected ? Inbound::Kind::kConnected : Inbound::Kind::kLost, {}, cause, Clock::now()});
  });
}

void Inbox::Enqueue(Inbound&& in) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (queue_.size() >= kMax) {
      ++overflow_;
      return;
    }
    queue_.push_back(std::move(in));
  }
  cv_.notify_all();
}

bool Inbox::Drain(std::deque<Inbound>& out) {
  std::lock_guard<std::mutex> lock(mu_);
  while (!queue_.empty()) {
    out.push_back(std::move(queue_.front()));
    queue_.pop_front();
  }
  return stop_;
}

bool Inbox::WaitUntil(Clock::time_point deadline) {
  std::unique_lock<std::mutex> lock(mu_);
  return cv_.wait_until(lock, deadline, [this] { return stop_ || !queue_.empty(); });
}

void Inbox::RequestStop() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
}

bool Inbox::stop_requested() const {
  std::lock_guard<std::mutex> lock(mu_);
  return stop_;
}

std::uint64_t Inbox::overflow() const {
  std::lock_guard<std::mutex> lock(mu_);
  return overflow_;
}

// ---------------------------------------------------------------------------------------------
// PlantCore

PlantCore::PlantCore(const CoreConfig& config, loop::PlantModel* model, mqtt::Transport& transport,
                     CoreHooks* hooks, LinkModel* downlink, LinkModel* uplink)
    : config_(config),
      transport_(transport),
      hooks_(hooks != nullptr ? hooks : &no_hooks_),
      downlink_(downlink),
      uplink_(uplink),
      meas_topic_(proto::Topics(config.topic_prefix).meas(config.plant_id)),
      intake_(proto::Topics(config.topic_prefix).cmd(config.plant_id), config.limits),
      station_(config.station, model),
      limiter_(config.reject_log_interval_s) {
  for (mqtt::PublishResult r : {mqtt::PublishResult::kNotConnected,
                                mqtt::PublishResult::kBackpressure, mqtt::PublishResult::kError}) {
    counters_.dropped[mqtt::to_string(r)] = 0;
  }
}

void PlantCore::Receive(Inbound&& in, std::int64_t t_us) {
  arrivals_.push_back(Arrival{std::move(in), t_us});
}

PlantCore::Next PlantCore::NextOf(std::int64_t limit) const {
  Next n;
  auto consider = [&](std::int64_t t, Ev kind) {
    if (t < n.t) n = Next{t, kind};  // strict: ties go to the earlier kind below
  };
  if (!arrivals_.empty()) consider(std::max(arrivals_.front().t_us, last_t_), Ev::kInbound);
  if (!down_q_.empty()) consider(down_q_.top().t_us, Ev::kDown);
  const std::int64_t change = station_.NextEventUs();
  if (change != kNeverUs) consider(std::max(change, last_t_), Ev::kBuffer);
  consider(hooks_->NextSampleUs(), Ev::kSample);
  if (!up_q_.empty()) consider(up_q_.top().t_us, Ev::kUp);
  // Ties go to the other events: AdvanceTo() handles the model's events before them anyway.
  consider(hooks_->NextModelEventUs(std::min(n.t, limit)), Ev::kModel);
  return n;
}

std::int64_t PlantCore::NextEventUs(std::int64_t limit) const { return NextOf(limit).t; }

void PlantCore::Tick(std::int64_t limit) {
  for (int i = 0; i < kMaxEventsPerPass; ++i) {
    const Next n = NextOf(limit);
    if (n.kind == Ev::kNone || n.t > limit) return;
    switch (n.kind) {
      case Ev::kInbound: {
        const Inbound in = std::move(arrivals_.front().in);
        arrivals_.pop_front();
        HandleInbound(in, n.t);
        break;
      }
      case Ev::kDown: {
        const DownItem d = down_q_.top();
        down_q_.pop();
        HandleDown(d);
        break;
      }
      case Ev::kBuffer:
        hooks_->OnDue(n.t, "command buffer change");
        Advance(n.t);
        break;
      case Ev::kSample:
        hooks_->TakeSample(n.t);
        break;
      case Ev::kModel:
        hooks_->AdvanceTo(n.t);
        break;
      case Ev::kUp: {
        const UplinkItem u = up_q_.top();
        up_q_.pop();
        HandleUp(u);
        break;
      }
      case Ev::kNone:
        return;
    }
    last_t_ = std::max(last_t_, n.t);
  }
  spdlog::error("{}more than {} events due at once: the loop cannot keep up", config_.log_prefix,
                kMaxEventsPerPass);
}

void PlantCore::Advance(std::int64_t t_us) {
  hooks_->AdvanceTo(t_us);  // a continuous model's events before t_us first
  station_.Advance(t_us);
  hooks_->AfterAdvance(t_us);
}

loop::Measurement PlantCore::Sample(std::int64_t t_us, const control::VecY& y, int ch,
                                    std::optional<std::uint64_t> ticks) {
  const loop::Measurement m =
      ticks ? station_.SampleTicks(t_us, *ticks, y, ch) : station_.Sample(t_us, y, ch);
  UplinkItem u{t_us, 0, m.seq, 0, t_us, ch, proto::encode(proto::ToWire(m))};
  if (uplink_ == nullptr) {
    u.order = order_++;
    HandleUp(u);
    return m;
  }
  const std::vector<std::int64_t> d = uplink_->Submit(t_us, m.seq, ch);
  for (std::size_t i = 0; i < d.size(); ++i) {
    UplinkItem c = u;
    c.t_us = d[i];
    c.order = order_++;
    c.copy = static_cast<int>(i);
    up_q_.push(std::move(c));
  }
  return m;
}

void PlantCore::HandleInbound(const Inbound& in, std::int64_t t) {
  switch (in.kind) {
    case Inbound::Kind::kConnected:
      ++counters_.connects;
      link_up_ = true;
      server_heard_ = false;
      flush_at_ = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                     std::chrono::duration<double>(config_.offline_flush_wait_s));
      spdlog::info("{}connected to {} ({}); status online", config_.log_prefix, config_.broker_uri,
                   in.cause);
      if (config_.offline_flush_wait_s <= 0.0) FlushOffline();
      return;
    case Inbound::Kind::kLost:
      // A lost connection, or a failed attempt (the transport reports the first of an outage,
      // then changes of cause and every 10 s).
      if (link_up_) ++counters_.connection_losses;
      link_up_ = false;
      spdlog::warn("{}broker connection lost or refused: {}; {}", config_.log_prefix, in.cause,
                   config_.offline_buffer > 0
                       ? fmt::format("measurements are kept (up to {}) until the transport "
                                     "reconnects",
                                     config_.offline_buffer)
                       : std::string("measurements are dropped (not_connected) until the "
                                     "transport reconnects"));
      return;
    case Inbound::Kind::kMessage:
      break;
  }
  if (in.message.topic == intake_.topic() || !hooks_->OnOtherMessage(in.message, t)) {
    HandleCommand(in.message, t);
  }
}

void PlantCore::HandleCommand(const mqtt::Message& msg, std::int64_t t) {
  if (!server_heard_ && !msg.retained && msg.topic == intake_.topic()) {
    server_heard_ = true;  // its subscriptions are in place again (one connection, in order)
    if (!offline_.empty()) FlushOffline();
  }
  const CommandIntake::Verdict v = intake_.Take(msg);
  if (!v.command) {
    std::uint64_t suppressed = 0;
    if (limiter_.Allow("reject_" + v.reason, Clock::now(), &suppressed)) {
      spdlog::warn("{}command rejected ({}): {}{}", config_.log_prefix, v.reason, v.detail,
                   RateLimiter::Suffix(suppressed));
    }
    return;
  }
  if (downlink_ == nullptr) {
    HandleDown(DownItem{t, order_++, *v.command});
    return;
  }
  const std::vector<std::int64_t> d = downlink_->Submit(t, v.command->seq, 0);
  for (std::int64_t at : d) down_q_.push(DownItem{at, order_++, *v.command});
}

void PlantCore::HandleDown(const DownItem& d) {
  hooks_->OnDue(d.t_us, "command delivery");
  hooks_->AdvanceTo(d.t_us);
  const plant::SubmitResult res = station_.OnCommand(d.cmd, d.t_us);
  hooks_->OnCommandDelivered(d.cmd, d.t_us, res);
  std::uint64_t suppressed = 0;
  if (res != plant::SubmitResult::kAccepted &&
      limiter_.Allow(std::string("buffer_") + plant::to_string(res), Clock::now(), &suppressed)) {
    spdlog::info(
        "{}command seq {} {} by the command buffer (apply_at {} us, valid {} us, "
        "arrived {} us){}",
        config_.log_prefix, d.cmd.seq, plant::to_string(res), d.cmd.apply_at_us, d.cmd.valid_us,
        station_.PlantClock(d.t_us), RateLimiter::Suffix(suppressed));
  }
  Advance(d.t_us);
}

void PlantCore::HandleUp(const UplinkItem& u) {
  hooks_->OnDue(u.t_us, "measurement publish");
  hooks_->OnUplinkDelivered(u);
  // Kept ones first, so that the server gets the samples in stamp order.
  if (!offline_.empty() && (server_heard_ || Clock::now() >= flush_at_)) FlushOffline();
  if (offline_.empty() && PublishUp(u, false) != UpResult::kKeep) return;
  if (offline_.size() >= config_.offline_buffer) {
    hooks_->OnKeptDropped(offline_.front());
    ++counters_.dropped["not_connected"];
    offline_.pop_front();
  }
  if (offline_.empty()) {
    spdlog::info("{}keeping measurements while disconnected (up to {}), from seq {}",
                 config_.log_prefix, config_.offline_buffer, u.seq);
  }
  hooks_->OnKept(u);
  offline_.push_back(u);
}

void PlantCore::MaybeFlush() {
  if (!offline_.empty() && link_up_ && (server_heard_ || Clock::now() >= flush_at_)) {
    FlushOffline();
  }
}

void PlantCore::FlushOffline() {
  std::size_t sent = 0;
  while (!offline_.empty() && transport_.connected()) {
    const UpResult r = PublishUp(offline_.front(), true);
    if (r == UpResult::kKeep) break;
    if (r == UpResult::kSent) ++sent;
    offline_.pop_front();
  }
  if (sent > 0) {
    spdlog::info(
        "{}published {} measurement(s) kept while disconnected{}", config_.log_prefix, sent,
        offline_.empty() ? std::string() : fmt::format("; {} still kept", offline_.size()));
  }
}

PlantCore::UpResult PlantCore::PublishUp(const UplinkItem& u, bool from_offline) {
  const mqtt::PublishResult r = transport_.Publish(meas_topic_, u.payload, 0, false);
  if (r == mqtt::PublishResult::kNotConnected && config_.offline_buffer > 0) {
    return UpResult::kKeep;
  }
  hooks_->OnPublished(u, r, from_offline);
  if (r == mqtt::PublishResult::kOk) {
    ++counters_.published;
    if (from_offline) ++counters_.offline_sent;
    return UpResult::kSent;
  }
  ++counters_.dropped[mqtt::to_string(r)];
  std::uint64_t suppressed = 0;
  if (limiter_.Allow(std::string("publish_") + mqtt::to_string(r), Clock::now(), &suppressed)) {
    spdlog::warn("{}measurement seq {} not published: {}{}", config_.log_prefix, u.seq,
                 mqtt::to_string(r), RateLimiter::Suffix(suppressed));
  }
  return UpResult::kDropped;
}

std::deque<UplinkItem> PlantCore::TakeOffline() {
  std::deque<UplinkItem> out;
  out.swap(offline_);
  return out;
}

std::vector<UplinkItem> PlantCore::TakePendingUplink() {
  std::vector<UplinkItem> out;
  while (!up_q_.empty()) {
    out.push_back(up_q_.top());
    up_q_.pop();
  }
  return out;
}

}  // namespace aemc::plant_sdk
