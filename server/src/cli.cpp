// RunMain: CLI11 options, config loading, signal handling and exit codes of aemc-server.
#include "aemc/server/cli.h"

#include <pthread.h>
#include <signal.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <ctime>
#include <exception>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "aemc/mqtt/paho_transport.h"
#include "aemc/server/config.h"
#include "aemc/server/health_http.h"
#include "aemc/server/server.h"
#include "aemc/server/version.h"

namespace aemc::server {

namespace {

void SetUpLogging(const std::string& level) {
  auto logger = spdlog::stderr_color_mt("aemc-server");
  spdlog::set_default_logger(logger);
  spdlog::set_pattern("[%Y-%m-%d %H:%M:%S.%e] [%^%l%$] %v");
  spdlog::set_level(spdlog::level::from_str(level));
}

}  // namespace

void ApplyClusterFlags(const std::vector<std::string>& etcd, const std::string& instance_id,
                       ServerConfig* config) {
  if (etcd.empty() && instance_id.empty()) return;
  std::optional<cluster::OwnershipConfig> c = config->cluster;  // *config untouched on error
  if (!etcd.empty()) {
    if (!c) {
      c = cluster::OwnershipConfig{};
      c->instance_id = config->server_id;
    }
    c->etcd_endpoints = etcd;
  }
  if (!instance_id.empty()) {
    if (!c) {
      throw std::invalid_argument("--instance-id \"" + instance_id +
                                  "\": the configuration has no cluster section (give --etcd)");
    }
    c->instance_id = instance_id;
  }
  try {
    c->Validate();
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(std::string(e.what()) + " (after --etcd/--instance-id)");
  }
  config->cluster = std::move(c);
}

int RunMain(int argc, char** argv) {
  CLI::App app{"aemc-server: asynchronous Embedded Model Control of plants over MQTT 5",
               "aemc-server"};
  std::string config_file, broker, client_id, metrics, log_level = "info";
  bool require_broker = false, watch_undeclared = false;
  std::vector<std::string> etcd;
  std::string instance_id;
  app.set_version_flag("--version", std::string("aemc-server ") + Version());
  app.add_option("--config", config_file, "Server configuration file (JSON)")->required();
  app.add_option("--broker", broker, "Broker URI, overrides broker.uri (tcp://host:port, ...)");
  app.add_option("--client-id", client_id, "MQTT client id, overrides broker.client_id");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error, critical or off")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error", "critical", "off"}));
  app.add_option("--metrics", metrics,
                 "Serve GET /metrics, /livez and /readyz on ADDR:PORT (e.g. 127.0.0.1:9464); "
                 "overrides metrics.listen");
  app.add_flag("--require-broker", require_broker,
               "Exit with code 4 if the broker cannot be reached at start-up (default: retry)");
  app.add_flag("--watch-undeclared-plants", watch_undeclared,
               "Also subscribe to every plant's meas/target topics to count messages for "
               "undeclared plants (unknown_plant); sets watch_undeclared_plants");
  app.add_option("--etcd", etcd,
                 "etcd endpoint(s) http://HOST:PORT, comma-separated: overrides "
                 "cluster.etcd_endpoints, and runs as a cluster instance (instance id: "
                 "server_id) if the config has no cluster section")
      ->delimiter(',');
  app.add_option("--instance-id", instance_id,
                 "Cluster instance id, overrides cluster.instance_id (needs a cluster section "
                 "or --etcd)");
  app.footer(
      "Exit codes: 0 stopped by SIGINT/SIGTERM, 2 bad command line, 3 bad configuration, "
      "4 no broker at start-up (--require-broker), 5 the metrics address cannot be listened "
      "on. SIGHUP reloads the plants from the config file (docs/config-server.md).");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? kExitOk : kExitUsage;
  }
  SetUpLogging(log_level);

  if (!broker.empty() && !mqtt::IsValidBrokerUri(broker)) {
    spdlog::error(
        "--broker: must be tcp://, mqtt://, ssl://, mqtts://, ws:// or wss:// and a "
        "host (got \"{}\")",
        broker);
    return kExitUsage;
  }
  MetricsConfig metrics_flag;
  if (!metrics.empty() && !ParseListenAddress(metrics, &metrics_flag.address)) {
    spdlog::error("--metrics: {} (got \"{}\")", kListenAddressRule, metrics);
    return kExitUsage;
  }
  metrics_flag.listen = metrics;
  metrics_flag.field = "--metrics";
  // The file with the command line's overrides: at the start and at each SIGHUP.
  const auto load = [&] {
    ServerConfig config = LoadServerConfig(config_file);
    if (!broker.empty()) {
      config.broker.uri = broker;
      if (mqtt::IsTlsUri(broker) && !config.broker.tls) config.broker.tls = TlsConfig{};
      if (!mqtt::IsTlsUri(broker) && config.broker.tls) config.broker.tls.reset();
    }
    if (!client_id.empty()) config.broker.client_id = client_id;
    if (watch_undeclared) config.watch_undeclared_plants = true;
    if (!metrics.empty()) config.metrics = metrics_flag;
    ApplyClusterFlags(etcd, instance_id, &config);
    return config;
  };
  ServerConfig config;
  mqtt::ClientOptions client;
  try {
    config = load();
    client = MakeClientOptions(config);
  } catch (const std::invalid_argument& e) {
    spdlog::error("configuration: {}", e.what());
    return kExitConfig;
  }

  // Signals are taken by a dedicated thread with sigtimedwait(); every other thread (Paho's,
  // the workers' timers) inherits the blocked mask.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGHUP);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  ::signal(SIGPIPE, SIG_IGN);

  try {
    ServerOptions options;
    options.require_broker = require_broker;
    // One connection per worker, client ids <client_id>-w<k>.
    Server server(config, PahoTransportFactory(client), options);
    // Listening before connecting: /readyz tells why the daemon is not ready yet.
    std::unique_ptr<HealthHttpServer> http;
    if (config.metrics) {
      try {
        http = std::make_unique<HealthHttpServer>(*config.metrics, server);
      } catch (const std::runtime_error& e) {
        spdlog::error("{}", e.what());
        return kExitListen;
      }
    }
    if (!server.Start()) return kExitNoBroker;
    std::atomic<bool> done{false};
    std::thread waiter([&] {
      const timespec tick{0, 200 * 1000 * 1000};
      while (!done.load()) {
        siginfo_t info;
        const int sig = sigtimedwait(&signals, &info, &tick);
        if (sig == SIGINT || sig == SIGTERM) {
          spdlog::info("{}: stopping", sig == SIGINT ? "SIGINT" : "SIGTERM");
          server.RequestStop();
          return;
        }
        if (sig == SIGHUP) {
          spdlog::info("SIGHUP: reloading {}", config_file);
          try {
            server.Reload(load());
          } catch (const std::exception& e) {
            server.RefuseReload(e.what());
          }
        }
      }
    });
    server.Run();
    done = true;
    waiter.join();
    server.Stop();
  } catch (const std::invalid_argument& e) {
    spdlog::error("configuration: {}", e.what());
    return kExitConfig;
  } catch (const std::exception& e) {
    spdlog::critical("unexpected failure: {}", e.what());
    return kExitInternal;
  }
  spdlog::shutdown();
  return kExitOk;
}

}  // namespace aemc::server
