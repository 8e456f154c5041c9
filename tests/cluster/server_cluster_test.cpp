// Three aemc-server processes sharing 30 plants through one etcd, over one mosquitto (both on
// loopback ports the test picks). The plants live in the test: each a real loop::PlantStation
// (the command buffer aemc-plant runs, which takes a command only if its seq is above every seq
// it accepted) on one MQTT connection, measuring at 10 Hz. Every command a plant receives is
// logged with its epoch (cluster::EpochOfSeq) and whether the buffer took it, so the checks are
// made on the plant side:
//
//  - settled: each plant's commands of the last second all carry the epoch of its shard's key
//    in etcd (one owner, the one etcd names), and the shards are spread evenly;
//  - rolling restart of all three (SIGTERM one, start it again, wait until it holds its share,
//    the next): none of the 30 plants falls back (its command in force never runs out of its
//    1 s validity) and no plant takes a command of an older claim than one it has received;
//  - etcd killed and started again on its data dir after 2 s (away longer than the 1 s TTL):
//    the instances withhold commands past their publish deadline, then serve every shard again
//    under the same claims (the leases survive an etcd restart);
//  - SIGSTOP of one instance past its lease, then SIGCONT: no plant takes a command of any of
//    its old claims after it was resumed;
//  - kill -9 of one instance (the one holding the shard of the three aemc-plant processes on
//    the e2e case's mass plant): each of its plants takes a command of a new claim within the
//    TTL (1 s) + 1 s of the kill, warm from the checkpoint; the mass plants have the new
//    owner's command in force within TTL + 1 s + their downlink delay, applied no command after
//    its validity and stayed stable; their tracking rms around the take-over is reported
//    against the steady e2e case's bound, not asserted (above it in about one plant run in
//    ten: the 1.3-1.9 s from the kill to the new owner's command are an open loop on a noisy
//    estimate, docs/cluster.md "Figures");
//  - SIGTERM of one: it exits 0 with its etcd keys gone (released and revoked, not expired) and
//    the last instance takes every plant;
//  - over the whole run, no plant ever takes a command of an older claim than one it has
//    received before (never two owners at once, as far as a plant can tell).
#include <gtest/gtest.h>
#include <signal.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <fstream>
#include <iostream>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "aemc/cluster/etcd_client.h"
#include "aemc/cluster/fencing.h"
#include "aemc/cluster/shards.h"
#include "aemc/loop/plant_station.h"
#include "aemc/mqtt/paho_transport.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/loop_messages.h"
#include "aemc/proto/topics.h"
#include "aemc/test/etcd_server.h"
#include "aemc/test/mosquitto_broker.h"
#include "aemc/test/mqtt_client.h"
#include "aemc/test/subprocess.h"
#include "load_support.h"

