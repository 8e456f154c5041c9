// The plant's BrokerConfig from JSON and its status messages.
#include "aemc/plant_sdk/broker.h"

#include <cstdint>

#include "aemc/proto/codec.h"
#include "aemc/proto/topics.h"

namespace aemc::plant_sdk {

BrokerConfig ParseBrokerConfig(proto::JsonFields b, const std::string& default_client_id) {
  BrokerConfig br;
  mqtt::ParseBrokerFields(b, default_client_id, &br);
  br.connect_timeout_s =
      static_cast<int>(b.Integer("connect_timeout_s", br.connect_timeout_s, 1, 3600));
  br.connect_wait_s = b.Number("connect_wait_s", br.connect_wait_s, 0.0, 3600.0);
  br.offline_buffer = static_cast<std::size_t>(
      b.Integer("offline_buffer", static_cast<std::int64_t>(br.offline_buffer), 0, 100000));
  br.offline_flush_wait_s = b.Number("offline_flush_wait_s", br.offline_flush_wait_s, 0.0, 60.0);
  b.RejectUnknown();
  return br;
}

mqtt::Message StatusMessage(const std::string& topic_prefix, const std::string& plant_id,
                            proto::Status::State state, const std::string& version) {
  proto::Status s;
  s.state = state;
  s.version = version;
  const proto::Topics topics(topic_prefix);
  return mqtt::Message{topics.status(plant_id), proto::encode(s), 1, true, 0};
}

}  // namespace aemc::plant_sdk
