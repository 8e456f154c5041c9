// aemc-bench-control: cost of one full update (gains + ESO + prediction + control law) with a
// full command history, of replaying a late packet, of a measurement carrying an echo and of a
// command with a horizon, for both models, Euler and ZOH. Google Benchmark prints the figures
// (counters: command and measurement history sizes, replay steps).
#include <benchmark/benchmark.h>

#include <array>
#include <chrono>

#include "aemc/control/controller_unit.h"

namespace aemc::control {
namespace {

ControllerConfig Config(bool rotary, Discretization disc, EsoKind kind) {
  ControllerConfig c;
  c.model = rotary ? MakeRotaryModel(0.01) : MakeMassModel(50.0);
  c.eso.kind = kind;
  c.eso.discretization = disc;
  const EigenMapping map =
      disc == Discretization::kEuler ? EigenMapping::kEulerComplementary : EigenMapping::kExact;
  c.eso.mapping.kind = map;
  c.eso.eigenvalues_rad_s = kind == EsoKind::kStatic
                                ? ContinuousEigenvalues{-4.0, -5.0, -6.0}
                                : ContinuousEigenvalues{-3.0, -4.0, -5.0, -6.0};
  c.law.discretization = disc;
  c.law.mapping.kind = map;
  c.law.eigenvalues_rad_s = {-1.0, -1.5};
  return c;
}

// args: 0 = rotary?, 1 = ZOH?, 2 = dynamic ESO?
void BM_FullUpdate(benchmark::State& state) {
  ControllerUnit unit(Config(state.range(0) != 0,
                             state.range(1) ? Discretization::kZoh : Discretization::kEuler,
                             state.range(2) ? EsoKind::kDynamic : EsoKind::kStatic));
  MeasurementIn m;
  m.y = VecY::Constant(1, 0.0);
  std::int64_t t = 0;
  std::uint64_t seq = 0;
  // Fill both histories: without echoes nothing is confirmed, so nothing is pruned and the
  // command history stays at its capacity (the worst case for the look-ups).
  const std::size_t cap = unit.config().command_capacity;
  for (std::size_t k = 0; k < cap + 10; ++k) {
    m.t_us = t += 40'000;
    unit.Feed(m);
    unit.CommandAt(t + 830'000, 0.04, ++seq);
  }
  for (auto _ : state) {
    m.t_us = t += 40'000 + static_cast<std::int64_t>(seq % 7) * 1000;  // jittered T_i
    m.y(0) = 1e-3 * static_cast<double>(seq % 100);
    unit.Feed(m);
    const CommandOut out = unit.CommandAt(t + 830'000, 0.04, ++seq);
    benchmark::DoNotOptimize(out.u);
  }
  state.counters["commands"] = static_cast<double>(unit.commands().size());
  state.SetLabel(std::string(state.range(0) ? "rotary" : "mass") +
                 (state.range(1) ? "/zoh" : "/euler") + (state.range(2) ? "/dynamic" : "/static"));
}
BENCHMARK(BM_FullUpdate)
    ->ArgsProduct({{0, 1}, {0, 1}, {0, 1}})
    ->ArgNames({"rotary", "zoh", "dynamic"});

// A packet `depth` places late: insert + replay of `depth` ESO steps, then a command, with a
// full command history. Only that is timed (manual time: the in-order packets that make it
// late are fed outside the clock).
void BM_LateReplay(benchmark::State& state) {
  const int depth = static_cast<int>(state.range(0));
  ControllerConfig cfg = Config(false, Discretization::kZoh, EsoKind::kStatic);
  cfg.history_capacity = 64;
  ControllerUnit unit(cfg);
  MeasurementIn m;
  m.y = VecY::Constant(1, 0.0);
  std::int64_t t = 0;
  std::uint64_t seq = 0;
  for (std::size_t k = 0; k < cfg.command_capacity + 10; ++k) {
    m.t_us = t += 40'000;
    unit.Feed(m);
    unit.CommandAt(t + 830'000, 0.04, ++seq);
  }
  int steps = 0;
  for (auto _ : state) {
    // Two new stamps; the first arrives after the next `depth` ones.
    const std::int64_t late_t = t + 20'000;
    for (int k = 0; k < depth; ++k) {
      m.t_us = t += 40'000;
      unit.Feed(m);
      unit.CommandAt(t + 830'000, 0.04, ++seq);
    }
    m.t_us = late_t;
    const auto t0 = std::chrono::steady_clock::now();
    const FeedResult r = unit.Feed(m);
    const CommandOut out = unit.CommandAt(t + 830'000, 0.04, ++seq);
    const auto t1 = std::chrono::steady_clock::now();
    benchmark::DoNotOptimize(r);
    benchmark::DoNotOptimize(out.u);
    steps = r.replay_steps;
    state.SetIterationTime(std::chrono::duration<double>(t1 - t0).count());
  }
  state.counters["replay_steps"] = steps;
  state.counters["commands"] = static_cast<double>(unit.commands().size());
}
BENCHMARK(BM_LateReplay)->Arg(1)->Arg(5)->Arg(20)->ArgName("depth")->UseManualTime();

// One measurement with the plant's echo of the command in force (so the command history is
// confirmed and pruned, as with a real plant) and a command with an 8-step horizon.
void BM_EchoAndHorizon(benchmark::State& state) {
  ControllerUnit unit(Config(false, Discretization::kZoh, EsoKind::kStatic));
  MeasurementIn m;
  m.y = VecY::Constant(1, 0.0);
  std::int64_t t = 0;
  std::uint64_t seq = 0;
  CommandRequest req;
  req.hold_s = 0.04;
  req.valid_us = 400'000;
  req.horizon_steps = static_cast<int>(state.range(0));
  req.horizon_dt_us = 40'000;
  std::array<std::int64_t, 16> planned{};  // apply times by seq
  auto one = [&] {
    m.t_us = t += 40'000 + static_cast<std::int64_t>(seq % 7) * 1000;
    m.y(0) = 1e-3 * static_cast<double>(seq % 100);
    // The command sent 5 updates ago took effect 0.1 ms late.
    ControllerUnit::EchoIn echo;
    const bool has_echo = seq > 5;
    if (has_echo) {
      echo.seq = seq - 5;
      echo.t_us = planned[static_cast<std::size_t>(echo.seq % planned.size())] + 100;
    }
    unit.Feed(m, has_echo ? &echo : nullptr);
    req.seq = ++seq;
    req.t_apply_us = t + 150'000;
    planned[static_cast<std::size_t>(req.seq % planned.size())] = req.t_apply_us;
    return unit.CommandAt(req);
  };
  for (int k = 0; k < 300; ++k) one();
  for (auto _ : state) {
    const CommandOut out = one();
    benchmark::DoNotOptimize(out.u);
  }
  state.counters["commands"] = static_cast<double>(unit.commands().size());
  state.counters["echo_replays"] = static_cast<double>(unit.counters().echo_replays);
}
BENCHMARK(BM_EchoAndHorizon)->Arg(0)->Arg(8)->ArgName("horizon");

}  // namespace
}  // namespace aemc::control

BENCHMARK_MAIN();
