// Why a TLS connection to the broker failed, found by a handshake of our own: Paho reports any
// TLS failure as "TCP/TLS connect failure", and Paho C++ 1.2.0's ssl_options error handler is
// called with a dangling context (see paho_transport.cpp), so OpenSSL's reason is lost there.
#pragma once

#include <chrono>
#include <string>

namespace aemc::mqtt::detail {

struct TlsProbeOptions {
  std::string host;  ///< as in the uri: a name or a numeric address
  int port = 8883;
  std::string ca_file;  ///< empty: OpenSSL's default trust store
  bool verify = true;   ///< the certificate chain and the host name / address
  std::chrono::milliseconds timeout{2000};
};

/// One TLS handshake with the broker under the transport's trust settings, then closed.
/// Returns "" if it succeeds (the failure was elsewhere), else OpenSSL's reason in words, e.g.
/// "certificate verify failed: unable to get local issuer certificate" or "certificate verify
/// failed: hostname mismatch", or why no TCP connection was made.
std::string ProbeTls(const TlsProbeOptions& o);

}  // namespace aemc::mqtt::detail
