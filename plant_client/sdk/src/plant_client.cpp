// PlantClient: the user's thread does everything; the transport's thread only enqueues.
#include "aemc/plant_sdk/plant_client.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <utility>

#include "aemc/proto/codec.h"
#include "aemc/proto/loop_messages.h"
#include "aemc/proto/topics.h"

#ifndef AEMC_VERSION
#error "AEMC_VERSION must be defined by the build"
#endif

namespace aemc::plant_sdk {

namespace {

constexpr std::int64_t kNever = std::numeric_limits<std::int64_t>::max();
constexpr std::size_t kMaxInbox = 10'000;
// While kept measurements wait for the flush, the loop looks again this often.
constexpr auto kFlushRetry = std::chrono::milliseconds(10);

const PlantClientConfig& Checked(const PlantClientConfig& c) {
  c.Validate();
  return c;
}

proto::Limits LimitsOf(const PlantClientConfig& c) {
  proto::Limits l;
  l.ny = c.ny;
  l.nu = c.command_buffer.nu;
  l.max_horizon = std::max<std::size_t>(1, c.command_buffer.max_horizon);
  return l;
}

loop::StationConfig StationOf(const PlantClientConfig& c) {
  loop::StationConfig s;
  s.buffer = c.command_buffer;
  s.clock_offset_us = c.plant_clock_offset_us;
  return s;
}

std::string StatusVersion() { return std::string("aemc-plant-sdk/") + AEMC_VERSION; }

}  // namespace

const char* Version() noexcept { return AEMC_VERSION; }

nlohmann::json ClientCounters::ToJson() const {
  nlohmann::json j;
  j["samples"] = samples;
  j["published"] = published;
  j["offline_sent"] = offline_sent;
  j["kept_offline"] = kept_offline;
  j["dropped"] = dropped;
  j["commands"] = {{"received", commands.received},
                   {"decoded", commands.decoded},
                   {"rejected_total", commands.rejected_total},
                   {"rejected", commands.rejected}};
  j["buffer"] = {{"accepted", buffer.accepted},
                 {"stale", buffer.stale},
                 {"invalid", buffer.invalid},
                 {"expired", buffer.expired},
                 {"superseded", buffer.superseded},
                 {"overflow", buffer.overflow},
                 {"late_applied", buffer.late_applied},
                 {"fallbacks", buffer.fallbacks},
                 {"horizon_steps_used", buffer.horizon_steps_used},
                 {"horizon_ends", buffer.horizon_ends}};
  j["actuator_writes"] = actuator_writes;
  j["connects"] = connects;
  j["connection_losses"] = connection_losses;
  j["inbox_overflow"] = inbox_overflow;
  j["periods"] = periods;
  j["overruns"] = overruns;
  j["skipped"] = skipped;
  return j;
}

void PlantClient::Actuators::SetInput(const std::vector<double>& u) {
  ++c_->counters_.actuator_writes;
  if (c_->write_) c_->write_(u);
}

PlantClient::PlantClient(const PlantClientConfig& config, WriteActuators write_actuators,
                         mqtt::Transport* transport)
    : config_(Checked(config)),
      write_(std::move(write_actuators)),
      transport_(transport),
      meas_topic_(proto::Topics(config.topic_prefix).meas(config.plant_id)),
      offline_status_(StatusMessage(config.topic_prefix, config.plant_id,
                                    proto::Status::State::kOffline, StatusVersion())),
      intake_(proto::Topics(config.topic_prefix).cmd(config.plant_id), LimitsOf(config)),
      station_(StationOf(config), &actuators_),
      limiter_(config.reject_log_interval_s),
      epoch_(Clock::now()) {
  if (transport_ == nullptr) {
    owned_ = mqtt::MakePahoTransport(MakeClientOptions(config_.broker, offline_status_));
    transport_ = owned_.get();
  }
  for (mqtt::PublishResult r : {mqtt::PublishResult::kNotConnected,
                                mqtt::PublishResult::kBackpressure, mqtt::PublishResult::kError}) {
    counters_.dropped[mqtt::to_string(r)] = 0;
  }
  counters_.dropped["non_finite_reading"] = 0;
}

PlantClient::~PlantClient() { Stop(); }

void PlantClient::Start() {
  if (started_) throw std::logic_error("PlantClient::Start: called twice");
  started_ = true;
  transport_->SetMessageHandler([this](mqtt::Message&& m) {
    Enqueue(Inbound{Inbound::Kind::kMessage, std::move(m), {}, Clock::now()});
  });
  transport_->SetConnectionHandler([this](bool connected, const std::string& cause) {
    Enqueue(Inbound{
        connected ? Inbound::Kind::kConnected : Inbound::Kind::kLost, {}, cause, Clock::now()});
  });
  transport_->Subscribe(intake_.topic(), 0);
  transport_->SetOnlineMessage(StatusMessage(config_.topic_prefix, config_.plant_id,
                                             proto::Status::State::kOnline, StatusVersion()));
  station_.Advance(HostUs(Clock::now()));  // the safe command, written once
  transport_->Start();
}

bool PlantClient::WaitConnected(std::chrono::milliseconds timeout) {
  return transport_->WaitConnected(timeout);
}

void PlantClient::Enqueue(Inbound&& in) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (inbox_.size() >= kMaxInbox) {
      ++inbox_overflow_;
      return;
    }
    inbox_.push_back(std::move(in));
  }
  cv_.notify_all();
}