namespace aemc {
namespace {

using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

constexpr int kPlants = 30;
// Granted as asked only with etcd's election timeout at 500 ms or less (SetUp). The publish
// deadline is then the last keep-alive sent + 0.7 s (margin 0.3 s), 0.37 s after the next
// keep-alive is due (TTL / 3); request timeout 300 ms (margin + timeout < 2/3 TTL).
constexpr int kLeaseTtlS = 1;
constexpr int kShards = 32;
constexpr int kInstances = 3;
constexpr auto kSamplePeriod = 100ms;  // 10 Hz per plant
const char* const kPrefix = "aemc/v1";
// Three of the plants are aemc-plant processes on the mass plant of the e2e case
// (config/plant-cil.json, served with config/server.json's controller), for the tracking error
// across the kill -9 take-over; their ids are chosen to share one shard, so that one instance
// holds all three and the kill takes them all over.
constexpr int kMassPlants = 3;
constexpr double kMassTarget = 10.0;    // the e2e case's step [m]
constexpr double kSettleAfterS = 15.0;  // config/plant-cil.json metrics.settle_after_s
constexpr double kDownlinkS = 0.415;    // config/plant-cil.json downlink.delay_s

// "mass<n>" ids, the first kMassPlants of which share the shard of "mass0".
std::vector<std::string> MassPlantIds() {
  std::vector<std::string> ids{"mass0"};
  const int shard = cluster::ShardOf(ids[0], kShards);
  for (int n = 1; static_cast<int>(ids.size()) < kMassPlants; ++n) {
    const std::string id = "mass" + std::to_string(n);
    if (cluster::ShardOf(id, kShards) == shard) ids.push_back(id);
  }
  return ids;
}

nlohmann::json ReadJson(const std::string& file) {
  std::ifstream f(file);
  nlohmann::json j = nlohmann::json::parse(f, nullptr, false);
  if (j.is_discarded()) throw std::runtime_error("cannot read JSON " + file);
  return j;
}

// The tracking bound of the steady e2e case (tests/e2e/e2e.py): 1.5 x the worst tracking rms of
// aemc-sim on config/cil.json over seeds 1..5, 32 s, with the e2e case's 10 ms jitter and 20 %
// bursty loss (the same step, plant and controller; rms from settle_after_s after the step).
double SteadyE2eBound(const test::TempDir& dir) {
  double worst = 0.0;
  for (int seed = 1; seed <= 5; ++seed) {
    const std::string summary = dir.path() + "/sim" + std::to_string(seed) + ".json";
    test::Subprocess sim({AEMC_SIM_EXE, "--config", std::string(AEMC_CONFIG_DIR) + "/cil.json",
                          "--seed", std::to_string(seed), "--quiet", "--summary-json", summary,
                          "--duration", "32", "--jitter", "0.01", "--burst-loss", "0.2"},
                         dir.path() + "/sim" + std::to_string(seed) + ".log");
    if (sim.Wait(std::chrono::milliseconds(60000)) != std::optional<int>(0))
      throw std::runtime_error("aemc-sim failed: " + sim.ReadLog());
    worst = std::max(worst, ReadJson(summary).at("tracking_rms").get<double>());
  }
  return 1.5 * worst;
}

// An aemc-plant trace row (--trace-csv): plant time, true position, the command in force.
struct TraceRow {
  double t_s = 0.0;
  double position = 0.0;
  std::uint64_t applied_seq = 0;  // 0: none in force
};

std::vector<TraceRow> ReadTrace(const std::string& file) {
  std::ifstream f(file);
  std::string line;
  std::getline(f, line);  // t_us,clock_us,seq,position,velocity,y,u,applied_seq,...
  std::vector<TraceRow> rows;
  while (std::getline(f, line)) {
    std::vector<std::string> c;
    std::stringstream ss(line);
    for (std::string cell; std::getline(ss, cell, ',');) c.push_back(cell);
    if (c.size() < 8) continue;
    rows.push_back({std::stod(c[0]) * 1e-6, std::stod(c[3]),
                    c[7].empty() ? 0 : static_cast<std::uint64_t>(std::stoull(c[7]))});
  }
  return rows;
}

struct Received {
  Clock::time_point at;
  std::int64_t epoch = 0;
  bool accepted = false;
};

// The 30 plants: one connection, a sampling thread, a log of every command received.
class Plants {
 public:
  explicit Plants(const std::string& uri) : topics_(kPrefix), t0_(Clock::now()) {
    for (int i = 0; i < kPlants; ++i) {
      plants_.emplace_back(load::PlantId(i));
      index_[topics_.cmd(plants_.back().id)] = static_cast<std::size_t>(i);
    }
    mqtt::ClientOptions o;
    o.uri = uri;
    o.client_id = "cluster-test-plants";
    transport_ = mqtt::MakePahoTransport(o);
    transport_->SetMessageHandler([this](mqtt::Message&& m) { OnCommand(m); });
    transport_->SetConnectionHandler([](bool, const std::string&) {});
    transport_->Subscribe(std::string(kPrefix) + "/plant/+/cmd", 0);
    transport_->Start();
    if (!transport_->WaitConnected(5s)) throw std::runtime_error("plants: no broker");
    sampler_ = std::thread([this] { Sample(); });
  }
  ~Plants() {
    stop_ = true;
    if (sampler_.joinable()) sampler_.join();
    transport_->Stop(std::nullopt, 1000ms);
  }

  std::vector<std::vector<Received>> Log() const {
    std::lock_guard<std::mutex> lock(mu_);
    std::vector<std::vector<Received>> v;
    for (const auto& p : plants_) v.push_back(p.log);
    return v;
  }
  const std::string& id(int i) const { return plants_[static_cast<std::size_t>(i)].id; }
  // Per plant, how often its buffer's command in force ran out of validity and the safe command
  // took over (plant::CommandBufferCounters::fallbacks): what "the plant fell back" means here.
  std::vector<std::uint64_t> Fallbacks() const {
    std::lock_guard<std::mutex> lock(mu_);
    std::vector<std::uint64_t> v;
    for (const auto& p : plants_) v.push_back(p.station.counters().fallbacks);
    return v;
  }

 private:
  struct Plant {
    explicit Plant(std::string plant_id) : id(std::move(plant_id)) {}
    std::string id;
    loop::PlantStation station{Config(), nullptr};
    double y = 0.05, v = 0.0;  // trivial mass dynamics, as aemc-load's plants
    std::int64_t last_us = 0;
    std::vector<Received> log;
    static loop::StationConfig Config() {
      loop::StationConfig c;
      c.buffer.nu = 1;
      c.buffer.max_horizon = 32;
      return c;
    }
  };

  std::int64_t NowUs() const {
    return std::chrono::duration_cast<std::chrono::microseconds>(Clock::now() - t0_).count();
  }

  void OnCommand(const mqtt::Message& m) {
    const auto it = index_.find(m.topic);
    if (it == index_.end()) return;
    proto::Limits limits;
    const auto r = proto::decode_cmd(m.payload, limits);
    if (!r.ok()) return;
    std::lock_guard<std::mutex> lock(mu_);
    Plant& p = plants_[it->second];
    const plant::SubmitResult res = p.station.OnCommand(proto::ToLoop(r.value()), NowUs());
    p.log.push_back(Received{Clock::now(), cluster::EpochOfSeq(r.value().seq),
                             res == plant::SubmitResult::kAccepted});
  }

