// systemd's service notifications (sd_notify(3)), for a Type=notify unit with WatchdogSec=.
// Without NOTIFY_SOCKET in the environment (not started by systemd) they do nothing.
#pragma once

#include <chrono>
#include <string>

namespace aemc::server {

/// Sends `state` ("READY=1", "WATCHDOG=1", "STOPPING=1", "STATUS=...", newline-separated) to
/// the service manager; false if there is none or the send failed.
bool SystemdNotify(const std::string& state);

/// WATCHDOG_USEC when the service manager expects watchdog pings from this process (and
/// WATCHDOG_PID, if set, is ours), else 0.
std::chrono::microseconds SystemdWatchdogInterval();

}  // namespace aemc::server
