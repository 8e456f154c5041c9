// MQTT topic names of protocol v1: building them and parsing plant topics.
#pragma once

#include <optional>
#include <string>
#include <string_view>

namespace aemc::proto {

/// Default topic prefix.
inline constexpr std::string_view kDefaultPrefix = "aemc/v1";

/// The per-plant topics, {prefix}/plant/{id}/{kind}.
enum class TopicKind { kMeas, kCmd, kTarget, kState, kStatus, kCheckpoint };

/// Last topic level: "meas", "cmd", "target", "state", "status", "checkpoint".
const char* to_string(TopicKind kind) noexcept;

/// True for a plant or server id: 1 to 64 characters from [A-Za-z0-9_-].
bool is_valid_id(std::string_view id) noexcept;

/// True for a topic prefix: one or more '/'-separated levels, each 1+ characters from
/// [A-Za-z0-9_.-] (so no wildcards, no '$' system topics, no empty levels).
bool is_valid_prefix(std::string_view prefix) noexcept;

/// A plant topic taken apart.
struct PlantTopic {
  std::string plant_id;
  TopicKind kind = TopicKind::kMeas;
};

/// Parses {prefix}/plant/{id}/{kind}. nullopt when the topic has another prefix or shape, the
/// id is not valid (is_valid_id) or the kind is not one of TopicKind. Never throws.
std::optional<PlantTopic> parse_plant_topic(std::string_view topic, std::string_view prefix);

/// Builds the topics of one prefix.
class Topics {
 public:
  /// @throws std::invalid_argument if !is_valid_prefix(prefix), naming the prefix.
  explicit Topics(std::string prefix = std::string(kDefaultPrefix));

  const std::string& prefix() const noexcept { return prefix_; }

  /// {prefix}/plant/{plant_id}/{kind}. @throws std::invalid_argument if the id is not valid.
  std::string plant(std::string_view plant_id, TopicKind kind) const;
  std::string meas(std::string_view plant_id) const { return plant(plant_id, TopicKind::kMeas); }
  std::string cmd(std::string_view plant_id) const { return plant(plant_id, TopicKind::kCmd); }
  std::string target(std::string_view plant_id) const {
    return plant(plant_id, TopicKind::kTarget);
  }
  std::string state(std::string_view plant_id) const { return plant(plant_id, TopicKind::kState); }
  std::string status(std::string_view plant_id) const {
    return plant(plant_id, TopicKind::kStatus);
  }
  /// The session checkpoint (retained, with message expiry; docs/protocol.md "Checkpoint").
  std::string checkpoint(std::string_view plant_id) const {
    return plant(plant_id, TopicKind::kCheckpoint);
  }

  /// {prefix}/server/{server_id}/status. @throws std::invalid_argument if the id is not valid.
  std::string server_status(std::string_view server_id) const;

  /// Subscription filter for one kind over all plants: {prefix}/plant/+/{kind}.
  std::string plant_filter(TopicKind kind) const;

  /// parse_plant_topic(topic, prefix()).
  std::optional<PlantTopic> parse(std::string_view topic) const {
    return parse_plant_topic(topic, prefix_);
  }

 private:
  std::string prefix_;
};

}  // namespace aemc::proto
