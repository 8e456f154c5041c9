// What aemc-server exposes to Prometheus: per-plant histograms updated on the worker's hot
// path (lock-free, no allocation), and the scrape-time rendering of every metric in the
// Prometheus text format. Counters are not kept twice: /metrics reads the same PlantCounters
// and transport counters the counters topic publishes.
#pragma once

#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <string>

namespace aemc::server {

class Server;

/// A histogram with fixed bucket bounds [s] and relaxed atomic counts: Observe() is wait-free
/// and allocates nothing, so the worker thread updates it per measurement; a scrape reads it
/// from another thread (each count is exact; a scrape racing an Observe may see the bucket
/// before the sum, which the next scrape corrects).
class AtomicHistogram {
 public:
  static constexpr std::size_t kMaxBounds = 16;
  /// `bounds`: ascending upper bounds (at most kMaxBounds; the +Inf bucket is implicit).
  AtomicHistogram(const double* bounds, std::size_t n) noexcept;

  void Observe(double value) noexcept;

  struct Snapshot {
    std::array<std::uint64_t, kMaxBounds + 1> cumulative{};  ///< <= bounds[i]; [n] = count
    double sum = 0.0;
    std::uint64_t count = 0;
  };
  Snapshot Read() const noexcept;
  std::size_t size() const { return n_; }
  double bound(std::size_t i) const { return bounds_[i]; }

 private:
  std::array<double, kMaxBounds> bounds_{};
  std::size_t n_ = 0;
  std::array<std::atomic<std::uint64_t>, kMaxBounds + 1> buckets_{};  // non-cumulative
  std::atomic<std::int64_t> sum_ns_{0};  // sum in ns: an integer add, no CAS loop on a double
};

/// A plant's histograms (all in seconds).
struct PlantHistograms {
  PlantHistograms() noexcept;
  /// Arrival - stamp of an accepted sample, less the least of the last 64 (stamp mode only):
  /// the age a sample gained on its way beyond the fastest recent one (the clocks are not
  /// synchronised, so the constant part of the one-way delay is not observable).
  AtomicHistogram measurement_age;
  /// From a measurement's arrival (periodic mode: the tick's start) to its command handed to
  /// the transport.
  AtomicHistogram control_step;
  /// Plant time a command was computed to take effect at, less the stamp of the sample it
  /// answers.
  AtomicHistogram command_lead;
  /// T_i: plant-clock interval between consecutive accepted samples.
  AtomicHistogram interval;
};

/// Where a plant's loop stands, as /metrics reports it (aemc_plant_fallback_state).
enum class FallbackState : std::uint8_t {
  kScheduled,    ///< commands carry an apply time from the learned delay
  kOnArrival,    ///< no delay learned (or it is in doubt): commands apply on arrival
  kSafeCommand,  ///< the newest sample echoes no command: the plant is on its safe command
  kSilent,       ///< no sample accepted within the command validity (or none yet)
  kCount
};
const char* to_string(FallbackState s) noexcept;

/// The whole /metrics page of `server` at steady time now_us (Prometheus text format 0.0.4).
std::string RenderMetrics(const Server& server, std::int64_t now_us);

}  // namespace aemc::server
