// SignalStop: sigtimedwait() on a dedicated thread.
#include "aemc/plant_sdk/signals.h"

#include <pthread.h>
#include <signal.h>

#include <ctime>
#include <utility>

namespace aemc::plant_sdk {

namespace {

sigset_t StopSignals() {
  sigset_t s;
  sigemptyset(&s);
  sigaddset(&s, SIGINT);
  sigaddset(&s, SIGTERM);
  return s;
}

}  // namespace

SignalStop::SignalStop(std::function<void(int)> on_signal) {
  const sigset_t signals = StopSignals();
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  ::signal(SIGPIPE, SIG_IGN);
  thread_ = std::thread([this, signals, fn = std::move(on_signal)] {
    const timespec tick{0, 200 * 1000 * 1000};
    while (!done_.load()) {
      siginfo_t info;
      const int sig = sigtimedwait(&signals, &info, &tick);
      if (sig == SIGINT || sig == SIGTERM) {
        fn(sig);
        return;
      }
    }
  });
}

SignalStop::~SignalStop() { Stop(); }

void SignalStop::Stop() {
  done_ = true;
  if (thread_.joinable()) thread_.join();
}

}  // namespace aemc::plant_sdk
