// The /metrics page: lock-free histograms, and the families built at scrape time from the
// same counters the counters topic publishes, serialised by prometheus-cpp.
#include "aemc/server/metrics.h"

#include <prometheus/metric_family.h>
#include <prometheus/text_serializer.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <map>
#include <utility>
#include <vector>

#include "aemc/server/server.h"
#include "aemc/server/session.h"
#include "aemc/server/version.h"

namespace aemc::server {

AtomicHistogram::AtomicHistogram(const double* bounds, std::size_t n) noexcept
    : n_(std::min(n, kMaxBounds)) {
  for (std::size_t i = 0; i < n_; ++i) bounds_[i] = bounds[i];
}

void AtomicHistogram::Observe(double value) noexcept {
  if (!std::isfinite(value)) return;
  // Linear search: at most 16 bounds, cheaper than the branch mispredictions of a bisection.
  std::size_t i = 0;
  while (i < n_ && value > bounds_[i]) ++i;
  buckets_[i].fetch_add(1, std::memory_order_relaxed);
  sum_ns_.fetch_add(static_cast<std::int64_t>(std::llround(value * 1e9)),
                    std::memory_order_relaxed);
}

AtomicHistogram::Snapshot AtomicHistogram::Read() const noexcept {
  Snapshot s;
  std::uint64_t acc = 0;
  for (std::size_t i = 0; i <= n_; ++i) {
    acc += buckets_[i].load(std::memory_order_relaxed);
    s.cumulative[i] = acc;
  }
  s.count = acc;
  s.sum = static_cast<double>(sum_ns_.load(std::memory_order_relaxed)) * 1e-9;
  return s;
}

namespace {

// Bucket bounds [s], chosen around what the loops run at: tens of ms sample intervals and
// delays, control steps of tens of microseconds.
constexpr double kAgeBounds[] = {0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05,
                                 0.1,    0.2,   0.5,   1.0,   2.0,  5.0};
constexpr double kStepBounds[] = {1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4,
                                  1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 0.1};
constexpr double kLeadBounds[] = {0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0};
constexpr double kIntervalBounds[] = {0.001, 0.002, 0.005, 0.01, 0.02, 0.03, 0.04, 0.05,
                                      0.06,  0.08,  0.1,   0.15, 0.2,  0.5,  1.0};

static_assert(std::size(kAgeBounds) <= AtomicHistogram::kMaxBounds &&
                  std::size(kStepBounds) <= AtomicHistogram::kMaxBounds &&
                  std::size(kLeadBounds) <= AtomicHistogram::kMaxBounds &&
                  std::size(kIntervalBounds) <= AtomicHistogram::kMaxBounds,
              "too many buckets");

}  // namespace

PlantHistograms::PlantHistograms() noexcept
    : measurement_age(kAgeBounds, std::size(kAgeBounds)),
      control_step(kStepBounds, std::size(kStepBounds)),
      command_lead(kLeadBounds, std::size(kLeadBounds)),
      interval(kIntervalBounds, std::size(kIntervalBounds)) {}

const char* to_string(FallbackState s) noexcept {
  switch (s) {
    case FallbackState::kScheduled:
      return "scheduled";
    case FallbackState::kOnArrival:
      return "on_arrival";
    case FallbackState::kSafeCommand:
      return "safe_command";
    case FallbackState::kSilent:
      return "silent";
    case FallbackState::kCount:
      break;
  }
  return "unknown";
}

namespace {

using prometheus::ClientMetric;
using prometheus::MetricFamily;
using prometheus::MetricType;

// Families by name, in the order first added.
class Families {
 public:
  MetricFamily& Get(const std::string& name, const std::string& help, MetricType type) {
    const auto it = index_.find(name);
    if (it != index_.end()) return families_[it->second];
    index_.emplace(name, families_.size());
    families_.push_back(MetricFamily{name, help, type, {}});
    return families_.back();
  }
  void Add(const std::string& name, const std::string& help, MetricType type,
           std::vector<ClientMetric::Label> labels, double value) {
    ClientMetric m;
    m.label = std::move(labels);
    if (type == MetricType::Counter) {
      m.counter.value = value;
    } else {
      m.gauge.value = value;
    }
    Get(name, help, type).metric.push_back(std::move(m));
  }
  void AddHistogram(const std::string& name, const std::string& help,
                    std::vector<ClientMetric::Label> labels, const AtomicHistogram& h) {
    const AtomicHistogram::Snapshot s = h.Read();
    ClientMetric m;
    m.label = std::move(labels);
    for (std::size_t i = 0; i < h.size(); ++i) {
      m.histogram.bucket.push_back({s.cumulative[i], h.bound(i)});
    }
    m.histogram.bucket.push_back({s.count, std::numeric_limits<double>::infinity()});
    m.histogram.sample_count = s.count;
    m.histogram.sample_sum = s.sum;
    Get(name, help, MetricType::Histogram).metric.push_back(std::move(m));
  }
  const std::vector<MetricFamily>& all() const { return families_; }