std::int64_t PlantClient::HostUs(Clock::time_point t) const {
  return std::max<std::int64_t>(
      0, std::chrono::duration_cast<std::chrono::microseconds>(t - epoch_).count());
}

std::int64_t PlantClient::NowUs() const { return station_.PlantClock(HostUs(Clock::now())); }

std::int64_t PlantClient::NextChangeUs() const {
  const std::int64_t t = station_.NextEventUs();
  return t == kNever ? kNever : station_.PlantClock(t);
}

void PlantClient::Handle(const Inbound& in) {
  switch (in.kind) {
    case Inbound::Kind::kConnected:
      ++counters_.connects;
      link_up_ = true;
      server_heard_ = false;
      flush_at_ = in.at + std::chrono::duration_cast<Clock::duration>(
                              std::chrono::duration<double>(config_.broker.offline_flush_wait_s));
      spdlog::info("plant {}: connected to {} ({}); status online", config_.plant_id,
                   config_.broker.uri, in.cause);
      return;
    case Inbound::Kind::kLost:
      if (link_up_) ++counters_.connection_losses;
      link_up_ = false;
      spdlog::warn("plant {}: broker connection lost or refused: {}; measurements are {}",
                   config_.plant_id, in.cause,
                   config_.broker.offline_buffer > 0 ? "kept until it is back" : "dropped");
      return;
    case Inbound::Kind::kMessage:
      break;
  }
  const mqtt::Message& m = in.message;
  if (!m.retained && m.topic == intake_.topic()) server_heard_ = true;
  const CommandIntake::Verdict v = intake_.Take(m);
  std::uint64_t suppressed = 0;
  if (!v.command) {
    if (limiter_.Allow("reject_" + v.reason, Clock::now(), &suppressed)) {
      spdlog::warn("plant {}: command rejected ({}): {}{}", config_.plant_id, v.reason, v.detail,
                   RateLimiter::Suffix(suppressed));
    }
    return;
  }
  const plant::SubmitResult r = station_.OnCommand(*v.command, HostUs(in.at));
  if (r != plant::SubmitResult::kAccepted &&
      limiter_.Allow(std::string("buffer_") + plant::to_string(r), Clock::now(), &suppressed)) {
    spdlog::info(
        "plant {}: command seq {} {} by the command buffer (apply_at {} us, valid {} us)"
        "{}",
        config_.plant_id, v.command->seq, plant::to_string(r), v.command->apply_at_us,
        v.command->valid_us, RateLimiter::Suffix(suppressed));
  }
}

void PlantClient::Poll() {
  std::deque<Inbound> batch;
  {
    std::lock_guard<std::mutex> lock(mu_);
    batch.swap(inbox_);
  }
  for (const Inbound& in : batch) Handle(in);
  const Clock::time_point now = Clock::now();
  station_.Advance(HostUs(now));
  if (!offline_.empty() && link_up_ && (server_heard_ || now >= flush_at_)) FlushOffline();
}

