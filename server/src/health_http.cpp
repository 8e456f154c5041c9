// HealthHttpServer: civetweb's C API, three exact-path GET handlers, no file serving.
#include "aemc/server/health_http.h"

#include <civetweb.h>
#include <spdlog/spdlog.h>

#include <cstring>
#include <mutex>
#include <stdexcept>

#include "aemc/server/metrics.h"
#include "aemc/server/server.h"

namespace aemc::server {

namespace {

const char* Reason(int status) {
  switch (status) {
    case 200:
      return "OK";
    case 405:
      return "Method Not Allowed";
    case 503:
      return "Service Unavailable";
    default:
      return "Error";
  }
}

int Reply(::mg_connection* conn, int status, const char* type, const std::string& body) {
  mg_printf(conn,
            "HTTP/1.1 %d %s\r\nContent-Type: %s\r\nContent-Length: %zu\r\n"
            "Cache-Control: no-store\r\nConnection: close\r\n\r\n",
            status, Reason(status), type, body.size());
  const mg_request_info* ri = mg_get_request_info(conn);
  if (ri == nullptr || std::strcmp(ri->request_method, "HEAD") != 0) {
    mg_write(conn, body.data(), body.size());
  }
  return status;
}

// GET and HEAD only; the others get 405.
bool IsRead(::mg_connection* conn) {
  const mg_request_info* ri = mg_get_request_info(conn);
  return ri != nullptr && ri->request_method != nullptr &&
         (std::strcmp(ri->request_method, "GET") == 0 ||
          std::strcmp(ri->request_method, "HEAD") == 0);
}

int ReplyHealth(::mg_connection* conn, const Server::Health& h) {
  if (!IsRead(conn)) return Reply(conn, 405, "text/plain; charset=utf-8", "GET only\n");
  return Reply(conn, h.ok ? 200 : 503, "text/plain; charset=utf-8",
               (h.ok ? "ok: " : "not ok: ") + h.reason + "\n");
}

}  // namespace

HealthHttpServer::HealthHttpServer(const MetricsConfig& config, const Server& server)
    : server_(server) {
  static std::once_flag init;
  std::call_once(init, [] { mg_init_library(0); });
  const std::string ports = config.address.civetweb();
  const char* options[] = {"listening_ports",    ports.c_str(), "num_threads", "2",
                           "request_timeout_ms", "5000",        nullptr};
  mg_callbacks callbacks{};
  // civetweb's own log lines (bad requests, errors) go to ours, at debug.
  callbacks.log_message = [](const struct mg_connection*, const char* message) {
    spdlog::debug("metrics http: {}", message);
    return 1;
  };
  mg_init_data init_data{};
  init_data.callbacks = &callbacks;
  init_data.user_data = this;
  init_data.configuration_options = options;
  char error_text[256] = {0};
  unsigned error_code = 0;
  mg_error_data error{};
  error.code = &error_code;
  error.text = error_text;
  error.text_buffer_size = sizeof(error_text);
  ctx_ = mg_start2(&init_data, &error);
  if (ctx_ == nullptr) {
    throw std::runtime_error(config.field + ": cannot listen on " + config.listen + ": " +
                             (error_text[0] != '\0' ? error_text : "civetweb did not start"));
  }
  mg_set_request_handler(ctx_, "/metrics$", &HealthHttpServer::HandleMetrics, this);
  mg_set_request_handler(ctx_, "/livez$", &HealthHttpServer::HandleLive, this);
  mg_set_request_handler(ctx_, "/readyz$", &HealthHttpServer::HandleReady, this);
  address_ = config.address.civetweb();
  spdlog::info("metrics and health on http://{} (/metrics, /livez, /readyz)", address_);
}

HealthHttpServer::~HealthHttpServer() {
  if (ctx_ != nullptr) mg_stop(ctx_);
}

int HealthHttpServer::HandleMetrics(::mg_connection* conn, void* self) {
  if (!IsRead(conn)) return Reply(conn, 405, "text/plain; charset=utf-8", "GET only\n");
  const auto* s = static_cast<const HealthHttpServer*>(self);
  return Reply(conn, 200, "text/plain; version=0.0.4; charset=utf-8",
               RenderMetrics(s->server_, SteadyNowUs()));
}

int HealthHttpServer::HandleLive(::mg_connection* conn, void* self) {
  const auto* s = static_cast<const HealthHttpServer*>(self);
  return ReplyHealth(conn, s->server_.Live(SteadyNowUs()));
}

int HealthHttpServer::HandleReady(::mg_connection* conn, void* self) {
  const auto* s = static_cast<const HealthHttpServer*>(self);
  return ReplyHealth(conn, s->server_.Ready());
}

}  // namespace aemc::server