  void Sample() {
    auto next = Clock::now();
    while (!stop_) {
      for (auto& p : plants_) {
        std::string topic, payload;
        {
          std::lock_guard<std::mutex> lock(mu_);
          const std::int64_t now = NowUs();
          p.station.Advance(now);
          const double dt = p.last_us > 0 ? static_cast<double>(now - p.last_us) * 1e-6 : 0.0;
          const double a = p.station.input()[0] / 50.0;
          p.y += p.v * dt + 0.5 * a * dt * dt;
          p.v += a * dt;
          p.last_us = now;
          payload =
              proto::encode(proto::ToWire(p.station.Sample(now, control::VecY::Constant(1, p.y))));
          topic = topics_.meas(p.id);
        }
        transport_->Publish(std::move(topic), std::move(payload), 0, false);
      }
      next += kSamplePeriod;
      std::this_thread::sleep_until(next);
    }
  }

  proto::Topics topics_;
  Clock::time_point t0_;
  mutable std::mutex mu_;  // plants_' stations and logs
  std::vector<Plant> plants_;
  std::map<std::string, std::size_t> index_;  // cmd topic -> plant
  std::unique_ptr<mqtt::Transport> transport_;
  std::atomic<bool> stop_{false};
  std::thread sampler_;
};

struct ShardKey {
  std::string owner;  // empty: not held
  std::int64_t epoch = 0;
};

class ServerCluster : public ::testing::Test {
 protected:
  void SetUp() override {
    // etcd grants a lease at least ceil(1.5 x its election timeout) s: 2 s with its default
    // 1000 ms, so the 1 s TTL needs a shorter one (a single member on loopback).
    etcd_.SetRaftTiming(50, 500);
    etcd_.Start();
    broker_.Start();
    etcd_client_ = std::make_unique<cluster::EtcdClient>(
        cluster::EtcdOptions{{etcd_.endpoint()}, 500ms, 250ms});
    plants_ = std::make_unique<Plants>(broker_.uri());
    observer_ = std::make_unique<test::TestMqttClient>(broker_.uri(), "cluster-test-observer");
    observer_->Connect();
    observer_->Subscribe(std::string(kPrefix) + "/server/+/counters", 0);
    for (int k = 0; k < kInstances; ++k) servers_.push_back(StartInstance(k));
    // The mass plants: the e2e case's 10 m step from their start (retained target), no
    // injected impairments (the bound's simulations have the e2e case's jitter and loss).
    for (const std::string& id : mass_ids_) {
      observer_->Publish(std::string(kPrefix) + "/plant/" + id + "/target",
                         nlohmann::json{{"v", 1}, {"r", kMassTarget}}.dump(), 1, true);
    }
    // Seeds 1..3: each sees the noise realisation of `aemc-sim --seed S`, among those the
    // bound is taken over (plant::run_component_seed).
    for (std::size_t j = 0; j < mass_ids_.size(); ++j) {
      const std::string& id = mass_ids_[j];
      mass_plants_.emplace_back(
          std::vector<std::string>{
              AEMC_PLANT_EXE, "--config", std::string(AEMC_CONFIG_DIR) + "/plant-cil.json",
              "--broker", broker_.uri(), "--plant-id", id, "--no-status", "--seed",
              std::to_string(j + 1), "--summary-json", dir_.path() + "/" + id + ".json",
              "--trace-csv", dir_.path() + "/" + id + ".csv"},
          dir_.path() + "/" + id + ".log");
    }
    mass_started_ = Clock::now();
  }

  // Plant time of the mass plants, roughly (their paced loop starts after the process has
  // started and connected; the checks use the exact origin from their summaries).
  double MassPlantTime(Clock::time_point t) const {
    return std::chrono::duration<double>(t - mass_started_).count();
  }

  void TearDown() override {
    if (HasFailure()) {
      for (const auto& s : servers_) {
        const std::string log = s.ReadLog();
        std::cerr << "---- " << s.log_file() << " (end)\n"
                  << log.substr(log.size() > 4000 ? log.size() - 4000 : 0) << "\n";
      }
    }
    for (auto& s : servers_) {
      s.Signal(SIGCONT);
      s.Kill();
    }
    for (auto& p : mass_plants_) p.Kill();
    plants_.reset();
    observer_.reset();
  }

  std::string InstanceId(int k) const { return "s" + std::to_string(k); }

  // Starts instance k (again: each start logs to its own file).
  test::Subprocess StartInstance(int k) {
    load::ServerConfigParams p;
    p.server_id = InstanceId(k);
    p.topic_prefix = kPrefix;
    p.broker_uri = broker_.uri();
    p.plants = kPlants;
    p.workers = 2;
    p.state_rate_hz = 0.0;
    p.counters_log_period_s = 1.0;
    // config/server.json's validity: a plant left without a newer command for 1 s falls back.
    p.valid_us = 1000000;
    nlohmann::json c = nlohmann::json::parse(load::MakeServerConfig(p));
    // The mass plants with the plant entry of config/server.json (periodic at 25 Hz, a 10-step
    // horizon, 1 s validity). A 32-step horizon with 3 s validity, so that the dead owner's plan
    // covers most of the kill -9 take-over, did not track better here (docs/cluster.md).
    const nlohmann::json e2e_plant =
        ReadJson(std::string(AEMC_CONFIG_DIR) + "/server.json").at("plants").at(0);
    for (const std::string& id : mass_ids_) {
      nlohmann::json m = e2e_plant;
      m["id"] = id;
      c["plants"].push_back(m);
    }
    c["cluster"] = {{"etcd_endpoints", {etcd_.endpoint()}},
                    {"shards", kShards},
                    {"lease_ttl_s", kLeaseTtlS},
                    {"publish_margin_s", 0.3},
                    {"request_timeout_ms", 300},
                    {"poll_interval_ms", 100}};
    // Checkpoints at 5 Hz: a new owner warms each plant's session from the last owner's.
    c["checkpoint"] = {{"rate_hz", 5.0}, {"expiry_s", 10.0}, {"wait_s", 2.0}};
    const std::string file = dir_.Write("server" + std::to_string(k) + ".json", c.dump(2));
    const int start = ++starts_[static_cast<std::size_t>(k)];
    return test::Subprocess(
        std::vector<std::string>{AEMC_SERVER_EXE, "--config", file, "--log-level", "info"},
        dir_.path() + "/server" + std::to_string(k) + "." + std::to_string(start) + ".log");
  }

