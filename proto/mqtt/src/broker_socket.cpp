// TCP_NODELAY on a Paho connection's socket, found among the process's file descriptors.
//
// Paho MQTT C (1.3.x) sets no socket options and gives no access to its socket: MQTTAsync is
// an opaque handle, the descriptor sits in its internal Clients struct, whose layout is not
// installed and changes between releases, and there is no socket-creation callback. The ways
// left were: reading that struct at a guessed offset (breaks silently on an upgrade), wrapping
// connect() for the whole process (an LD_PRELOAD in disguise, touching every socket), or
// finding the socket from the outside. This does the last, once per connect, in the connected
// callback (so the socket exists and is connected): list /proc/self/fd, keep the TCP sockets
// whose peer is the broker's port (and address, when the uri gives a numeric one).
//
// Several connections to the same broker in one process (aemc-server has one per worker; a
// test has its own clients) make that ambiguous, so each transport claims the socket it took,
// by inode, in a process-wide registry, and releases it when its connection is lost:
//  - exactly one unclaimed candidate: it is this connection's; claimed and set;
//  - several (two connections came up at the same moment, or a connection of another library
//    to the same broker): TCP_NODELAY is set on all of them and none is claimed. It is harmless
//    on a socket that did not ask for it (small writes leave at once instead of waiting for an
//    ACK), and the next connect narrows the set again;
//  - none: counted by the caller as a failure (e.g. /proc not mounted).
// Comparing before/after snapshots of the descriptors around connect() does not work here:
// Paho's automatic reconnect opens the new socket on its own thread, without us.
#include "broker_socket.h"

#include <arpa/inet.h>
#include <dirent.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <map>
#include <mutex>
#include <vector>

namespace aemc::mqtt::detail {

namespace {

struct Candidate {
  int fd = -1;
  ino_t inode = 0;
};

std::mutex g_mu;                        // guards g_claims
std::map<const void*, ino_t> g_claims;  // owner -> inode of its socket

bool PeerMatches(int fd, const BrokerEndpoint& b) {
  sockaddr_storage peer{};
  socklen_t len = sizeof peer;
  if (::getpeername(fd, reinterpret_cast<sockaddr*>(&peer), &len) != 0) return false;
  if (peer.ss_family == AF_INET) {
    const auto* in = reinterpret_cast<const sockaddr_in*>(&peer);
    if (ntohs(in->sin_port) != b.port) return false;
    if (!b.has_address) return true;
    if (b.family == AF_INET) return std::memcmp(&in->sin_addr, b.address, 4) == 0;
    return false;
  }
  if (peer.ss_family == AF_INET6) {
    const auto* in6 = reinterpret_cast<const sockaddr_in6*>(&peer);
    if (ntohs(in6->sin6_port) != b.port) return false;
    if (!b.has_address) return true;
    if (b.family == AF_INET6) return std::memcmp(&in6->sin6_addr, b.address, 16) == 0;
    // An IPv4 broker reached through a dual-stack socket: ::ffff:a.b.c.d.
    static const unsigned char kMapped[12] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xff, 0xff};
    return std::memcmp(&in6->sin6_addr, kMapped, 12) == 0 &&
           std::memcmp(reinterpret_cast<const unsigned char*>(&in6->sin6_addr) + 12, b.address,
                       4) == 0;
  }
  return false;
}

std::vector<Candidate> BrokerSockets(const BrokerEndpoint& b) {
  std::vector<Candidate> out;
  DIR* dir = ::opendir("/proc/self/fd");
  if (dir == nullptr) return out;
  const int own = ::dirfd(dir);
  while (const dirent* e = ::readdir(dir)) {
    if (e->d_name[0] < '0' || e->d_name[0] > '9') continue;
    const int fd = std::atoi(e->d_name);
    if (fd == own) continue;
    struct stat st {};
    if (::fstat(fd, &st) != 0 || !S_ISSOCK(st.st_mode)) continue;
    int type = 0;
    socklen_t len = sizeof type;
    if (::getsockopt(fd, SOL_SOCKET, SO_TYPE, &type, &len) != 0 || type != SOCK_STREAM) continue;
    if (!PeerMatches(fd, b)) continue;
    out.push_back(Candidate{fd, st.st_ino});
  }
  ::closedir(dir);
  return out;
}

bool SetNoDelay(int fd) {
  const int one = 1;
  return ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one) == 0;
}

}  // namespace

