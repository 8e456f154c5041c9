// The real-time paced plant client: a simulated plant, impairment links, traces and a summary
// as a layer over the plant SDK's time-driven core (plant_sdk::PlantCore), paced on the steady
// clock, talking protocol v1 over a Transport.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <ostream>
#include <string>

#include "aemc/mqtt/transport.h"
#include "aemc/plant_app/config.h"
#include "aemc/plant_app/summary.h"

namespace aemc::plant_app {

struct RunOptions {
  /// Base name of the trace files (<base>, <base>.uplink.csv, <base>.downlink.csv,
  /// <base>.publish.csv); empty = no trace (and the links keep none).
  std::string trace_csv;
  /// Live one-line status, '\r'-refreshed, written here when not null.
  std::ostream* console = nullptr;
  /// Called on the loop thread for every sample, after it was handled (tests and tools).
  std::function<void(const SampleRecord&)> on_sample;
};

/// One aemc-plant run.
///
/// Plant time t (us, from 0 at the start) runs with the steady clock: t = (now - start) * pace.
/// The loop sleeps until the wall time of the next event (sample or encoder edge, command
/// buffer change, uplink or downlink delivery, console refresh), handles every event due in
/// time order at its scheduled plant time, and records how late it was handled: later than
/// pacing.overrun_tolerance_us is an overrun, counted and logged. The plant clock (stamps,
/// apply times, echoes) is plant time + plant_clock_offset_us.
///
/// The events are scheduled by plant_sdk::PlantCore on plant time: the plant's samples and
/// encoder edges are its hooks, the Links its LinkModels in each direction.
/// The transport's handlers only enqueue (with the receive time); the core decodes commands
/// with the plant's Limits, rejects bad ones with a per-reason counter and a rate-limited log
/// line, passes good ones through the downlink Link and submits them to the CommandBuffer at
/// their delivery time. Samples go through the uplink Link and are published (QoS 0) at their
/// delivery times.
class PlantApp {
 public:
  /// @throws std::invalid_argument if the config is invalid or a trace file cannot be written.
  PlantApp(const PlantAppConfig& config, mqtt::Transport& transport, RunOptions options = {});
  ~PlantApp();
  PlantApp(const PlantApp&) = delete;
  PlantApp& operator=(const PlantApp&) = delete;

  /// Sets up the transport (handlers, subscriptions, online status), starts it, waits up to
  /// broker.connect_wait_s for the connection, runs until duration_s of plant time or
  /// RequestStop(), then stops the transport with the retained `offline` status, closes the
  /// traces and returns the summary. Call once.
  Summary Run();

  /// Ends Run() at the next loop iteration. Thread-safe (not async-signal-safe).
  void RequestStop();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace aemc::plant_app
