// Building and parsing the protocol v1 MQTT topic names.
#include "aemc/proto/topics.h"

#include <stdexcept>

namespace aemc::proto {
namespace {

constexpr std::size_t kMaxIdLength = 64;

bool is_id_char(char c) {
  return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' ||
         c == '-';
}

constexpr TopicKind kKinds[] = {TopicKind::kMeas,  TopicKind::kCmd,    TopicKind::kTarget,
                                TopicKind::kState, TopicKind::kStatus, TopicKind::kCheckpoint};

void require_id(std::string_view id, const char* what) {
  if (!is_valid_id(id)) {
    throw std::invalid_argument(std::string(what) + " \"" + std::string(id) +
                                "\" is not valid: 1 to 64 characters from [A-Za-z0-9_-]");
  }
}

}  // namespace

const char* to_string(TopicKind kind) noexcept {
  switch (kind) {
    case TopicKind::kMeas:
      return "meas";
    case TopicKind::kCmd:
      return "cmd";
    case TopicKind::kTarget:
      return "target";
    case TopicKind::kState:
      return "state";
    case TopicKind::kStatus:
      return "status";
    case TopicKind::kCheckpoint:
      return "checkpoint";
  }
  return "unknown";
}

bool is_valid_id(std::string_view id) noexcept {
  if (id.empty() || id.size() > kMaxIdLength) return false;
  for (const char c : id) {
    if (!is_id_char(c)) return false;
  }
  return true;
}

bool is_valid_prefix(std::string_view prefix) noexcept {
  if (prefix.empty() || prefix.front() == '/' || prefix.back() == '/') return false;
  char previous = '/';
  for (const char c : prefix) {
    if (c == '/') {
      if (previous == '/') return false;  // empty level
    } else if (!is_id_char(c) && c != '.') {
      return false;
    }
    previous = c;
  }
  return true;
}

std::optional<PlantTopic> parse_plant_topic(std::string_view topic, std::string_view prefix) {
  constexpr std::string_view kPlant = "/plant/";
  if (topic.size() <= prefix.size() + kPlant.size() || topic.substr(0, prefix.size()) != prefix ||
      topic.substr(prefix.size(), kPlant.size()) != kPlant) {
    return std::nullopt;
  }
  const std::string_view rest = topic.substr(prefix.size() + kPlant.size());
  const auto slash = rest.find('/');
  if (slash == std::string_view::npos) return std::nullopt;
  const std::string_view id = rest.substr(0, slash);
  const std::string_view kind = rest.substr(slash + 1);
  if (!is_valid_id(id)) return std::nullopt;
  for (const TopicKind k : kKinds) {
    if (kind == to_string(k)) return PlantTopic{std::string(id), k};
  }
  return std::nullopt;
}

Topics::Topics(std::string prefix) : prefix_(std::move(prefix)) {
  if (!is_valid_prefix(prefix_)) {
    throw std::invalid_argument("topic prefix \"" + prefix_ +
                                "\" is not valid: '/'-separated non-empty levels of "
                                "[A-Za-z0-9_.-], no leading or trailing '/'");
  }
}

std::string Topics::plant(std::string_view plant_id, TopicKind kind) const {
  require_id(plant_id, "plant id");
  return prefix_ + "/plant/" + std::string(plant_id) + "/" + to_string(kind);
}

std::string Topics::server_status(std::string_view server_id) const {
  require_id(server_id, "server id");
  return prefix_ + "/server/" + std::string(server_id) + "/status";
}

std::string Topics::plant_filter(TopicKind kind) const {
  return prefix_ + "/plant/+/" + to_string(kind);
}

}  // namespace aemc::proto
