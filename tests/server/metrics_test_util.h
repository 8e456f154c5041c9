// Pieces of the metrics and health tests: a GET over loopback with civetweb's client, a
// series' value in a /metrics page, and a bounded wait for a condition.
#pragma once

#include <civetweb.h>

#include <chrono>
#include <cmath>
#include <mutex>
#include <string>
#include <thread>

namespace aemc::server::testing {

struct HttpResponse {
  int status = 0;  ///< 0: no connection (error says why)
  std::string body;
  std::string error;
};

inline HttpResponse HttpGet(int port, const std::string& path) {
  static std::once_flag init;
  std::call_once(init, [] { mg_init_library(0); });
  HttpResponse r;
  char ebuf[256] = {0};
  mg_connection* c = mg_download("127.0.0.1", port, 0, ebuf, sizeof(ebuf),
                                 "GET %s HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n", path.c_str());
  if (c == nullptr) {
    r.error = ebuf;
    return r;
  }
  const mg_response_info* ri = mg_get_response_info(c);
  r.status = ri != nullptr ? ri->status_code : -1;
  char buf[4096];
  for (int n; (n = mg_read(c, buf, sizeof(buf))) > 0;)
    r.body.append(buf, static_cast<std::size_t>(n));
  mg_close_connection(c);
  return r;
}

/// The value of the series `series` (name{labels}) in a /metrics page; NaN if absent.
inline double Sample(const std::string& page, const std::string& series) {
  const std::size_t at = page.find("\n" + series + " ");
  if (at == std::string::npos) return std::nan("");
  return std::stod(page.substr(at + 1 + series.size() + 1));
}

/// Polls `p` every 10 ms until it holds or `timeout` passed; its last answer.
template <typename Pred>
bool Eventually(Pred p, std::chrono::milliseconds timeout) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    if (p()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return p();
}

}  // namespace aemc::server::testing
