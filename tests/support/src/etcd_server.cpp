// EtcdServer: one member on loopback ports, data in a temp dir, readiness from its log.
#include "aemc/test/etcd_server.h"

#include <string>
#include <vector>

namespace aemc::test {

EtcdServer::EtcdServer(std::string exe)
    : exe_(std::move(exe)), client_port_(FreeLoopbackPort()), peer_port_(FreeLoopbackPort()) {
  if (peer_port_ == client_port_) peer_port_ = FreeLoopbackPort();
}

EtcdServer::~EtcdServer() { process_.Kill(); }

std::string EtcdServer::endpoint() const {
  return "http://127.0.0.1:" + std::to_string(client_port_);
}

bool EtcdServer::running() { return process_.running(); }

void EtcdServer::Start(std::chrono::milliseconds timeout) {
  if (process_.running()) return;
  ++starts_;
  const std::string peer = "http://127.0.0.1:" + std::to_string(peer_port_);
  std::vector<std::string> args{exe_};
  args.insert(args.end(),
              {"--name", "test", "--data-dir", dir_.path() + "/data", "--listen-client-urls",
               endpoint(), "--advertise-client-urls", endpoint(), "--listen-peer-urls", peer,
               "--initial-advertise-peer-urls", peer, "--initial-cluster", "test=" + peer,
               "--initial-cluster-state", "new"});
  if (heartbeat_ms_ > 0) {
    args.insert(args.end(), {"--heartbeat-interval", std::to_string(heartbeat_ms_),
                             "--election-timeout", std::to_string(election_ms_)});
  }
  process_ = Subprocess(args, dir_.path() + "/etcd-" + std::to_string(starts_) + ".log");
  WaitReady(
      process_,
      [this] {
        return CanConnect(client_port_) &&
               process_.ReadLog().find("ready to serve client requests") != std::string::npos;
      },
      timeout, "etcd on port " + std::to_string(client_port_));
}

void EtcdServer::Kill() { process_.Kill(); }

}  // namespace aemc::test
