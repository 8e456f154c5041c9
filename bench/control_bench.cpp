// aemc-bench-control: cost of one full update (gains + ESO + prediction + control law) and of
// replaying a late packet, for both models, Euler and ZOH. Google Benchmark prints the figures.
#include <benchmark/benchmark.h>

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
  for (int k = 0; k < 100; ++k) {  // fill the histories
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
  state.SetLabel(std::string(state.range(0) ? "rotary" : "mass") +
                 (state.range(1) ? "/zoh" : "/euler") + (state.range(2) ? "/dynamic" : "/static"));
}
BENCHMARK(BM_FullUpdate)
    ->ArgsProduct({{0, 1}, {0, 1}, {0, 1}})
    ->ArgNames({"rotary", "zoh", "dynamic"});

// A packet `depth` places late: insert + replay of `depth` ESO steps, then a command.
void BM_LateReplay(benchmark::State& state) {
  const int depth = static_cast<int>(state.range(0));
  ControllerConfig cfg = Config(false, Discretization::kZoh, EsoKind::kStatic);
  cfg.history_capacity = 64;
  ControllerUnit unit(cfg);
  MeasurementIn m;
  m.y = VecY::Constant(1, 0.0);
  std::int64_t t = 0;
  std::uint64_t seq = 0;
  for (int k = 0; k < 100; ++k) {
    m.t_us = t += 40'000;
    unit.Feed(m);
    unit.CommandAt(t + 830'000, 0.04, ++seq);
  }
  for (auto _ : state) {
    // Two new stamps; the first arrives after the next `depth` ones.
    state.PauseTiming();
    const std::int64_t late_t = t + 20'000;
    for (int k = 0; k < depth; ++k) {
      m.t_us = t += 40'000;
      unit.Feed(m);
    }
    state.ResumeTiming();
    m.t_us = late_t;
    const FeedResult r = unit.Feed(m);
    benchmark::DoNotOptimize(r);
    const CommandOut out = unit.CommandAt(t + 830'000, 0.04, ++seq);
    benchmark::DoNotOptimize(out.u);
  }
}
BENCHMARK(BM_LateReplay)->Arg(1)->Arg(5)->Arg(20)->ArgName("depth");

}  // namespace
}  // namespace aemc::control

BENCHMARK_MAIN();
