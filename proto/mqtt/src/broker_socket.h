// Finding the socket of a Paho connection to set TCP_NODELAY on it (Paho has no accessor).
#pragma once

#include <chrono>
#include <cstdint>
#include <string>

namespace aemc::mqtt::detail {

/// The broker end of a connection: the port, and the address when the uri's host is a
/// numeric IPv4/IPv6 literal (a name is not resolved here: that could block the thread).
struct BrokerEndpoint {
  std::string host;  ///< as in the uri (brackets of an IPv6 literal removed)
  std::uint16_t port = 0;
  bool has_address = false;
  int family = 0;               ///< AF_INET or AF_INET6 when has_address
  unsigned char address[16]{};  ///< network byte order
};

/// Parses scheme://host[:port][/path]; default ports by scheme (1883, 8883, 80, 443).
/// False when there is no usable host or port.
bool ParseBrokerEndpoint(const std::string& uri, BrokerEndpoint* out);

/// Sets TCP_NODELAY on the socket of the connection `owner` has just made to `broker`, and
/// returns how many sockets it set it on (0: none found or setsockopt failed). See the .cpp for
/// how the socket is found and why. `owner` only identifies the connection (its claim).
int SetNoDelayOnNewConnection(const void* owner, const BrokerEndpoint& broker);

/// True if the broker's address (has_address) accepts a TCP connection within `timeout`; the
/// connection is closed at once. Else false with the reason in *error (e.g. "connection
/// refused").
bool ProbeBroker(const BrokerEndpoint& broker, std::chrono::milliseconds timeout,
                 std::string* error);

/// Forgets the socket `owner` claimed (its connection is gone).
void ReleaseConnection(const void* owner);

}  // namespace aemc::mqtt::detail
