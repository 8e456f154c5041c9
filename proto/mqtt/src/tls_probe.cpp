// A diagnostic TLS handshake with OpenSSL, on a blocking socket with send/receive timeouts.
#include "tls_probe.h"

#include <arpa/inet.h>
#include <netdb.h>
#include <openssl/err.h>
#include <openssl/ssl.h>
#include <openssl/x509v3.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <memory>

namespace aemc::mqtt::detail {

namespace {

int Connect(const std::string& host, int port, std::chrono::milliseconds timeout,
            std::string* error) {
  addrinfo hints{};
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* res = nullptr;
  const std::string service = std::to_string(port);
  const int rc = ::getaddrinfo(host.c_str(), service.c_str(), &hints, &res);
  if (rc != 0) {
    *error = "cannot resolve \"" + host + "\": " + ::gai_strerror(rc);
    return -1;
  }
  int fd = -1;
  for (addrinfo* a = res; a != nullptr && fd < 0; a = a->ai_next) {
    fd = ::socket(a->ai_family, a->ai_socktype | SOCK_CLOEXEC, a->ai_protocol);
    if (fd < 0) continue;
    timeval tv{};
    tv.tv_sec = static_cast<time_t>(timeout.count() / 1000);
    tv.tv_usec = static_cast<suseconds_t>((timeout.count() % 1000) * 1000);
    ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    ::setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);
    if (::connect(fd, a->ai_addr, a->ai_addrlen) != 0) {
      *error = std::string("TCP connect: ") + std::strerror(errno);
      ::close(fd);
      fd = -1;
    }
  }
  ::freeaddrinfo(res);
  return fd;
}

std::string OpenSslError() {
  const unsigned long e = ::ERR_get_error();
  if (e == 0) return "the handshake failed";
  char buf[256];
  ::ERR_error_string_n(e, buf, sizeof buf);
  const char* reason = ::ERR_reason_error_string(e);
  return reason != nullptr ? reason : buf;
}

}  // namespace

std::string ProbeTls(const TlsProbeOptions& o) {
  std::unique_ptr<SSL_CTX, decltype(&::SSL_CTX_free)> ctx(::SSL_CTX_new(::TLS_client_method()),
                                                          &::SSL_CTX_free);
  if (!ctx) return "OpenSSL could not make a context";
  ::ERR_clear_error();
  if (o.ca_file.empty()) {
    ::SSL_CTX_set_default_verify_paths(ctx.get());
  } else if (::SSL_CTX_load_verify_locations(ctx.get(), o.ca_file.c_str(), nullptr) != 1) {
    return "cannot load broker.tls.ca_file \"" + o.ca_file + "\": " + OpenSslError();
  }
  ::SSL_CTX_set_verify(ctx.get(), o.verify ? SSL_VERIFY_PEER : SSL_VERIFY_NONE, nullptr);
  std::string error;
  const int fd = Connect(o.host, o.port, o.timeout, &error);
  if (fd < 0) return error;
  std::unique_ptr<SSL, decltype(&::SSL_free)> ssl(::SSL_new(ctx.get()), &::SSL_free);
  if (!ssl) {
    ::close(fd);
    return "OpenSSL could not make a connection";
  }
  ::SSL_set_fd(ssl.get(), fd);
  in6_addr a6{};
  in_addr a4{};
  const bool numeric = ::inet_pton(AF_INET, o.host.c_str(), &a4) == 1 ||
                       ::inet_pton(AF_INET6, o.host.c_str(), &a6) == 1;
  if (!numeric) ::SSL_set_tlsext_host_name(ssl.get(), o.host.c_str());  // SNI
  if (o.verify) {
    X509_VERIFY_PARAM* param = ::SSL_get0_param(ssl.get());
    if (numeric) {
      ::X509_VERIFY_PARAM_set1_ip_asc(param, o.host.c_str());
    } else {
      ::X509_VERIFY_PARAM_set1_host(param, o.host.c_str(), 0);
    }
  }
  ::ERR_clear_error();
  const int rc = ::SSL_connect(ssl.get());
  std::string out;
  if (rc != 1) {
    const long v = ::SSL_get_verify_result(ssl.get());
    out = v != X509_V_OK
              ? std::string("certificate verify failed: ") + ::X509_verify_cert_error_string(v)
              : "TLS handshake: " + OpenSslError();
  } else {
    ::SSL_shutdown(ssl.get());
  }
  ::close(fd);
  return out;
}

}  // namespace aemc::mqtt::detail
