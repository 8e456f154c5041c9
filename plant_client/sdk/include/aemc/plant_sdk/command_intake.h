// Inbound messages on a plant's command topic -> loop commands: the topic, the retained flag
// and the codec's verdict, every bad message counted under its reason and otherwise ignored.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>

#include "aemc/loop/messages.h"
#include "aemc/mqtt/transport.h"
#include "aemc/proto/codec.h"

namespace aemc::plant_sdk {

/// One per plant, on the thread that handles its commands (not thread-safe).
class CommandIntake {
 public:
  /// The verdict on one message: a command, or the reason and a description of the rejection.
  struct Verdict {
    std::optional<loop::Command> command;
    std::string reason;  ///< a proto::Reject name, "retained" or "wrong_topic"; empty if taken
    std::string detail;
  };

  /// `limits` sizes the decoder (nu, max_horizon, payload size): commands of other sizes are
  /// rejected by the codec (wrong_size, ...).
  CommandIntake(std::string cmd_topic, proto::Limits limits);

  /// Decodes `m`: a message on another topic is wrong_topic, a retained one is stale by
  /// construction (retained), the rest as the codec says.
  Verdict Take(const mqtt::Message& m);

  std::uint64_t received() const { return received_; }  ///< every message taken
  std::uint64_t decoded() const { return decoded_; }    ///< of which commands
  /// Rejections per reason (every reason present, 0 when none); received = decoded + total.
  const std::map<std::string, std::uint64_t>& rejected() const { return rejected_; }
  std::uint64_t rejected_total() const { return rejected_total_; }
  const std::string& topic() const { return topic_; }

 private:
  Verdict Reject(const char* reason, std::string detail);

  std::string topic_;
  proto::Limits limits_;
  std::uint64_t received_ = 0, decoded_ = 0, rejected_total_ = 0;
  std::map<std::string, std::uint64_t> rejected_;
};

/// Printable ASCII only, cut at 120 characters: for logging text that came from the network.
std::string Printable(const std::string& s);

}  // namespace aemc::plant_sdk