  // The "cluster" object of instance `id`'s newest counters message received after `since`
  // (published every second), waiting up to 5 s; null if none came.
  nlohmann::json ClusterCounters(const std::string& id, Clock::time_point since) {
    const std::string topic = std::string(kPrefix) + "/server/" + id + "/counters";
    const auto m = observer_->WaitFor(
        [&](const test::ReceivedMessage& r) { return r.topic == topic && r.at > since; }, 5000ms);
    if (!m) return nullptr;
    const nlohmann::json j = nlohmann::json::parse(m->payload, nullptr, false);
    return j.is_object() && j.contains("cluster") ? j["cluster"] : nlohmann::json();
  }

  // The shard keys in etcd, by shard.
  std::vector<ShardKey> Owners() {
    std::vector<ShardKey> v(kShards);
    const auto r = etcd_client_->RangePrefix("/aemc/shards/");
    if (!r.ok()) {
      ADD_FAILURE() << r.error;
      return v;
    }
    for (const auto& kv : r->kvs) {
      const int shard = std::stoi(kv.key.substr(std::string("/aemc/shards/").size()));
      if (shard >= 0 && shard < kShards)
        v[static_cast<std::size_t>(shard)] = {kv.value, kv.create_revision};
    }
    return v;
  }

  int ShardOfPlant(int i) const { return cluster::ShardOf(plants_->id(i), kShards); }

  // How often instance k's log says it warmed plant i's session from a checkpoint (the info
  // line of PlantSession::RestorePending), and how often it refused one.
  std::pair<int, int> Restores(int k, int i) const { return Restores(k, plants_->id(i)); }
  std::pair<int, int> Restores(int k, const std::string& id) const {
    const std::string log = servers_[static_cast<std::size_t>(k)].ReadLog();
    const std::string warmed = "plant " + id + ": session warmed from the checkpoint";
    const std::string refused = "plant " + id + ": checkpoint refused";
    const auto count = [&](const std::string& what) {
      int n = 0;
      for (std::size_t at = log.find(what); at != std::string::npos; at = log.find(what, at + 1))
        ++n;
      return n;
    };
    return {count(warmed), count(refused)};
  }

  // Every shard held by one of `live`, evenly (quotas differ by at most one), and every plant's
  // commands received in the last 0.5 s all accepted and of its shard's current epoch.
  bool Settled(const std::set<std::string>& live, std::string* why) {
    const std::vector<ShardKey> owners = Owners();
    std::map<std::string, int> count;
    for (int s = 0; s < kShards; ++s) {
      const ShardKey& k = owners[static_cast<std::size_t>(s)];
      if (live.count(k.owner) == 0) {
        *why = "shard " + std::to_string(s) + " held by \"" + k.owner + "\"";
        return false;
      }
      ++count[k.owner];
    }
    int lo = kShards, hi = 0;
    for (const auto& o : live) {
      lo = std::min(lo, count[o]);
      hi = std::max(hi, count[o]);
    }
    if (hi - lo > 1) {
      *why = "uneven spread " + std::to_string(lo) + ".." + std::to_string(hi);
      return false;
    }
    const auto log = plants_->Log();
    const Clock::time_point since = Clock::now() - 500ms;
    for (int i = 0; i < kPlants; ++i) {
      const std::int64_t epoch = owners[static_cast<std::size_t>(ShardOfPlant(i))].epoch;
      int recent = 0;
      for (const Received& r : log[static_cast<std::size_t>(i)]) {
        if (r.at < since) continue;
        ++recent;
        if (r.epoch != epoch || !r.accepted) {
          *why = plants_->id(i) + " got epoch " + std::to_string(r.epoch) + ", etcd has " +
                 std::to_string(epoch);
          return false;
        }
      }
      if (recent < 2) {
        *why = plants_->id(i) + ": " + std::to_string(recent) + " command(s) in 0.5 s";
        return false;
      }
    }
    return true;
  }

  void WaitSettled(const std::set<std::string>& live, std::chrono::milliseconds timeout) {
    const auto deadline = Clock::now() + timeout;
    std::string why;
    while (!Settled(live, &why)) {
      ASSERT_LT(Clock::now(), deadline) << "not settled: " << why;
      std::this_thread::sleep_for(100ms);
    }
  }

