// A private single-member etcd for one test: free loopback client and peer ports, a fresh data
// dir in a temp dir; killed and restarted on the same ports and data at will.
#pragma once

#include <chrono>
#include <string>

#include "aemc/test/subprocess.h"

namespace aemc::test {

class EtcdServer {
 public:
  /// Picks the ports; does not start etcd.
  explicit EtcdServer(std::string exe = "/usr/bin/etcd");
  /// Kills etcd if it runs; the data dir goes with the temp dir.
  ~EtcdServer();
  EtcdServer(const EtcdServer&) = delete;
  EtcdServer& operator=(const EtcdServer&) = delete;

  /// Starts it and waits until it accepts connections and has logged "ready to serve client
  /// requests" (etcd 3.4 and 3.5 both log it once the member has a leader and serves).
  /// @throws std::runtime_error with its log if it exits or is not healthy within `timeout`.
  void Start(std::chrono::milliseconds timeout = std::chrono::milliseconds(15000));
  /// SIGKILL and wait (a crash; the data dir stays for the next Start).
  void Kill();
  bool running();
  /// Raft timing for the next Start (etcd's defaults 100 ms and 1000 ms when not called). etcd
  /// grants a lease at least ceil(1.5 x election timeout) seconds, whatever TTL is asked for.
  void SetRaftTiming(int heartbeat_ms, int election_ms) {
    heartbeat_ms_ = heartbeat_ms;
    election_ms_ = election_ms;
  }

  int client_port() const { return client_port_; }
  /// http://127.0.0.1:<client port>
  std::string endpoint() const;
  std::string ReadLog() const { return process_.ReadLog(); }

 private:
  std::string exe_;
  TempDir dir_;
  int client_port_;
  int peer_port_;
  Subprocess process_;
  int starts_ = 0;
  int heartbeat_ms_ = 0;  // 0: etcd's default
  int election_ms_ = 0;
};

}  // namespace aemc::test
