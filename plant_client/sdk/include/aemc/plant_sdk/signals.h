// SIGINT and SIGTERM as a call on a thread of their own, for a plant's main(): the handler may
// do anything (log, RequestStop()), unlike an async signal handler.
#pragma once

#include <atomic>
#include <functional>
#include <thread>

namespace aemc::plant_sdk {

/// Blocks SIGINT and SIGTERM in the calling thread (so in every thread started after it, such
/// as the MQTT client's: make it first in main()) and calls on_signal(signo) on its own thread
/// for the first one that arrives. SIGPIPE is ignored. The signals stay blocked afterwards.
class SignalStop {
 public:
  explicit SignalStop(std::function<void(int signo)> on_signal);
  /// Stop()s.
  ~SignalStop();
  /// Ends and joins the thread (within 0.2 s): on_signal is not running and will not be called
  /// after it returns (so what it points to may go). Idempotent.
  void Stop();
  SignalStop(const SignalStop&) = delete;
  SignalStop& operator=(const SignalStop&) = delete;

 private:
  std::atomic<bool> done_{false};
  std::thread thread_;
};

}  // namespace aemc::plant_sdk