 private:
  std::vector<MetricFamily> families_;
  std::map<std::string, std::size_t> index_;
};

// Where a plant counter goes: family, help and the extra label (name empty: none).
struct CounterSpec {
  std::string family;
  const char* help = "";
  const char* label = "";
  std::string value;
};

CounterSpec Plain(const char* family, const char* help) {
  CounterSpec s;
  s.family = family;
  s.help = help;
  return s;
}

bool StartsWith(const char* s, const char* prefix, const char** rest) {
  const std::size_t n = std::strlen(prefix);
  if (std::strncmp(s, prefix, n) != 0) return false;
  *rest = s + n;
  return true;
}

CounterSpec SpecOf(Counter c) {
  const char* name = Name(c);
  const char* rest = nullptr;
  static const char* const kMeasHelp =
      "Measurements by result: processed, or the reason they were rejected";
  if (c == Counter::kProcessed)
    return {"aemc_measurements_total", kMeasHelp, "result", "processed"};
  if (StartsWith(name, "rejected_", &rest)) {
    return {"aemc_measurements_total", kMeasHelp, "result", rest};
  }
  if (c == Counter::kTooOld) return {"aemc_measurements_total", kMeasHelp, "result", "too_old"};
  if (c == Counter::kDuplicates) {
    return {"aemc_measurements_total", kMeasHelp, "result", "duplicate_seq"};
  }
  if (StartsWith(name, "checkpoints_refused_", &rest)) {
    return {"aemc_checkpoints_refused_total",
            "Session checkpoints the loop refused (state untouched), by reason", "reason", rest};
  }
  if (StartsWith(name, "echo_refused_", &rest)) {
    return {"aemc_echoes_refused_total",
            "Echoes the plausibility gate refused (the measurement was used), by reason", "reason",
            rest};
  }
  switch (c) {
    case Counter::kReceived:
      return Plain("aemc_measurements_received_total", "Messages on the plant's meas topic");
    case Counter::kLateReplayed:
      return Plain("aemc_measurements_late_replayed_total",
                   "Measurements accepted out of order (history replayed)");
    case Counter::kResyncs:
      return Plain("aemc_plant_restarts_total",
                   "Plant restarts detected (seq window or controller "
                   "re-initialised)");
    case Counter::kCommandsSent:
      return Plain("aemc_commands_sent_total", "Commands handed to the broker connection");
    case Counter::kPublishFailed:
      return Plain("aemc_publish_failures_total",
                   "Commands and states of the plant the broker connection refused");
    case Counter::kTargetsReceived:
      return Plain("aemc_targets_received_total", "Messages on the plant's target topic");
    case Counter::kTargetsApplied:
      return Plain("aemc_targets_applied_total", "Targets applied to the reference");
    case Counter::kTargetsRejected:
      return Plain("aemc_targets_rejected_total", "Target messages refused");
    case Counter::kCommandsNotApplied:
      return Plain("aemc_commands_not_applied_total",
                   "Scheduled commands found overdue (the delay re-learned from probes)");
    case Counter::kClockSteps:
      return Plain("aemc_plant_clock_steps_total", "Forward plant clock steps absorbed");
    case Counter::kCheckpointsPublished:
      return Plain("aemc_checkpoints_published_total", "Session checkpoints handed to the broker");
    case Counter::kCheckpointsRestored:
      return Plain("aemc_checkpoints_restored_total", "Sessions warmed from a checkpoint");
    case Counter::kCheckpointsRejected:
      return Plain("aemc_checkpoints_rejected_total",
                   "Checkpoint payloads the codec refused (state untouched)");
    default:
      break;
  }
  return Plain((std::string("aemc_") + name + "_total").c_str(), "aemc plant counter");
}

// A per-channel counter "ch<i>_<counter>" (PlantSession::ForEachChannelCounter): the channel's
// share of the plant families, *channel = "<i>". False for a name of another form.
bool ChannelSpecOf(const std::string& name, std::string* channel, CounterSpec* spec) {
  if (name.rfind("ch", 0) != 0) return false;
  std::size_t i = 2;
  while (i < name.size() && name[i] >= '0' && name[i] <= '9') ++i;
  if (i == 2 || i >= name.size() || name[i] != '_') return false;
  *channel = name.substr(2, i - 2);
  const std::string counter = name.substr(i + 1);
  const char* rest = nullptr;
  static const char* const kMeasHelp =
      "Measurements of the sensor channel by result: processed, or the reason the loop or the "
      "controller rejected them";
  if (counter == "processed") {
    *spec = {"aemc_channel_measurements_total", kMeasHelp, "result", "processed"};
  } else if (StartsWith(counter.c_str(), "rejected_", &rest)) {
    *spec = {"aemc_channel_measurements_total", kMeasHelp, "result", rest};
  } else if (counter == "received") {
    *spec = Plain("aemc_channel_measurements_received_total",
                  "Decoded measurements of the sensor channel that reached the loop");
  } else if (counter == "late_replayed") {
    *spec = Plain("aemc_channel_measurements_late_replayed_total",
                  "Measurements of the sensor channel accepted out of order (history replayed)");
  } else {
    *spec = Plain(("aemc_channel_" + counter + "_total").c_str(), "aemc channel counter");
  }
  return true;
}

}  // namespace

std::string RenderMetrics(const Server& server, std::int64_t now_us) {
  Families f;
  f.Add("aemc_build_info", "aemc-server build: its version (value 1)", MetricType::Gauge,
        {{"version", Version()}, {"server_id", server.config().server_id}}, 1.0);
  const Server::Health ready = server.Ready();
  f.Add("aemc_ready", "1 when connected, subscribed to every plant's topics and serving",
        MetricType::Gauge, {}, ready.ok ? 1.0 : 0.0);
  for (std::size_t k = 0; k < server.workers(); ++k) {
    const std::vector<ClientMetric::Label> worker = {{"worker", std::to_string(k)}};
    f.Add("aemc_broker_connected", "1 while the worker's broker connection is up",
          MetricType::Gauge, worker, server.transport(k).connected() ? 1.0 : 0.0);
    f.Add("aemc_broker_subscribed",
          "1 while the worker's connection has every subscription granted", MetricType::Gauge,
          worker, server.transport(k).subscribed() ? 1.0 : 0.0);
  }

  const ServerCounters c = server.counters();
  const auto add = [&](const char* name, const char* help, std::uint64_t v,
                       std::vector<ClientMetric::Label> labels = {}) {
    f.Add(name, help, MetricType::Counter, std::move(labels), static_cast<double>(v));
  };
  add("aemc_unknown_plant_messages_total", "Messages for a plant id not declared", c.unknown_plant);
  add("aemc_unknown_topic_messages_total", "Messages on a topic that is not meas or target",
      c.unknown_topic);
  add("aemc_dropped_stopping_total", "Messages that arrived while shutting down",
      c.dropped_stopping);
  const char* const reloads = "Configuration reloads (SIGHUP) by result: applied or refused";
  add("aemc_config_reloads_total", reloads, c.config_reloads, {{"result", "ok"}});
  add("aemc_config_reloads_total", reloads, c.config_reloads_failed, {{"result", "failed"}});
  const char* const publishes = "Publishes to the broker (all workers) by result";
  add("aemc_broker_publishes_total", publishes, c.transport.published, {{"result", "ok"}});
  add("aemc_broker_publishes_total", publishes, c.transport.publish_not_connected,
      {{"result", "not_connected"}});
  add("aemc_broker_publishes_total", publishes, c.transport.publish_backpressure,
      {{"result", "backpressure"}});
  add("aemc_broker_publishes_total", publishes, c.transport.publish_error, {{"result", "error"}});
  add("aemc_broker_delivery_failures_total",
      "Publishes handed over, then reported failed by the client library",
      c.transport.delivery_failures);
  add("aemc_broker_received_messages_total", "Messages received from the broker",
      c.transport.received);
  add("aemc_broker_connects_total", "Successful broker connects", c.transport.connects);
  add("aemc_broker_connection_losses_total", "Broker connections lost",
      c.transport.connection_losses);
  add("aemc_broker_connect_failures_total", "Failed broker connect attempts",
      c.transport.connect_failures);
  add("aemc_broker_subscribe_failures_total", "Subscriptions the broker refused",
      c.transport.subscribe_failures);
  if (c.cluster.enabled) {
    const ClusterCounters& k = c.cluster;
    const auto gauge = [&](const char* name, const char* help, double v) {
      f.Add(name, help, MetricType::Gauge, {}, v);
    };
    gauge("aemc_cluster_may_publish",
          "1 while this instance's etcd lease cannot have expired (commands may go out)",
          k.may_publish ? 1.0 : 0.0);
    gauge("aemc_cluster_owned_shards", "Shards this instance holds",
          static_cast<double>(k.owned_shards));
    gauge("aemc_cluster_owned_plants", "Declared plants of the shards this instance holds",
          static_cast<double>(k.owned_plants));
    gauge("aemc_cluster_members", "Live instances at the last etcd poll",
          static_cast<double>(k.members));
    add("aemc_cluster_shards_acquired_total", "Shard acquisitions (claimed or adopted)",
        k.acquired);
    add("aemc_cluster_shards_released_total", "Shard releases (any reason)", k.released);
    add("aemc_cluster_commands_withheld_total",
        "Commands not published because the plant's shard was not owned at that moment",
        k.commands_withheld);
    add("aemc_cluster_messages_not_owned_total",
        "Messages for a declared plant whose shard this instance does not hold",
        k.messages_not_owned);
    add("aemc_cluster_epoch_overflow_total",
        "Shard acquisitions whose epoch no command seq can carry", k.epoch_overflow);
    add("aemc_cluster_lease_grants_total", "etcd leases granted", k.lease_grants);
    add("aemc_cluster_lease_grant_failures_total", "Failed etcd lease grants (retried)",
        k.lease_grant_failures);
    add("aemc_cluster_leases_lost_total", "etcd leases found expired or revoked", k.leases_lost);
    add("aemc_cluster_keepalive_failures_total", "Failed lease keep-alives", k.keepalive_failures);
    add("aemc_cluster_poll_failures_total", "Failed etcd polls", k.poll_failures);
    add("aemc_cluster_claim_conflicts_total", "Shard claims another instance won",
        k.claim_conflicts);
    add("aemc_cluster_duplicate_id_total", "Polls that found our member key held by another lease",
        k.duplicate_id);
  }

  server.ForEachPlant(now_us, [&](const PlantSession& s, const PlantGauges& g) {
    const std::vector<ClientMetric::Label> plant = {{"plant", s.id()}};
    for (std::size_t i = 0; i < kCounterCount; ++i) {
      const Counter counter = static_cast<Counter>(i);
      const CounterSpec spec = SpecOf(counter);
      std::vector<ClientMetric::Label> labels = plant;
      if (*spec.label != '\0') labels.push_back({spec.label, spec.value});
      f.Add(spec.family, spec.help, MetricType::Counter, std::move(labels),
            static_cast<double>(s.counters().Get(counter)));
    }
    s.ForEachChannelCounter([&](const std::string& name, std::uint64_t v) {
      std::string channel;
      CounterSpec spec;
      if (!ChannelSpecOf(name, &channel, &spec)) return;
      std::vector<ClientMetric::Label> labels = plant;
      labels.push_back({"channel", channel});
      if (*spec.label != '\0') labels.push_back({spec.label, spec.value});
      f.Add(spec.family, spec.help, MetricType::Counter, std::move(labels), static_cast<double>(v));
    });
    const PlantHistograms& h = s.histograms();
    f.AddHistogram("aemc_measurement_age_seconds",
                   "Arrival - stamp of accepted samples less the least of the last 64 (stamp "
                   "mode): the age gained beyond the fastest recent sample",
                   plant, h.measurement_age);
    f.AddHistogram("aemc_control_step_seconds",
                   "From a measurement's arrival (periodic mode: the tick's start) to its command "
                   "handed to the broker connection",
                   plant, h.control_step);
    f.AddHistogram("aemc_command_lead_seconds",
                   "Plant time a command is computed to take effect at, less the stamp of the "
                   "sample it answers",
                   plant, h.command_lead);
    f.AddHistogram("aemc_sample_interval_seconds",
                   "T_i: plant-clock interval between consecutive accepted samples", plant,
                   h.interval);
    if (g.delay_learned) {
      f.Add("aemc_loop_delay_seconds",
            "Learned loop delay (sample to actuation), the minimum "
            "over the recent echoes",
            MetricType::Gauge, plant, g.loop_delay_s);
    }
    if (g.estimate_known) {
      f.Add("aemc_estimate_reference_error",
            "Estimated output x_hat[0] minus the reference position at the newest stamp (the "
            "plant's output unit)",
            MetricType::Gauge, plant, g.estimate_error);
    }
    for (std::size_t k = 0; k < static_cast<std::size_t>(FallbackState::kCount); ++k) {
      const auto state = static_cast<FallbackState>(k);
      std::vector<ClientMetric::Label> labels = plant;
      labels.push_back({"state", to_string(state)});
      f.Add("aemc_plant_fallback_state",
            "1 for the plant's current state: scheduled, on_arrival (no delay learned), "
            "safe_command (the plant echoes none), silent (no sample within the command "
            "validity)",
            MetricType::Gauge, std::move(labels), g.fallback == state ? 1.0 : 0.0);
    }
  });
  return prometheus::TextSerializer().Serialize(f.all());
}

}  // namespace aemc::server