std::optional<loop::Measurement> PlantClient::Publish(const Reading& reading) {
  if (reading.y.size() != config_.ny) {
    throw std::invalid_argument("PlantClient::Publish: reading.y has " +
                                std::to_string(reading.y.size()) + " values, ny is " +
                                std::to_string(config_.ny));
  }
  Poll();
  ++counters_.samples;
  if (!std::all_of(reading.y.begin(), reading.y.end(), [](double x) { return std::isfinite(x); })) {
    ++counters_.dropped["non_finite_reading"];
    std::uint64_t suppressed = 0;
    if (limiter_.Allow("non_finite_reading", Clock::now(), &suppressed)) {
      spdlog::warn("plant {}: a reading with a non-finite value was not published{}",
                   config_.plant_id, RateLimiter::Suffix(suppressed));
    }
    return std::nullopt;
  }
  control::VecY y(static_cast<Eigen::Index>(config_.ny));
  for (std::size_t i = 0; i < config_.ny; ++i) y(static_cast<Eigen::Index>(i)) = reading.y[i];
  const std::int64_t t = HostUs(Clock::now());
  const loop::Measurement m =
      reading.ticks ? station_.SampleTicks(t, *reading.ticks, y) : station_.Sample(t, y);
  if (sample_hook_) sample_hook_(m);
  SendOrKeep(proto::encode(proto::ToWire(m)));
  return m;
}

bool PlantClient::SendOrKeep(std::string&& payload) {
  if (offline_.empty()) {
    const mqtt::PublishResult r = transport_->Publish(meas_topic_, payload, 0, false);
    if (r == mqtt::PublishResult::kOk) {
      ++counters_.published;
      return true;
    }
    if (r != mqtt::PublishResult::kNotConnected || config_.broker.offline_buffer == 0) {
      ++counters_.dropped[mqtt::to_string(r)];
      std::uint64_t suppressed = 0;
      if (limiter_.Allow(std::string("publish_") + mqtt::to_string(r), Clock::now(), &suppressed)) {
        spdlog::warn("plant {}: measurement not published: {}{}", config_.plant_id,
                     mqtt::to_string(r), RateLimiter::Suffix(suppressed));
      }
      return false;
    }
  }
  // Kept, behind any kept before it (the server wants them in stamp order).
  if (offline_.size() >= config_.broker.offline_buffer) {
    offline_.pop_front();
    ++counters_.dropped["not_connected"];
  }
  offline_.push_back(std::move(payload));
  return false;
}

void PlantClient::FlushOffline() {
  while (!offline_.empty()) {
    const mqtt::PublishResult r = transport_->Publish(meas_topic_, offline_.front(), 0, false);
    if (r == mqtt::PublishResult::kNotConnected) return;
    if (r == mqtt::PublishResult::kOk) {
      ++counters_.published;
      ++counters_.offline_sent;
    } else {
      ++counters_.dropped[mqtt::to_string(r)];
    }
    offline_.pop_front();
  }
}

bool PlantClient::WaitForInput(Clock::time_point deadline) {
  std::unique_lock<std::mutex> lock(mu_);
  return cv_.wait_until(lock, deadline, [this] { return stop_requested_ || !inbox_.empty(); });
}

void PlantClient::Run(const ReadSensors& read_sensors, double duration_s) {
  if (!started_) Start();
  Pacer pacer(std::chrono::microseconds(config_.period_us),
              std::chrono::microseconds(config_.overrun_tolerance_us), Clock::now());
  const Clock::time_point end = duration_s > 0
                                    ? Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                                         std::chrono::duration<double>(duration_s))
                                    : Clock::time_point::max();
  while (true) {
    Poll();
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (stop_requested_) break;
    }
    const Clock::time_point now = Clock::now();
    if (now >= end) break;
    if (pacer.Due(now)) {
      Publish(read_sensors());
      pacer.Done(now);
      continue;
    }
    Clock::time_point deadline = std::min(pacer.next(), end);
    const std::int64_t change = station_.NextEventUs();
    if (change != kNever) deadline = std::min(deadline, epoch_ + std::chrono::microseconds(change));
    if (!offline_.empty() && link_up_) deadline = std::min(deadline, now + kFlushRetry);
    WaitForInput(deadline);
  }
  counters_.periods += pacer.periods();
  counters_.overruns += pacer.overruns();
  counters_.skipped += pacer.skipped();
}

void PlantClient::RequestStop() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_requested_ = true;
  }
  cv_.notify_all();
}

void PlantClient::Stop() {
  if (!started_ || stopped_) return;
  stopped_ = true;
  transport_->Stop(offline_status_, std::chrono::milliseconds(2000));
}

ClientCounters PlantClient::counters() const {
  ClientCounters c = counters_;
  c.kept_offline = offline_.size();
  c.commands.received = intake_.received();
  c.commands.decoded = intake_.decoded();
  c.commands.rejected_total = intake_.rejected_total();
  c.commands.rejected = intake_.rejected();
  c.buffer = station_.counters();
  {
    std::lock_guard<std::mutex> lock(mu_);
    c.inbox_overflow = inbox_overflow_;
  }
  return c;
}

}  // namespace aemc::plant_sdk
