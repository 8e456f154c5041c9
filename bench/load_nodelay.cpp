// libaemc-load-nodelay.so: a diagnostic LD_PRELOAD library for `aemc-load --daemon-nodelay`.
// It wraps connect() so every TCP socket the process opens gets TCP_NODELAY before connecting.
// Paho MQTT C sets no socket options, so the daemon's connection to the broker runs with
// Nagle's algorithm; preloading this into the spawned aemc-server shows what that costs without
// touching the daemon's code.
#include <dlfcn.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>

#include <cstring>

extern "C" int connect(int fd, const struct sockaddr* addr, socklen_t len) {
  using Fn = int (*)(int, const struct sockaddr*, socklen_t);
  static const Fn real = [] {
    void* sym = ::dlsym(RTLD_NEXT, "connect");
    Fn f = nullptr;
    static_assert(sizeof(f) == sizeof(sym), "function and object pointers differ in size");
    std::memcpy(&f, &sym, sizeof(f));
    return f;
  }();
  if (addr != nullptr && (addr->sa_family == AF_INET || addr->sa_family == AF_INET6)) {
    const int one = 1;
    // Fails harmlessly (ENOPROTOOPT) on a UDP socket.
    ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof(one));
  }
  return real != nullptr ? real(fd, addr, len) : -1;
}
