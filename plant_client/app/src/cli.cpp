// PlantMain: CLI11 options, config loading and overrides, signals, summary output, exit codes.
#include "aemc/plant_app/cli.h"

#include <signal.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <fstream>
#include <iostream>
#include <memory>

#include "aemc/mqtt/paho_transport.h"
#include "aemc/plant_app/app.h"
#include "aemc/plant_app/config.h"
#include "aemc/plant_sdk/signals.h"

namespace aemc::plant_app {

namespace {

void SetUpLogging(const std::string& level) {
  spdlog::drop("aemc-plant");
  auto logger = spdlog::stderr_color_mt("aemc-plant");
  spdlog::set_default_logger(logger);
  spdlog::set_pattern("[%Y-%m-%d %H:%M:%S.%e] [%^%l%$] %v");
  spdlog::set_level(spdlog::level::from_str(level));
}

bool StartsWith(const std::string& s, const char* p) { return s.rfind(p, 0) == 0; }

}  // namespace

int PlantMain(const std::vector<std::string>& args, std::ostream& out, std::ostream& err) {
  CLI::App app{"aemc-plant: the real-time paced plant client of aemc (protocol v1 over MQTT 5)",
               "aemc-plant"};
  std::string config_file, trace_csv, summary_json, log_level = "info", broker, plant_id, client_id;
  bool no_status = false;
  double duration = -1, pace = -1, up_delay = -1, down_delay = -1, loss = -1, burst = -1,
         burst_length = 4.0, jitter = -1;
  std::uint64_t seed = 0;
  std::vector<std::string> clock_steps;
  app.set_version_flag("--version", std::string("aemc-plant ") + Version());
  app.add_option("--config", config_file,
                 "plant configuration (JSON): config/plant-cil.json, config/plant-rotary.json")
      ->required();
  app.add_option("--broker", broker, "broker URI, overrides broker.uri (tcp://host:port, ...)");
  app.add_option("--plant-id", plant_id, "plant id, overrides plant_id ([A-Za-z0-9_-]{1,64})");
  app.add_option("--client-id", client_id, "MQTT client id, overrides broker.client_id");
  app.add_option("--duration", duration, "plant seconds to run, 0 = until SIGINT/SIGTERM")
      ->check(CLI::Range(0.0, 1e7));
  app.add_option("--pace", pace, "plant time per wall time (1 = real time)")
      ->check(CLI::Range(1e-6, 1000.0));
  auto* seed_opt = app.add_option("--seed", seed, "seed mixed into every random component");
  app.add_option("--uplink-delay", up_delay, "constant uplink delay [s]")
      ->check(CLI::Range(0.0, 1e6));
  app.add_option("--downlink-delay", down_delay, "constant downlink delay [s]")
      ->check(CLI::Range(0.0, 1e6));
  app.add_option("--loss", loss, "Bernoulli loss probability on both links")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--burst-loss", burst,
                 "Gilbert-Elliott mean loss on both links (mean burst --burst-length)")
      ->check(CLI::Range(0.0, 0.95));
  app.add_option("--burst-length", burst_length, "mean loss burst length [packets]")
      ->check(CLI::Range(1.0, 1000.0));
  app.add_option("--jitter", jitter, "uniform jitter [0, J] s on both links")
      ->check(CLI::Range(0.0, 10.0));
  app.add_option("--clock-step", clock_steps,
                 "fault injection, repeatable: T_S:DELTA_S steps the plant clock by DELTA_S "
                 "seconds at plant time T_S (stamps and apply times use the new clock; mass "
                 "plant only)")
      ->take_all();
  app.add_option("--trace-csv", trace_csv,
                 "write the sample trace here, and the link and publish traces next to it "
                 "(<file>.uplink.csv, <file>.downlink.csv, <file>.publish.csv)");
  app.add_option("--summary-json", summary_json, "write the summary as JSON here");
  app.add_flag("--no-status", no_status,
               "no live status line (it is off anyway when stdout is "
               "not a terminal)");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error, critical or off")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error", "critical", "off"}));
  app.footer(
      "Exit codes: 0 done (duration reached, SIGINT or SIGTERM), 2 bad command line or "
      "unwritable output file, 3 bad configuration, 4 never connected to the broker.");

  std::vector<const char*> argv;
  for (const auto& a : args) argv.push_back(a.c_str());
  try {
    app.parse(static_cast<int>(argv.size()), argv.data());
  } catch (const CLI::ParseError& e) {
    return app.exit(e, out, err) == 0 ? kExitOk : kExitUsage;
  }

  PlantAppConfig config;
  try {
    config = LoadPlantAppConfig(config_file);
  } catch (const std::invalid_argument& e) {
    err << "aemc-plant: configuration: " << e.what() << "\n";
    return kExitConfig;
  }
  Overrides o;
  if (!broker.empty()) o.broker = broker;
  if (!plant_id.empty()) o.plant_id = plant_id;
  if (!client_id.empty()) o.client_id = client_id;
  if (duration >= 0) o.duration_s = duration;
  if (pace > 0) o.pace = pace;
  if (seed_opt->count() > 0) o.seed = seed;
  if (up_delay >= 0) o.uplink_delay_s = up_delay;
  if (down_delay >= 0) o.downlink_delay_s = down_delay;
  if (loss >= 0) o.loss = loss;
  if (burst >= 0) o.burst_loss = burst;
  o.burst_length = burst_length;
  if (jitter >= 0) o.jitter_s = jitter;
  o.clock_steps = clock_steps;
  try {
    ApplyOverrides(o, &config);
  } catch (const std::invalid_argument& e) {
    err << "aemc-plant: " << e.what() << "\n";
    return kExitUsage;
  }
  if (!summary_json.empty()) {
    std::ofstream probe(summary_json, std::ios::out | std::ios::trunc);
    if (!probe) {
      err << "aemc-plant: --summary-json: cannot write \"" << summary_json << "\"\n";
      return kExitUsage;
    }
  }
  mqtt::ClientOptions client;
  try {
    client = MakeClientOptions(config);
  } catch (const std::invalid_argument& e) {
    err << "aemc-plant: configuration: " << e.what() << "\n";
    return kExitConfig;
  }
  SetUpLogging(log_level);

  // Signals are taken by a dedicated thread (plant_sdk::SignalStop), made before the transport
  // so that every other thread (Paho's) inherits the blocked mask. One before the plant exists
  // stops it as soon as it does (both flags seq_cst: one side sees the other's write).
  std::atomic<bool> signalled{false};
  std::atomic<PlantApp*> running{nullptr};
  plant_sdk::SignalStop signal_stop([&](int sig) {
    spdlog::info("{}: stopping", sig == SIGINT ? "SIGINT" : "SIGTERM");
    signalled = true;
    if (PlantApp* p = running.load()) p->RequestStop();
  });

  Summary summary;
  try {
    std::unique_ptr<mqtt::Transport> transport = mqtt::MakePahoTransport(client);
    RunOptions options;
    options.trace_csv = trace_csv;
    options.console = (!no_status && ::isatty(STDOUT_FILENO) == 1) ? &out : nullptr;
    std::unique_ptr<PlantApp> plant;
    try {
      plant = std::make_unique<PlantApp>(config, *transport, options);
    } catch (const std::invalid_argument& e) {
      const std::string what = e.what();
      err << "aemc-plant: " << (StartsWith(what, "--") ? "" : "configuration: ") << what << "\n";
      return StartsWith(what, "--") ? kExitUsage : kExitConfig;
    }
    // The signal thread is joined before the plant goes, on every way out of this block.
    struct Joiner {
      plant_sdk::SignalStop& signals;
      ~Joiner() { signals.Stop(); }
    } joiner{signal_stop};
    running = plant.get();
    if (signalled) plant->RequestStop();
    summary = plant->Run();
  } catch (const std::invalid_argument& e) {
    err << "aemc-plant: configuration: " << e.what() << "\n";
    return kExitConfig;
  } catch (const std::exception& e) {
    spdlog::critical("unexpected failure: {}", e.what());
    return kExitInternal;
  }
  summary.WriteText(out);
  out << std::flush;
  if (!summary_json.empty()) {
    std::ofstream f(summary_json, std::ios::out | std::ios::trunc);
    f << summary.ToJson().dump(2) << "\n";
    if (!f) spdlog::error("--summary-json: write to \"{}\" failed", summary_json);
  }
  if (summary.connects == 0) {
    spdlog::error("never connected to the broker{}",
                  summary.connect_error.empty() ? std::string(" (no attempt finished)")
                                                : ": " + summary.connect_error);
    spdlog::default_logger()->flush();
    return kExitNoBroker;
  }
  spdlog::default_logger()->flush();
  return kExitOk;
}

int RunMain(int argc, char** argv) {
  std::vector<std::string> args(argv, argv + argc);
  return PlantMain(args, std::cout, std::cerr);
}

}  // namespace aemc::plant_app
