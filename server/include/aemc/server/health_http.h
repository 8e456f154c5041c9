// aemc-server's HTTP endpoint (civetweb): GET /metrics (Prometheus text format), GET /livez
// and GET /readyz (200 "ok: ..." or 503 with the reason), on one listen address.
#pragma once

#include <memory>
#include <string>

#include "aemc/server/config.h"

struct mg_context;
struct mg_connection;

namespace aemc::server {

class Server;

class HealthHttpServer {
 public:
  /// Listens on config.address and serves `server` (which must outlive this) until destroyed.
  /// @throws std::runtime_error "<config.field>: cannot listen on <address>: <reason>", e.g.
  ///         the port is in use.
  HealthHttpServer(const MetricsConfig& config, const Server& server);
  ~HealthHttpServer();
  HealthHttpServer(const HealthHttpServer&) = delete;
  HealthHttpServer& operator=(const HealthHttpServer&) = delete;

  /// The address it listens on, as civetweb reports it (e.g. "127.0.0.1:9464").
  const std::string& address() const { return address_; }

 private:
  static int HandleMetrics(::mg_connection* conn, void* self);
  static int HandleLive(::mg_connection* conn, void* self);
  static int HandleReady(::mg_connection* conn, void* self);

  const Server& server_;
  std::string address_;
  mg_context* ctx_ = nullptr;
};

}  // namespace aemc::server
