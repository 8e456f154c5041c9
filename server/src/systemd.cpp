// sd_notify(3) and sd_watchdog_enabled(3) from libsystemd.
#include "aemc/server/systemd.h"

#include <systemd/sd-daemon.h>

#include <cstdint>

namespace aemc::server {

bool SystemdNotify(const std::string& state) { return sd_notify(0, state.c_str()) > 0; }

std::chrono::microseconds SystemdWatchdogInterval() {
  std::uint64_t usec = 0;
  if (sd_watchdog_enabled(0, &usec) <= 0) return std::chrono::microseconds(0);
  return std::chrono::microseconds(static_cast<std::int64_t>(usec));
}

}  // namespace aemc::server
