// Unit tests of the protocol v1 topic names: building and parsing, valid and invalid ids.
#include "aemc/proto/topics.h"

#include <gtest/gtest.h>

#include <stdexcept>
#include <string>

namespace aemc::proto {
namespace {

TEST(ProtoTopics, BuildsEveryTopicUnderTheDefaultPrefix) {
  const Topics t;
  EXPECT_EQ(t.prefix(), "aemc/v1");
  EXPECT_EQ(t.meas("rotary-1"), "aemc/v1/plant/rotary-1/meas");
  EXPECT_EQ(t.cmd("rotary-1"), "aemc/v1/plant/rotary-1/cmd");
  EXPECT_EQ(t.target("rotary-1"), "aemc/v1/plant/rotary-1/target");
  EXPECT_EQ(t.state("rotary-1"), "aemc/v1/plant/rotary-1/state");
  EXPECT_EQ(t.status("rotary-1"), "aemc/v1/plant/rotary-1/status");
  EXPECT_EQ(t.server_status("srv_A"), "aemc/v1/server/srv_A/status");
  EXPECT_EQ(t.plant_filter(TopicKind::kMeas), "aemc/v1/plant/+/meas");
}

TEST(ProtoTopics, CustomPrefix) {
  const Topics t("lab.3/aemc-test/v1");
  EXPECT_EQ(t.meas("m"), "lab.3/aemc-test/v1/plant/m/meas");
  const auto p = t.parse("lab.3/aemc-test/v1/plant/m/target");
  ASSERT_TRUE(p.has_value());
  EXPECT_EQ(p->plant_id, "m");
  EXPECT_EQ(p->kind, TopicKind::kTarget);
}

TEST(ProtoTopics, RejectsBadPrefixesAndIdsWhenBuilding) {
  for (const char* bad : {"", "/aemc", "aemc/", "aemc//v1", "aemc/+/v1", "aemc/#", "$SYS/x", "a b",
                          "aemc/v\xc3\xa9"}) {
    EXPECT_FALSE(is_valid_prefix(bad)) << bad;
    EXPECT_THROW(Topics{bad}, std::invalid_argument) << bad;
  }
  const Topics t;
  EXPECT_THROW(t.meas(""), std::invalid_argument);
  EXPECT_THROW(t.meas("a/b"), std::invalid_argument);
  EXPECT_THROW(t.meas("+"), std::invalid_argument);
  EXPECT_THROW(t.meas(std::string(65, 'a')), std::invalid_argument);
  EXPECT_NO_THROW(t.meas(std::string(64, 'a')));
  EXPECT_THROW(t.server_status("s 1"), std::invalid_argument);
}

TEST(ProtoTopics, ValidIds) {
  EXPECT_TRUE(is_valid_id("a"));
  EXPECT_TRUE(is_valid_id("Az09_-"));
  EXPECT_TRUE(is_valid_id(std::string(64, 'z')));
  for (const std::string& bad :
       {std::string(), std::string(65, 'z'), std::string("a.b"), std::string("a b"),
        std::string("a/b"), std::string("a+"), std::string("#"), std::string("a\n"),
        std::string("\xc3\xa9"), std::string("a\0b", 3)}) {
    EXPECT_FALSE(is_valid_id(bad)) << bad;
  }
}

TEST(ProtoTopics, ParsesEveryKind) {
  for (const TopicKind k : {TopicKind::kMeas, TopicKind::kCmd, TopicKind::kTarget,
                            TopicKind::kState, TopicKind::kStatus, TopicKind::kCheckpoint}) {
    const std::string topic = std::string("aemc/v1/plant/p_1/") + to_string(k);
    const auto p = parse_plant_topic(topic, "aemc/v1");
    ASSERT_TRUE(p.has_value()) << topic;
    EXPECT_EQ(p->plant_id, "p_1");
    EXPECT_EQ(p->kind, k);
    EXPECT_EQ(Topics().plant("p_1", k), topic);
  }
  EXPECT_EQ(Topics().checkpoint("p_1"), "aemc/v1/plant/p_1/checkpoint");
}

TEST(ProtoTopics, ParseRejectsEverythingElse) {
  const char* bad[] = {
      "",
      "aemc/v1",
      "aemc/v1/plant",
      "aemc/v1/plant/",
      "aemc/v1/plant/x",
      "aemc/v1/plant/x/",
      "aemc/v1/plant//meas",
      "aemc/v1/plant/x/measure",
      "aemc/v1/plant/x/Meas",
      "aemc/v1/plant/x/meas/",
      "aemc/v1/plant/x/meas/extra",
      "aemc/v1/plant/x/y/meas",
      "aemc/v1/plant/+/meas",
      "aemc/v1/plant/#",
      "aemc/v1/plant/a b/meas",
      "aemc/v1/plant/a.b/meas",
      "aemc/v10/plant/x/meas",
      "aemc/v2/plant/x/meas",
      "xaemc/v1/plant/x/meas",
      "/aemc/v1/plant/x/meas",
      "aemc/v1/server/x/status",
      "aemc/v1/plants/x/meas",
  };
  for (const char* topic : bad) {
    EXPECT_FALSE(parse_plant_topic(topic, "aemc/v1").has_value()) << topic;
  }
  EXPECT_FALSE(parse_plant_topic(std::string("aemc/v1/plant/x/meas\0", 21), "aemc/v1"));
  EXPECT_FALSE(parse_plant_topic("aemc/v1/plant/" + std::string(65, 'a') + "/meas", "aemc/v1"));
  EXPECT_TRUE(parse_plant_topic("aemc/v1/plant/" + std::string(64, 'a') + "/meas", "aemc/v1"));
  // The prefix must match whole levels.
  EXPECT_FALSE(parse_plant_topic("aemc/v1/plant/x/meas", "aemc/v").has_value());
  EXPECT_FALSE(parse_plant_topic("aemc/v1/plant/x/meas", "aemc/v1/").has_value());
}

}  // namespace
}  // namespace aemc::proto
