// CommandIntake: topic, retained flag and codec verdict, counted per reason.
#include "aemc/plant_sdk/command_intake.h"

#include <utility>

#include "aemc/proto/loop_messages.h"
#include "aemc/proto/reject.h"

namespace aemc::plant_sdk {

CommandIntake::CommandIntake(std::string cmd_topic, proto::Limits limits)
    : topic_(std::move(cmd_topic)), limits_(limits) {
  for (proto::Reject r : proto::kAllRejects) rejected_[proto::to_string(r)] = 0;
  rejected_["retained"] = 0;
  rejected_["wrong_topic"] = 0;
}

CommandIntake::Verdict CommandIntake::Reject(const char* reason, std::string detail) {
  ++rejected_[reason];
  ++rejected_total_;
  Verdict v;
  v.reason = reason;
  v.detail = std::move(detail);
  return v;
}

CommandIntake::Verdict CommandIntake::Take(const mqtt::Message& m) {
  ++received_;
  if (m.topic != topic_) {
    return Reject("wrong_topic",
                  "message on topic \"" + Printable(m.topic) + "\", expected \"" + topic_ + "\"");
  }
  if (m.retained) return Reject("retained", "a retained command is stale by construction");
  proto::DecodeResult<proto::Cmd> r = proto::decode_cmd(m.payload, limits_);
  if (!r.ok()) return Reject(proto::to_string(r.error().reason), proto::to_string(r.error()));
  ++decoded_;
  Verdict v;
  v.command = proto::ToLoop(r.value());
  return v;
}

std::string Printable(const std::string& s) {
  std::string out;
  for (char ch : s) {
    if (out.size() >= 120) {
      out += "...";
      break;
    }
    const auto c = static_cast<unsigned char>(ch);
    if (c >= 0x20 && c < 0x7f) {
      out += ch;
    } else {
      static const char kHex[] = "0123456789abcdef";
      out += "\\x";
      out += kHex[c >> 4];
      out += kHex[c & 15];
    }
  }
  return out;
}

}  // namespace aemc::plant_sdk
