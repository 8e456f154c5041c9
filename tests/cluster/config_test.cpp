// OwnershipConfig and EtcdClient options: each bad field refused with its name and value.
#include "aemc/cluster/config.h"

#include <gtest/gtest.h>

#include <functional>

#include "aemc/cluster/etcd_client.h"
#include "aemc/cluster/ownership.h"

namespace aemc::cluster {
namespace {

OwnershipConfig Good() {
  OwnershipConfig c;
  c.etcd_endpoints = {"http://127.0.0.1:2379"};
  c.instance_id = "server-1";
  return c;
}

// The message Validate() throws for `c`, or "" if it accepts it.
std::string Refusal(const OwnershipConfig& c) {
  try {
    c.Validate();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

TEST(OwnershipConfig, DefaultsWithEndpointAndIdAreValid) {
  EXPECT_EQ(Refusal(Good()), "");
  EXPECT_EQ(Good().lease_ttl_s, 2);
}

TEST(OwnershipConfig, BadFieldsAreRefusedByName) {
  struct Case {
    std::function<void(OwnershipConfig&)> edit;
    std::string expected;  // a part of the message
  };
  const Case cases[] = {
      {[](auto& c) { c.lease_ttl_s = 0; }, "cluster.lease_ttl_s = 0:"},
      {[](auto& c) { c.lease_ttl_s = -3; }, "cluster.lease_ttl_s = -3:"},
      {[](auto& c) { c.shards = 0; }, "cluster.shards = 0:"},
      {[](auto& c) { c.shards = 65537; }, "cluster.shards = 65537:"},
      {[](auto& c) { c.etcd_endpoints.clear(); }, "cluster.etcd_endpoints = []:"},
      {[](auto& c) { c.etcd_endpoints.push_back("https://h:1"); },
       "cluster.etcd_endpoints[1] = \"https://h:1\": must start with http://"},
      {[](auto& c) { c.etcd_endpoints = {"http://h"}; },
       "cluster.etcd_endpoints[0] = \"http://h\""},
      {[](auto& c) { c.etcd_endpoints = {"http://h:0"}; }, "cluster.etcd_endpoints[0]"},
      {[](auto& c) { c.etcd_endpoints = {"http://h:2379/v3"}; }, "no path"},
      {[](auto& c) { c.instance_id = ""; }, "cluster.instance_id = \"\":"},
      {[](auto& c) { c.instance_id = "a/b"; }, "cluster.instance_id = \"a/b\":"},
      {[](auto& c) { c.key_prefix = "aemc"; }, "cluster.key_prefix = \"aemc\":"},
      {[](auto& c) { c.key_prefix = "/"; }, "cluster.key_prefix = \"/\":"},
      {[](auto& c) { c.publish_margin_s = -0.1; }, "cluster.publish_margin_s = -0.1:"},
      // 2 s TTL: 0.9 + 0.5 >= 4/3.
      {[](auto& c) { c.publish_margin_s = 0.9; }, "cluster.publish_margin_s = 0.9:"},
      {[](auto& c) { c.request_timeout_ms = 5; }, "cluster.request_timeout_ms = 5:"},
      {[](auto& c) { c.poll_interval_ms = 0; }, "cluster.poll_interval_ms = 0:"},
      {[](auto& c) { c.poll_interval_ms = 2001; }, "cluster.poll_interval_ms = 2001:"},
  };
  for (const Case& k : cases) {
    OwnershipConfig c = Good();
    k.edit(c);
    const std::string why = Refusal(c);
    EXPECT_NE(why.find(k.expected), std::string::npos) << "got: " << why;
    // The instance refuses it too, before any network.
    EXPECT_THROW(Ownership{c}, std::invalid_argument) << k.expected;
  }
}

TEST(EtcdClientOptions, BadOptionsAreRefusedByName) {
  const auto refusal = [](EtcdOptions o) -> std::string {
    try {
      EtcdClient c(std::move(o));
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "";
  };
  EXPECT_NE(refusal({}).find("etcd endpoints: empty"), std::string::npos);
  EXPECT_NE(refusal({{"tcp://x:1"}}).find("endpoints[0] = \"tcp://x:1\""), std::string::npos);
  EtcdOptions zero;
  zero.endpoints = {"http://127.0.0.1:1"};
  zero.request_timeout = std::chrono::milliseconds(0);
  EXPECT_NE(refusal(zero).find("request_timeout = 0 ms"), std::string::npos);
  EXPECT_EQ(EtcdClient::PrefixEnd("/aemc/"), "/aemc0");
  EXPECT_EQ(EtcdClient::PrefixEnd(std::string("a\xff", 2)), "b");
}

}  // namespace
}  // namespace aemc::cluster
