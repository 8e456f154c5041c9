// cluster_member: one Ownership instance in its own process, for the SIGSTOP test. Prints a
// JSON line whenever its view changes: what it may do at `now` (before the step) and events.
// Usage: cluster_member ENDPOINT INSTANCE_ID SHARDS
#include <spdlog/spdlog.h>

#include <cstdio>
#include <nlohmann/json.hpp>
#include <thread>

#include "aemc/cluster/ownership.h"

int main(int argc, char** argv) {
  if (argc != 4) {
    std::fprintf(stderr, "usage: cluster_member ENDPOINT INSTANCE_ID SHARDS\n");
    return 2;
  }
  spdlog::set_level(spdlog::level::warn);
  aemc::cluster::OwnershipConfig c;
  c.etcd_endpoints = {argv[1]};
  c.instance_id = argv[2];
  c.shards = std::atoi(argv[3]);
  c.poll_interval_ms = 100;
  c.request_timeout_ms = 300;
  aemc::cluster::Ownership own(c);
  nlohmann::json last;
  for (;;) {
    const auto now = aemc::cluster::Ownership::Clock::now();
    // The view at `now`, before this step talks to etcd: after a SIGCONT this is what the
    // instance believes on waking up.
    std::vector<int> believed;
    for (int s : own.OwnedShards()) {
      if (own.Owns(s, now)) believed.push_back(s);
    }
    nlohmann::json line = {{"may_publish", own.MayPublish(now)},
                           {"held", own.OwnedShards()},
                           {"owns", believed},
                           {"lease", own.lease_id()}};
    if (line != last) {
      std::printf("%s\n", line.dump().c_str());
      last = line;
    }
    for (const auto& e : own.Step(now)) {
      std::printf("%s\n",
                  nlohmann::json{
                      {"event", e.kind == aemc::cluster::ShardEvent::Kind::kAcquired ? "acquired"
                                                                                     : "released"},
                      {"reason", aemc::cluster::ToString(e.reason)},
                      {"shard", e.shard}}
                      .dump()
                      .c_str());
    }
    std::fflush(stdout);
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}