  // Once settled: for one more second, each plant's commands come from exactly one claim, the
  // one etcd names, and at least 5 of them (10 Hz).
  void CheckExactlyOneOwner() {
    const Clock::time_point from = Clock::now();
    std::this_thread::sleep_for(1000ms);
    const std::vector<ShardKey> owners = Owners();
    const auto log = plants_->Log();
    for (int i = 0; i < kPlants; ++i) {
      std::set<std::int64_t> epochs;
      int n = 0;
      for (const Received& r : log[static_cast<std::size_t>(i)]) {
        if (r.at < from) continue;
        epochs.insert(r.epoch);
        n += r.accepted ? 1 : 0;
      }
      EXPECT_EQ(epochs,
                std::set<std::int64_t>{owners[static_cast<std::size_t>(ShardOfPlant(i))].epoch})
          << plants_->id(i);
      EXPECT_GE(n, 5) << plants_->id(i);
    }
  }

  test::TempDir dir_;
  test::EtcdServer etcd_{AEMC_ETCD_EXE};
  test::MosquittoBroker broker_;
  std::unique_ptr<cluster::EtcdClient> etcd_client_;
  std::unique_ptr<Plants> plants_;
  std::unique_ptr<test::TestMqttClient> observer_;  // the servers' counters
  std::vector<test::Subprocess> servers_;
  std::vector<int> starts_ = std::vector<int>(kInstances, 0);
  const std::vector<std::string> mass_ids_ = MassPlantIds();
  std::vector<test::Subprocess> mass_plants_;
  Clock::time_point mass_started_;
};

// Per plant, the commands received from `from` on that carried an older epoch than one the
// plant had received before (in the whole log): a second owner, or a command still in flight
// from the previous one.
std::vector<int> OlderEpochsSince(const std::vector<std::vector<Received>>& log,
                                  Clock::time_point from) {
  std::vector<int> v;
  for (const auto& plant : log) {
    std::int64_t newest = 0;
    int older = 0;
    for (const Received& r : plant) {
      if (r.at >= from && r.epoch < newest) ++older;
      newest = std::max(newest, r.epoch);
    }
    v.push_back(older);
  }
  return v;
}

TEST_F(ServerCluster, OneOwnerPerPlantFencedAcrossPauseTakenOverAfterKillAndTerm) {
  const std::set<std::string> all = {"s0", "s1", "s2"};
  WaitSettled(all, 20000ms);
  CheckExactlyOneOwner();

  // Rolling restart: each instance in turn stopped with SIGTERM (it hands its shards over at
  // once, with their last checkpoints), started again, and given its share back before the
  // next one goes. No plant falls back (its buffer's command in force never runs out of its
  // 1 s validity: no plant goes 1 s without a newer command), and each plant has one owner
  // throughout: it never takes a command of an older claim than one it has received (checked
  // for the whole run at the end), and at most one such command reaches it at all, per plant
  // over the whole restart (one may be on its way out of the previous owner as it lets go).
  {
    const Clock::time_point from = Clock::now();
    const std::vector<std::uint64_t> fallbacks_before = plants_->Fallbacks();
    for (int k = 0; k < kInstances; ++k) {
      const Clock::time_point t = Clock::now();
      auto& server = servers_[static_cast<std::size_t>(k)];
      server.Signal(SIGTERM);
      ASSERT_EQ(server.Wait(5000ms), std::optional<int>(0)) << InstanceId(k) << " on SIGTERM";
      std::set<std::string> others = all;
      others.erase(InstanceId(k));
      WaitSettled(others, 10000ms);
      const double handed_s = std::chrono::duration<double>(Clock::now() - t).count();
      server = StartInstance(k);
      WaitSettled(all, 15000ms);
      spdlog::info(
          "rolling restart: {} stopped, the others settled {:.2f} s after the SIGTERM, "
          "{} back with its share {:.2f} s after it",
          InstanceId(k), handed_s, InstanceId(k),
          std::chrono::duration<double>(Clock::now() - t).count());
    }
    CheckExactlyOneOwner();
    const std::vector<std::uint64_t> fallbacks = plants_->Fallbacks();
    const std::vector<int> older = OlderEpochsSince(plants_->Log(), from);
    int older_total = 0;
    for (const int n : older) older_total += n;
    spdlog::info("rolling restart: {} command(s) of an older claim reached a plant", older_total);
    for (int i = 0; i < kPlants; ++i) {
      const auto u = static_cast<std::size_t>(i);
      EXPECT_EQ(fallbacks[u], fallbacks_before[u])
          << plants_->id(i) << " fell back during the rolling restart";
      EXPECT_LE(older[u], 1) << plants_->id(i) << ": commands of an older claim";
    }
  }

  // etcd restarted: killed (a crash; its data dir stays) and started again on the same ports
  // after 2 s, so it is away for longer than the 1 s lease TTL (2 s + its start-up). Expected,
  // and checked: each instance stops publishing at its publish deadline (last keep-alive sent +
  // TTL - 0.3 s margin), since it cannot tell whether its lease will outlive the outage; etcd
  // keeps the leases on disk and extends each by its TTL when its leader comes back, so the
  // first keep-alive after the restart succeeds, and every instance serves again what it owned,
  // under the same claims (same owner, same epoch per shard). The 30 plants fall back meanwhile
  // (1 s validity; the mass plants are not counted here): an etcd outage longer than
  // TTL - margin - TTL/3 (0.37 s) stops the commands.
  {
    const std::vector<ShardKey> before = Owners();
    std::map<std::string, nlohmann::json> counters_before;
    for (const std::string& id : all) {
      counters_before[id] = ClusterCounters(id, Clock::now() - 1100ms);
      ASSERT_TRUE(counters_before[id].is_object()) << id << ": no counters";
    }
    const std::vector<std::uint64_t> fallbacks_before = plants_->Fallbacks();
    const Clock::time_point down = Clock::now();
    etcd_.Kill();
    std::this_thread::sleep_for(2000ms);
    etcd_.Start();
    const Clock::time_point up = Clock::now();
    WaitSettled(all, 10000ms);
    const Clock::time_point serving = Clock::now();
    const std::vector<ShardKey> after = Owners();
    for (int s = 0; s < kShards; ++s) {
      const auto u = static_cast<std::size_t>(s);
      EXPECT_EQ(after[u].owner, before[u].owner) << "shard " << s;
      EXPECT_EQ(after[u].epoch, before[u].epoch) << "shard " << s;
    }
    for (const std::string& id : all) {
      const nlohmann::json b = counters_before[id], c = ClusterCounters(id, serving);
      ASSERT_TRUE(c.is_object()) << id << ": no counters after the etcd restart";
      EXPECT_EQ(c.value("may_publish", false), true) << id;
      EXPECT_GT(c.value("keepalive_failures", 0) + c.value("poll_failures", 0),
                b.value("keepalive_failures", 0) + b.value("poll_failures", 0))
          << id << " saw no failure while etcd was down";
      EXPECT_GT(c.value("commands_withheld", 0), b.value("commands_withheld", 0))
          << id << " withheld no command past its publish deadline";
      EXPECT_EQ(c.value("leases_lost", 0), b.value("leases_lost", 0)) << id;
    }
    CheckExactlyOneOwner();
    const std::vector<std::uint64_t> fallbacks = plants_->Fallbacks();
    int fell_back = 0;
    for (int i = 0; i < kPlants; ++i) {
      const auto u = static_cast<std::size_t>(i);
      fell_back += fallbacks[u] > fallbacks_before[u] ? 1 : 0;
    }
    spdlog::info(
        "etcd restart: down {:.2f} s (kill to ready); every plant commanded by its "
        "owner again {:.2f} s after etcd was ready; {} of {} plants fell back meanwhile",
        std::chrono::duration<double>(up - down).count(),
        std::chrono::duration<double>(serving - up).count(), fell_back, kPlants);
  }

  // s0 stopped past its lease (1 s), then resumed.
  std::set<std::int64_t> s0_epochs;
  const std::vector<ShardKey> at_pause = Owners();
  for (const ShardKey& k : at_pause) {
    if (k.owner == "s0") s0_epochs.insert(k.epoch);
  }
  ASSERT_FALSE(s0_epochs.empty());
  int s0_plants = 0;
  for (int i = 0; i < kPlants; ++i) {
    s0_plants += at_pause[static_cast<std::size_t>(ShardOfPlant(i))].owner == "s0" ? 1 : 0;
  }
  const Clock::time_point stopped = Clock::now();
  servers_[0].Signal(SIGSTOP);
  // Past its lease: etcd has given all its shards to the others (within ~TTL + etcd's 0.5 s
  // expiry check + a poll; 8 s at most), and they have commanded for half a second since.
  std::this_thread::sleep_for(2000ms);
  const auto s0_holds = [&] {
    for (const ShardKey& k : Owners()) {
      if (k.owner == "s0") return true;
    }
    return false;
  };
  while (s0_holds() && Clock::now() - stopped < 8000ms) std::this_thread::sleep_for(100ms);
  ASSERT_FALSE(s0_holds()) << "s0's shards not taken over 8 s into its pause";
  std::this_thread::sleep_for(500ms);
  const Clock::time_point resumed = Clock::now();
  servers_[0].Signal(SIGCONT);
  WaitSettled(all, 15000ms);
  CheckExactlyOneOwner();
  int taken = 0, received = 0;
  for (const auto& plant : plants_->Log()) {
    for (const Received& r : plant) {
      if (r.at < resumed || s0_epochs.count(r.epoch) == 0) continue;
      ++received;
      taken += r.accepted ? 1 : 0;
    }
  }
  EXPECT_EQ(taken, 0) << "commands of s0's old claims taken after SIGCONT";
  // Withheld at the source too: at most the one command per plant that may have been on its
  // way out at the SIGSTOP (without the publish-time check, a run here had 271: every queued
  // measurement answered; the plants refused them all as stale).
  EXPECT_LE(received, s0_plants) << "s0 published for its old claims after SIGCONT";
  spdlog::info("after SIGCONT: {} command(s) of s0's old claims reached a plant, {} taken",
               received, taken);

  // kill -9 the instance that holds the mass plants' shard (v): each of its plants gets a
  // command of a new claim within TTL + 1 s. Not before the mass plants are 2 s into their
  // tracking window (settle_after_s after the step), so that the window spans the take-over.
  while (MassPlantTime(Clock::now()) < kSettleAfterS + 3.0) std::this_thread::sleep_for(100ms);
  const std::vector<ShardKey> before = Owners();
  const int mass_shard = cluster::ShardOf(mass_ids_[0], kShards);
  const ShardKey mass_before = before[static_cast<std::size_t>(mass_shard)];
  int v = -1;
  for (int k = 0; k < kInstances; ++k) v = InstanceId(k) == mass_before.owner ? k : v;
  ASSERT_GE(v, 0) << "mass plants' shard held by \"" << mass_before.owner << "\"";
  // The other two: t is stopped with SIGTERM next, w serves everything at the end.
  const int w = v == 0 ? 1 : 0, t = v == 2 ? 1 : 2;
  const std::string vid = InstanceId(v), tid = InstanceId(t), wid = InstanceId(w);
  std::vector<int> orphans;
  for (int i = 0; i < kPlants; ++i) {
    if (before[static_cast<std::size_t>(ShardOfPlant(i))].owner == vid) orphans.push_back(i);
  }
  ASSERT_FALSE(orphans.empty());
  std::vector<std::pair<int, int>> restores_before;  // the other two, per orphan
  for (int i : orphans) {
    const auto a = Restores(w, i), b = Restores(t, i);
    restores_before.emplace_back(a.first + b.first, a.second + b.second);
  }
  std::vector<int> mass_restores_before;
  for (const std::string& id : mass_ids_)
    mass_restores_before.push_back(Restores(w, id).first + Restores(t, id).first);
  const Clock::time_point killed = Clock::now();
  servers_[static_cast<std::size_t>(v)].Kill();
  const double kill_plant_s = MassPlantTime(killed);
  const std::chrono::milliseconds bound = std::chrono::seconds(kLeaseTtlS) + 1000ms;  // TTL + 1 s
  std::this_thread::sleep_for(bound + 500ms);
  const auto log_after = plants_->Log();
  double worst_s = 0.0;
  for (int i : orphans) {
    const std::int64_t old_epoch = before[static_cast<std::size_t>(ShardOfPlant(i))].epoch;
    std::optional<Clock::time_point> first;
    for (const Received& r : log_after[static_cast<std::size_t>(i)]) {
      if (r.at >= killed && r.accepted && r.epoch > old_epoch) {
        first = r.at;
        break;
      }
    }
    ASSERT_TRUE(first.has_value()) << plants_->id(i) << " not taken over";
    const auto took = std::chrono::duration_cast<std::chrono::milliseconds>(*first - killed);
    worst_s = std::max(worst_s, static_cast<double>(took.count()) / 1000.0);
    EXPECT_LE(took, bound) << plants_->id(i);
  }
  spdlog::info("kill -9: {} plant(s) of {} taken over, the last {:.2f} s after the kill",
               orphans.size(), vid, worst_s);
  WaitSettled({wid, tid}, 10000ms);
  CheckExactlyOneOwner();
  // Warm, not cold: each orphan's new session started from v's last retained checkpoint (at
  // most 0.2 s older than v's death, 1-2 s before the restore: within max_interval_s 5 s).
  for (std::size_t j = 0; j < orphans.size(); ++j) {
    const int i = orphans[j];
    const auto a = Restores(w, i), b = Restores(t, i);
    EXPECT_GE(a.first + b.first, restores_before[j].first + 1)
        << plants_->id(i) << ": not warmed from " << vid << "'s checkpoint";
    EXPECT_EQ(a.second + b.second, restores_before[j].second) << plants_->id(i);
  }
  for (std::size_t j = 0; j < mass_ids_.size(); ++j) {
    EXPECT_GE(Restores(w, mass_ids_[j]).first + Restores(t, mass_ids_[j]).first,
              mass_restores_before[j] + 1)
        << mass_ids_[j] << ": not warmed from " << vid << "'s checkpoint";
  }

  // SIGTERM t: it releases its shards and revokes its lease on the way out, so etcd has none
  // of its keys as soon as it has exited (a lease left to expire would keep them for at least
  // 1 s - 1/3 s after its last keep-alive), and w takes them over at its next poll.
  const std::vector<ShardKey> before_term = Owners();
  std::vector<int> w_restores_before_term;
  for (int i = 0; i < kPlants; ++i) w_restores_before_term.push_back(Restores(w, i).first);
  const Clock::time_point terminated = Clock::now();
  servers_[static_cast<std::size_t>(t)].Signal(SIGTERM);
  const std::optional<int> code = servers_[static_cast<std::size_t>(t)].Wait(5000ms);
  const auto exit_after =
      std::chrono::duration_cast<std::chrono::milliseconds>(Clock::now() - terminated);
  ASSERT_EQ(code, std::optional<int>(0));
  const auto members = etcd_client_->RangePrefix("/aemc/members/");
  ASSERT_TRUE(members.ok()) << members.error;
  for (const auto& kv : members->kvs) EXPECT_NE(kv.value, tid) << "member key left behind";
  for (const ShardKey& k : Owners()) EXPECT_NE(k.owner, tid) << "shard key left behind";
  WaitSettled({wid}, 10000ms);
  spdlog::info("SIGTERM: {} exited {} ms after the signal with its keys gone", tid,
               exit_after.count());
  // On its way out t published the last checkpoint of every plant it held, and w warmed
  // each of them from one.
  EXPECT_NE(servers_[static_cast<std::size_t>(t)].ReadLog().find(
                "stopping: published the last checkpoint of"),
            std::string::npos);
  for (int i = 0; i < kPlants; ++i) {
    if (before_term[static_cast<std::size_t>(ShardOfPlant(i))].owner != tid) continue;
    EXPECT_GT(Restores(w, i).first, w_restores_before_term[static_cast<std::size_t>(i)])
        << plants_->id(i) << ": " << wid << " did not warm it from " << tid << "'s checkpoint";
  }

  // The mass plants across the kill -9: stopped 7 s after it (SIGTERM: summary and exit 0).
  // Checks: the command of the new claim is in force within TTL + 1 s + the 0.415 s downlink
  // delay (+ 0.2 s for the plant's stop after its SIGTERM, which places the kill in its time) of
  // the kill; no command was applied after its validity (aemc-plant's own count,
  // applied_after_validity); the loop stayed stable (max tracking error < 5 m in the whole
  // tracking window, the simulator's divergence limit, as in tests/e2e/e2e.py). The rms
  // tracking error around the take-over ([kill - 1 s, kill + 6 s]) and over the whole window
  // (from 15 s after the step to the stop) is reported against the steady e2e case's bound
  // (SteadyE2eBound), not asserted. With TTL 1 s the window rms was 0.20-1.51 m in 30
  // plant runs, above the bound in 3 (with TTL 2 s 0.22-1.78 m, above in 7 of 36; with
  // TTL 1 s and the mass plants' commands valid 3 s with a 32-step horizon 0.17-1.96 m, above
  // in 3 of 30); without a take-over of the mass plants (another instance killed) 0.17-0.50 m
  // (docs/cluster.md, "Figures"). The 1.3-1.9 s from the kill to the new owner's command in
  // force are an open loop on the estimate of the moment of the kill, and this plant's sensor
  // noise makes that estimate's error large.
  while (MassPlantTime(Clock::now()) < kill_plant_s + 7.0) std::this_thread::sleep_for(100ms);
  const Clock::time_point plants_stopped = Clock::now();
  for (auto& p : mass_plants_) p.Signal(SIGTERM);
  const double steady_bound = SteadyE2eBound(dir_);
  for (std::size_t j = 0; j < mass_ids_.size(); ++j) {
    const std::string& id = mass_ids_[j];
    ASSERT_EQ(mass_plants_[j].Wait(10000ms), std::optional<int>(0)) << id << " on SIGTERM";
    const nlohmann::json sum = ReadJson(dir_.path() + "/" + id + ".json");
    const nlohmann::json& tr = sum.at("tracking");
    EXPECT_GT(tr.value("samples", 0), 100) << id;
    const double rms = tr.value("rms", 1e9);
    EXPECT_LT(tr.value("max", 1e9), 5.0) << id << ": loop unstable";
    EXPECT_EQ(sum.value("applied_after_validity", -1), 0) << id;
    // The kill in this plant's time: its summary's duration_s is the plant time it covered up
    // to its stop, just after the SIGTERM (pace 1).
    const double kill_s = sum.value("duration_s", 0.0) -
                          std::chrono::duration<double>(plants_stopped - killed).count();
    const std::vector<TraceRow> rows = ReadTrace(dir_.path() + "/" + id + ".csv");
    double sum2 = 0.0, max_e = 0.0;
    int n = 0;
    std::optional<double> in_force;
    for (const TraceRow& r : rows) {
      if (r.t_s >= kill_s - 1.0 && r.t_s <= kill_s + 6.0) {
        const double e = r.position - kMassTarget;
        sum2 += e * e;
        max_e = std::max(max_e, std::abs(e));
        ++n;
      }
      if (!in_force && r.t_s >= kill_s && r.applied_seq != 0 &&
          cluster::EpochOfSeq(r.applied_seq) > mass_before.epoch)
        in_force = r.t_s;
    }
    ASSERT_GT(n, 100) << id;
    const double window_rms = std::sqrt(sum2 / n);
    ASSERT_TRUE(in_force.has_value()) << id << ": no command of a new claim in force";
    EXPECT_LE(*in_force - kill_s, kLeaseTtlS + 1.0 + kDownlinkS + 0.2) << id;
    spdlog::info(
        "{} across the kill -9 (at plant time {:.1f} s): new owner's command in force "
        "{:.2f} s after it; tracking rms {:.3f} m (max {:.3f} m) in [kill - 1, kill + "
        "6] s, {:.3f} m over the window from {:.0f} s; steady e2e bound {:.3f} m ({})",
        id, kill_s, *in_force - kill_s, window_rms, max_e, rms, kSettleAfterS, steady_bound,
        std::max(window_rms, rms) < steady_bound ? "within" : "ABOVE the bound");
  }

  // The whole run: no plant took a command of an older claim than one it had received.
  const auto log = plants_->Log();
  for (int i = 0; i < kPlants; ++i) {
    std::int64_t newest = 0;
    for (const Received& r : log[static_cast<std::size_t>(i)]) {
      if (r.accepted) {
        EXPECT_GE(r.epoch, newest) << plants_->id(i);
      }
      newest = std::max(newest, r.epoch);
    }
  }
}

}  // namespace
}  // namespace aemc
