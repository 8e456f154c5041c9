// A private mosquitto for one integration test: a free loopback port, no persistence, anonymous
// access; stopped, killed and restarted on the same port at will.
#pragma once

#include <chrono>
#include <string>

#include "aemc/test/subprocess.h"

namespace aemc::test {

struct MosquittoOptions {
  std::string exe = "/usr/sbin/mosquitto";
  bool allow_anonymous = true;
  /// Appended to the config after the listener line, so listener settings (cafile,
  /// certfile, keyfile) apply to it; e.g. "password_file /path\n".
  std::string extra_config;
};

class MosquittoBroker {
 public:
  /// Picks a free 127.0.0.1 port and writes the config (`listener <port> 127.0.0.1`,
  /// `allow_anonymous true`, `persistence false`); does not start the broker.
  explicit MosquittoBroker(MosquittoOptions options = {});
  /// Kills the broker if it runs.
  ~MosquittoBroker();
  MosquittoBroker(const MosquittoBroker&) = delete;
  MosquittoBroker& operator=(const MosquittoBroker&) = delete;

  /// Starts it and waits until it accepts connections. @throws std::runtime_error with its log
  /// if it exits or does not listen within `timeout`.
  void Start(std::chrono::milliseconds timeout = std::chrono::milliseconds(5000));
  /// SIGTERM and wait (a clean shutdown: MQTT 5 clients get a DISCONNECT).
  void Stop();
  /// SIGKILL and wait (a crash: clients only see the socket close).
  void Kill();
  bool running();

  int port() const { return port_; }
  /// tcp://127.0.0.1:<port>
  std::string uri() const;
  std::string ReadLog() const { return process_.ReadLog(); }

 private:
  MosquittoOptions options_;
  TempDir dir_;
  int port_;
  std::string config_file_;
  Subprocess process_;
  int starts_ = 0;
};

}  // namespace aemc::test