bool ParseBrokerEndpoint(const std::string& uri, BrokerEndpoint* out) {
  const auto sep = uri.find("://");
  if (sep == std::string::npos) return false;
  const std::string scheme = uri.substr(0, sep);
  std::string rest = uri.substr(sep + 3);
  rest = rest.substr(0, rest.find('/'));
  std::string host, port;
  if (!rest.empty() && rest.front() == '[') {  // [v6]:port
    const auto close = rest.find(']');
    if (close == std::string::npos) return false;
    host = rest.substr(1, close - 1);
    if (close + 1 < rest.size() && rest[close + 1] == ':') port = rest.substr(close + 2);
  } else {
    const auto colon = rest.rfind(':');
    host = rest.substr(0, colon);
    if (colon != std::string::npos) port = rest.substr(colon + 1);
  }
  if (host.empty()) return false;
  long p = 0;
  if (port.empty()) {
    p = scheme == "ssl" || scheme == "mqtts" ? 8883
        : scheme == "ws"                     ? 80
        : scheme == "wss"                    ? 443
                                             : 1883;
  } else {
    char* end = nullptr;
    p = std::strtol(port.c_str(), &end, 10);
    if (end == port.c_str() || *end != '\0' || p < 1 || p > 65535) return false;
  }
  BrokerEndpoint b;
  b.host = host;
  b.port = static_cast<std::uint16_t>(p);
  if (::inet_pton(AF_INET, host.c_str(), b.address) == 1) {
    b.has_address = true;
    b.family = AF_INET;
  } else if (::inet_pton(AF_INET6, host.c_str(), b.address) == 1) {
    b.has_address = true;
    b.family = AF_INET6;
  }
  *out = b;
  return true;
}

int SetNoDelayOnNewConnection(const void* owner, const BrokerEndpoint& broker) {
  std::lock_guard<std::mutex> lock(g_mu);
  g_claims.erase(owner);  // a reconnect: the old socket is gone
  std::vector<Candidate> unclaimed;
  for (const Candidate& c : BrokerSockets(broker)) {
    bool claimed = false;
    for (const auto& [other, inode] : g_claims) claimed = claimed || inode == c.inode;
    if (!claimed) unclaimed.push_back(c);
  }
  int set = 0;
  for (const Candidate& c : unclaimed) set += SetNoDelay(c.fd) ? 1 : 0;
  if (unclaimed.size() == 1 && set == 1) g_claims[owner] = unclaimed[0].inode;
  return set;
}

void ReleaseConnection(const void* owner) {
  std::lock_guard<std::mutex> lock(g_mu);
  g_claims.erase(owner);
}

bool ProbeBroker(const BrokerEndpoint& broker, std::chrono::milliseconds timeout,
                 std::string* error) {
  if (!broker.has_address) return true;  // nothing to probe without resolving
  sockaddr_storage addr{};
  socklen_t len = 0;
  if (broker.family == AF_INET) {
    auto* in = reinterpret_cast<sockaddr_in*>(&addr);
    in->sin_family = AF_INET;
    in->sin_port = htons(broker.port);
    std::memcpy(&in->sin_addr, broker.address, 4);
    len = sizeof(sockaddr_in);
  } else {
    auto* in6 = reinterpret_cast<sockaddr_in6*>(&addr);
    in6->sin6_family = AF_INET6;
    in6->sin6_port = htons(broker.port);
    std::memcpy(&in6->sin6_addr, broker.address, 16);
    len = sizeof(sockaddr_in6);
  }
  const int fd = ::socket(broker.family, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
  if (fd < 0) {
    *error = std::string("socket(): ") + std::strerror(errno);
    return false;
  }
  int err = 0;
  if (::connect(fd, reinterpret_cast<sockaddr*>(&addr), len) != 0) {
    err = errno;
    if (err == EINPROGRESS) {
      pollfd p{fd, POLLOUT, 0};
      const int n = ::poll(&p, 1, static_cast<int>(timeout.count()));
      if (n == 1) {
        socklen_t elen = sizeof err;
        if (::getsockopt(fd, SOL_SOCKET, SO_ERROR, &err, &elen) != 0) err = errno;
      } else {
        err = n == 0 ? ETIMEDOUT : errno;
      }
    }
  }
  ::close(fd);
  if (err != 0) *error = std::strerror(err);
  return err == 0;
}

}  // namespace aemc::mqtt::detail
