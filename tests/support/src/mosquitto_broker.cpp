// MosquittoBroker: config file in a temp dir, child process, readiness by TCP connect.
#include "aemc/test/mosquitto_broker.h"

#include <signal.h>

#include <stdexcept>
#include <thread>

namespace aemc::test {

MosquittoBroker::MosquittoBroker(MosquittoOptions options)
    : options_(std::move(options)), port_(FreeLoopbackPort()) {
  config_file_ = dir_.Write("mosquitto.conf", "listener " + std::to_string(port_) + " 127.0.0.1\n" +
                                                  options_.extra_config + "allow_anonymous " +
                                                  (options_.allow_anonymous ? "true" : "false") +
                                                  "\n"
                                                  "persistence false\n"
                                                  "set_tcp_nodelay true\n"
                                                  "log_dest stderr\n"
                                                  "log_type all\n");
}

MosquittoBroker::~MosquittoBroker() { process_.Kill(); }

std::string MosquittoBroker::uri() const { return "tcp://127.0.0.1:" + std::to_string(port_); }

bool MosquittoBroker::running() { return process_.running(); }

void MosquittoBroker::Start(std::chrono::milliseconds timeout) {
  if (process_.running()) return;
  ++starts_;
  process_ = Subprocess({options_.exe, "-c", config_file_},
                        dir_.path() + "/mosquitto-" + std::to_string(starts_) + ".log");
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (!process_.running()) {
      throw std::runtime_error("mosquitto exited at start-up on port " + std::to_string(port_) +
                               ":\n" + process_.ReadLog());
    }
    if (CanConnect(port_)) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  const std::string log = process_.ReadLog();
  process_.Kill();
  throw std::runtime_error("mosquitto does not listen on port " + std::to_string(port_) +
                           " after " + std::to_string(timeout.count()) + " ms:\n" + log);
}

void MosquittoBroker::Stop() {
  if (!process_.running()) return;
  process_.Signal(SIGTERM);
  if (!process_.Wait(std::chrono::milliseconds(5000))) process_.Kill();
}

void MosquittoBroker::Kill() { process_.Kill(); }

}  // namespace aemc::test
