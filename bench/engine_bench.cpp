// aemc-bench-engine: the daemon's in-process path per message, without MQTT: a measurement
// payload -> Engine::Handle (topic routing, decode, controller, command) -> the command
// payload, over payloads captured from a realistic loop (the shipped config/server.json, first
// plant: Table II mass model, 10-step horizon; sampled every 40 ms, each measurement echoing the
// command in force). Also the codec steps alone, DOM against the reused-buffer forms. Google
// Benchmark prints ns per message.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "aemc/proto/codec.h"
#include "aemc/server/config.h"
#include "aemc/server/engine.h"

namespace aemc::server {
namespace {

constexpr std::int64_t kPeriodUs = 40000;
constexpr std::int64_t kClockOffsetUs = -3000000;  // plant clock behind the server's
constexpr std::int64_t kUplinkUs = 2000;
constexpr std::int64_t kDownlinkUs = 2000;
constexpr int kCaptured = 2000;  // 80 s of loop

// The shipped config, its first plant answering every measurement (the load case; the file
// runs it periodically), with its 10-step horizon; no states or counter logs (timed work).
ServerConfig BenchConfig() {
  std::ifstream in(AEMC_SOURCE_DIR "/config/server.json");
  nlohmann::json j = nlohmann::json::parse(in);
  j["plants"][0]["execution"] = {{"mode", "on_measurement"}};
  j["state_rate_hz"] = 0;
  j["counters_log_period_s"] = 0;
  return ParseServerConfig(j);
}

struct Captured {
  std::string topic;
  std::vector<std::string> payloads;
  std::vector<std::int64_t> recv_us;
};

// Runs the loop once with an engine, the plant applying each command on arrival and echoing
// the one in force at its next sample; keeps the measurement payloads.
Captured Capture(const ServerConfig& config) {
  Engine engine(config, 0, 1);
  Captured cap;
  cap.topic = engine.topics().meas(config.plants.at(0).id);
  Outbox out;
  std::optional<proto::Applied> applied;
  std::int64_t pending_at_us = -1;  // plant time the newest command takes effect
  std::uint64_t pending_seq = 0;
  double y = 0.0, v = 0.0, u = 0.0;
  for (int k = 1; k <= kCaptured; ++k) {
    const std::int64_t t_us = 5000000 + k * kPeriodUs;
    if (pending_at_us >= 0 && pending_at_us <= t_us) {
      applied = proto::Applied{pending_seq, pending_at_us};
      pending_at_us = -1;
    }
    // The mass itself, crudely: enough for plausible, varying outputs.
    v += u / 50.0 * 0.04;
    y += v * 0.04;
    proto::Meas m;
    m.seq = static_cast<std::uint64_t>(k);
    m.t_us = t_us;
    m.y = {y + 0.001 * std::sin(k * 0.37)};
    m.applied = applied;
    const std::string payload = proto::encode(m);
    const std::int64_t recv = t_us - kClockOffsetUs + kUplinkUs;
    out.Clear();
    engine.Handle(cap.topic, payload, recv, recv + 20, false, &out);
    for (const Publication& p : out) {
      engine.OnPublished(p, true);
      if (p.kind != Publication::Kind::kCommand) continue;
      const auto c = proto::decode_cmd(p.message.payload, proto::Limits{});
      if (!c.ok()) continue;
      pending_seq = c.value().seq;
      pending_at_us =
          std::max<std::int64_t>(c.value().apply_at_us, recv + 20 + kClockOffsetUs + kDownlinkUs);
      u = c.value().u.at(0);
    }
    cap.payloads.push_back(payload);
    cap.recv_us.push_back(recv);
  }
  return cap;
}

void BM_EngineHandle(benchmark::State& state) {
  const ServerConfig config = BenchConfig();
  const Captured cap = Capture(config);
  auto engine = std::make_unique<Engine>(config, 0, 1);
  Outbox out;  // reused, as the server's worker does
  std::size_t i = 0;
  std::uint64_t commands = 0;
  for (auto _ : state) {
    if (i == cap.payloads.size()) {  // the loop again, from a fresh engine
      state.PauseTiming();
      engine = std::make_unique<Engine>(config, 0, 1);
      i = 0;
      state.ResumeTiming();
    }
    out.Clear();
    engine->Handle(cap.topic, cap.payloads[i], cap.recv_us[i], cap.recv_us[i] + 20, false, &out);
    for (const Publication& p : out) {
      engine->OnPublished(p, true);
      commands += p.kind == Publication::Kind::kCommand;
    }
    benchmark::DoNotOptimize(out.begin());
    ++i;
  }
  state.counters["commands_per_msg"] =
      benchmark::Counter(static_cast<double>(commands) / static_cast<double>(state.iterations()));
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()));
}
BENCHMARK(BM_EngineHandle);

