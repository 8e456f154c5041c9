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

namespace {

CoreConfig CoreOf(const PlantClientConfig& c) {
  CoreConfig k;
  k.plant_id = c.plant_id;
  k.topic_prefix = c.topic_prefix;
  k.limits = LimitsOf(c);
  k.station = StationOf(c);
  k.offline_buffer = c.broker.offline_buffer;
  k.offline_flush_wait_s = c.broker.offline_flush_wait_s;
  k.broker_uri = c.broker.uri;
  k.reject_log_interval_s = c.reject_log_interval_s;
  k.log_prefix = "plant " + c.plant_id + ": ";
  return k;
}

}  // namespace

PlantClient::PlantClient(const PlantClientConfig& config, WriteActuators write_actuators,
                         mqtt::Transport* transport)
    : config_(Checked(config)),
      write_(std::move(write_actuators)),
      transport_(transport),
      offline_status_(StatusMessage(config.topic_prefix, config.plant_id,
                                    proto::Status::State::kOffline, StatusVersion())),
      epoch_(Clock::now()) {
  if (transport_ == nullptr) {
    owned_ = mqtt::MakePahoTransport(MakeClientOptions(config_.broker, offline_status_));
    transport_ = owned_.get();
  }
  core_.emplace(CoreOf(config_), &actuators_, *transport_);
  counters_.dropped["non_finite_reading"] = 0;
}

PlantClient::~PlantClient() { Stop(); }

void PlantClient::Start() {
  if (started_) throw std::logic_error("PlantClient::Start: called twice");
  started_ = true;
  inbox_.Attach(*transport_);
  transport_->Subscribe(core_->intake().topic(), 0);
  transport_->SetOnlineMessage(StatusMessage(config_.topic_prefix, config_.plant_id,
                                             proto::Status::State::kOnline, StatusVersion()));
  core_->Advance(HostUs(Clock::now()));  // the safe command, written once
  transport_->Start();
}

bool PlantClient::WaitConnected(std::chrono::milliseconds timeout) {
  return transport_->WaitConnected(timeout);
}

std::int64_t PlantClient::HostUs(Clock::time_point t) const {
  return std::max<std::int64_t>(
      0, std::chrono::duration_cast<std::chrono::microseconds>(t - epoch_).count());
}

std::int64_t PlantClient::NowUs() const {
  return core_->station().PlantClock(HostUs(Clock::now()));
}

std::int64_t PlantClient::NextChangeUs() const {
  const std::int64_t t = core_->station().NextEventUs();
  return t == kNever ? kNever : core_->station().PlantClock(t);
}

void PlantClient::Poll() {
  inbox_.Drain(arrived_);
  for (Inbound& in : arrived_) {
    const std::int64_t t = HostUs(in.at);
    core_->Receive(std::move(in), t);
  }
  arrived_.clear();
  const std::int64_t now = HostUs(Clock::now());
  core_->Tick(now);  // the arrivals and the changes of the value in force, in time order
  core_->Advance(now);
  core_->MaybeFlush();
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
    if (core_->limiter().Allow("non_finite_reading", Clock::now(), &suppressed)) {
      spdlog::warn("plant {}: a reading with a non-finite value was not published{}",
                   config_.plant_id, RateLimiter::Suffix(suppressed));
    }
    return std::nullopt;
  }
  control::VecY y(static_cast<Eigen::Index>(config_.ny));
  for (std::size_t i = 0; i < config_.ny; ++i) y(static_cast<Eigen::Index>(i)) = reading.y[i];
  const loop::Measurement m = core_->Sample(HostUs(Clock::now()), y, 0, reading.ticks);
  if (sample_hook_) sample_hook_(m);
  return m;
}

bool PlantClient::WaitForInput(Clock::time_point deadline) { return inbox_.WaitUntil(deadline); }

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
    if (inbox_.stop_requested()) break;
    const Clock::time_point now = Clock::now();
    if (now >= end) break;
    if (pacer.Due(now)) {
      Publish(read_sensors());
      pacer.Done(now);
      continue;
    }
    Clock::time_point deadline = std::min(pacer.next(), end);
    const std::int64_t change = core_->station().NextEventUs();
    if (change != kNever) deadline = std::min(deadline, epoch_ + std::chrono::microseconds(change));
    if (!core_->offline().empty() && core_->link_up()) {
      deadline = std::min(deadline, now + kFlushRetry);
    }
    WaitForInput(deadline);
  }
  counters_.periods += pacer.periods();
  counters_.overruns += pacer.overruns();
  counters_.skipped += pacer.skipped();
}

void PlantClient::RequestStop() { inbox_.RequestStop(); }

void PlantClient::Stop() {
  if (!started_ || stopped_) return;
  stopped_ = true;
  transport_->Stop(offline_status_, std::chrono::milliseconds(2000));
}

ClientCounters PlantClient::counters() const {
  ClientCounters c = counters_;
  const CoreCounters& k = core_->counters();
  c.published = k.published;
  c.offline_sent = k.offline_sent;
  c.kept_offline = core_->offline().size();
  for (const auto& [reason, n] : k.dropped) c.dropped[reason] += n;
  c.connects = k.connects;
  c.connection_losses = k.connection_losses;
  const CommandIntake& in = core_->intake();
  c.commands.received = in.received();
  c.commands.decoded = in.decoded();
  c.commands.rejected_total = in.rejected_total();
  c.commands.rejected = in.rejected();
  c.buffer = core_->station().counters();
  c.inbox_overflow = inbox_.overflow();
  return c;
}

}  // namespace aemc::plant_sdk
