// MosquittoBroker: config file in a temp dir, child process, readiness by TCP connect.
#include "aemc/test/mosquitto_broker.h"

#include <signal.h>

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
  WaitReady(
      process_, [this] { return CanConnect(port_); }, timeout,
      "mosquitto on port " + std::to_string(port_));
}

void MosquittoBroker::Stop() {
  if (!process_.running()) return;
  process_.Signal(SIGTERM);
  if (!process_.Wait(std::chrono::milliseconds(5000))) process_.Kill();
}

void MosquittoBroker::Kill() { process_.Kill(); }

}  // namespace aemc::test