void BM_DecodeMeasDom(benchmark::State& state) {
  const Captured cap = Capture(BenchConfig());
  proto::Limits limits;
  std::size_t i = 0;
  for (auto _ : state) {
    auto r = proto::decode_meas(cap.payloads[i], limits);
    benchmark::DoNotOptimize(r);
    i = (i + 1) % cap.payloads.size();
  }
}
BENCHMARK(BM_DecodeMeasDom);

void BM_DecodeMeasReused(benchmark::State& state) {
  const Captured cap = Capture(BenchConfig());
  proto::Limits limits;
  proto::Meas m;
  proto::DecodeError err;
  std::size_t i = 0;
  for (auto _ : state) {
    const bool ok = proto::decode_meas(cap.payloads[i], limits, &m, &err);
    benchmark::DoNotOptimize(ok);
    benchmark::DoNotOptimize(m.y.data());
    i = (i + 1) % cap.payloads.size();
  }
}
BENCHMARK(BM_DecodeMeasReused);

proto::Cmd SomeCommand() {
  proto::Cmd c;
  c.seq = 1765000000123456;
  c.in_reply_to = 1234;
  c.t_us = 98765432101;
  c.apply_at_us = 95765432101;
  c.u = {-12.345678901234567};
  c.valid_us = 300000;
  return c;
}

// Argument: horizon steps (0, or the shipped config's 10).
proto::Cmd CommandWithHorizon(std::int64_t steps) {
  proto::Cmd c = SomeCommand();
  if (steps > 0) {
    proto::Horizon h;
    h.dt_us = kPeriodUs;
    for (std::int64_t k = 0; k < steps; ++k)
      h.u.push_back({-12.3456789 + 0.731 * static_cast<double>(k)});
    c.horizon = h;
  }
  return c;
}

void BM_EncodeCmdDom(benchmark::State& state) {
  // The nlohmann DOM that encode() built before, for comparison.
  proto::Cmd c = CommandWithHorizon(state.range(0));
  for (auto _ : state) {
    nlohmann::json j = {{"v", proto::kVersion},  {"seq", c.seq}, {"in_reply_to", c.in_reply_to},
                        {"t_us", c.t_us},        {"u", c.u},     {"apply_at_us", c.apply_at_us},
                        {"valid_us", c.valid_us}};
    if (c.horizon) j["horizon"] = {{"dt_us", c.horizon->dt_us}, {"u", c.horizon->u}};
    std::string s = j.dump();
    benchmark::DoNotOptimize(s.data());
    ++c.seq;
  }
}
BENCHMARK(BM_EncodeCmdDom)->Arg(0)->Arg(10);

void BM_EncodeCmdReused(benchmark::State& state) {
  proto::Cmd c = CommandWithHorizon(state.range(0));
  std::string buf;
  for (auto _ : state) {
    proto::encode(c, &buf);
    benchmark::DoNotOptimize(buf.data());
    ++c.seq;
  }
}
BENCHMARK(BM_EncodeCmdReused)->Arg(0)->Arg(10);

}  // namespace
}  // namespace aemc::server

BENCHMARK_MAIN();
