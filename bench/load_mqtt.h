// A lean MQTT 5 client for aemc-load's simulated plants: QoS 0 publish and subscribe over one
// blocking TCP socket (TCP_NODELAY) with one reader thread, so the load generator costs little
// next to the daemon and the broker it measures. Not a general client: no QoS 1/2 publishing
// (subscriptions are made with maximum QoS 0, so the broker delivers QoS 0 only), no TLS, no
// reconnect (a lost connection ends the run's traffic on it and is counted).
#pragma once

#include <memory>
#include <string>

#include "aemc/mqtt/transport.h"

namespace aemc::load {

struct RawClientOptions {
  std::string uri = "tcp://127.0.0.1:1883";  ///< tcp:// or mqtt:// host:port
  std::string client_id;
  int keepalive_s = 60;
  bool tcp_nodelay = true;
  int connect_timeout_ms = 10000;  ///< TCP connect, CONNACK and every SUBACK
};

/// The Transport interface over the lean client. Subscribe() before Start(); WaitConnected()
/// returns true only once the CONNACK and every SUBACK have arrived, so the subscriptions are
/// in force when it does. Handlers run on the reader thread. @throws std::invalid_argument for
/// a uri it cannot use.
std::unique_ptr<mqtt::Transport> MakeRawTransport(const RawClientOptions& options);

}  // namespace aemc::load
