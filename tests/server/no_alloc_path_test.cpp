// No heap allocation on the daemon's per-measurement path once warmed up: Engine::Handle from
// topic and payload bytes through decode, the loop core and the controller to the encoded
// command in a reused Outbox, over a closed loop (Table II mass, on-measurement execution,
// echoes) with measurements in order, late and duplicated, without and with a horizon.
//
// Every malloc of the process is counted while armed (this executable's own replacement of the
// C allocator's entry points, forwarding to glibc's), so std:: containers (through operator
// new) and Eigen's own allocations are both caught. Only the Handle() calls are armed: the
// simulated plant, the test's decoding of the commands and gtest allocate freely.
#include <gtest/gtest.h>
#include <spdlog/sinks/ostream_sink.h>
#include <spdlog/spdlog.h>

#include <atomic>
#include <cstddef>
#include <cstdlib>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "aemc/server/engine.h"
#include "server_test_util.h"

// AddressSanitizer owns the allocator in the sanitizer build: there the loop runs (its
// commands are still checked) but nothing is counted.
#if defined(__SANITIZE_ADDRESS__)
#define AEMC_COUNT_MALLOC 0
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define AEMC_COUNT_MALLOC 0
#endif
#endif
#if !defined(AEMC_COUNT_MALLOC)
#if defined(__GLIBC__)
#define AEMC_COUNT_MALLOC 1
#else
#define AEMC_COUNT_MALLOC 0
#endif
#endif

namespace {
std::atomic<bool> g_armed{false};
std::atomic<long> g_allocations{0};

[[maybe_unused]] void Count() {  // used only where malloc is replaced
  if (g_armed.load(std::memory_order_relaxed))
    g_allocations.fetch_add(1, std::memory_order_relaxed);
}

void Arm() {
  g_allocations.store(0);
  g_armed.store(true);
}

long Disarm() {
  g_armed.store(false);
  return g_allocations.load();
}
}  // namespace

#if AEMC_COUNT_MALLOC
// glibc supports replacing malloc by defining these in the program; its own implementation
// stays reachable under the __libc_ names.
extern "C" {
void* __libc_malloc(std::size_t n);
void* __libc_calloc(std::size_t n, std::size_t size);
void* __libc_realloc(void* p, std::size_t n);
void* __libc_memalign(std::size_t alignment, std::size_t n);
void __libc_free(void* p);

void* malloc(std::size_t n) noexcept {
  Count();
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t size) noexcept {
  Count();
  return __libc_calloc(n, size);
}
void* realloc(void* p, std::size_t n) noexcept {
  Count();
  return __libc_realloc(p, n);
}
void* memalign(std::size_t alignment, std::size_t n) noexcept {
  Count();
  return __libc_memalign(alignment, n);
}
void* aligned_alloc(std::size_t alignment, std::size_t n) noexcept {
  Count();
  return __libc_memalign(alignment, n);
}
int posix_memalign(void** out, std::size_t alignment, std::size_t n) noexcept {
  Count();
  void* p = __libc_memalign(alignment, n);
  if (p == nullptr) return 12;  // ENOMEM
  *out = p;
  return 0;
}
void free(void* p) noexcept { __libc_free(p); }
}
#endif

namespace aemc::server {
namespace {

using testing::Config;
using testing::ConfigJson;
using testing::LoopSim;

// Longer than std::string's inline buffer (15 characters): a copy of the id or of a topic made
// on the path would allocate.
constexpr char kPlantId[] = "a-plant-id-longer-than-the-inline-buffer";
constexpr int kWarmUp = 500;  // histories fill, the seq window wraps, buffers reach full size
constexpr int kCounted = 2000;

// One engine (two plants, the driven one with a long id) and the simulated plant, closing the
// loop through the published commands.
class ClosedLoop {
 public:
  explicit ClosedLoop(int horizon_steps, bool periodic = false) {
    nlohmann::json j = ConfigJson({"p1", kPlantId});
    for (auto& p : j["plants"]) {
      p["command"]["horizon_steps"] = horizon_steps;
      if (periodic) p["execution"] = {{"mode", "periodic"}, {"period_s", 0.04}};
    }
    engine_ = std::make_unique<Engine>(Config(j), 0, 1);
    topic_ = engine_->topics().meas(kPlantId);
    sim.y = 0.25;
  }

  /// Handles `s` arriving at server time `at_us`; returns the allocations Handle() made.
  long Deliver(const LoopSim::Sample& s, std::int64_t at_us) {
    out_.Clear();
    Arm();
    engine_->Handle(topic_, s.payload, at_us, at_us, false, &out_);
    const long n = Disarm();
    Take();
    return n;
  }
  /// The engine's timed work at now_us; returns the allocations Tick() made.
  long Tick(std::int64_t now_us) {
    out_.Clear();
    Arm();
    engine_->Tick(now_us, &out_);
    const long n = Disarm();
    Take();
    return n;
  }
  long Deliver(const LoopSim::Sample& s) { return Deliver(s, s.recv_us); }

  void SetTarget(double r, std::int64_t now_us) {
    out_.Clear();
    engine_->Handle(engine_->topics().target(kPlantId), R"({"v":1,"r":)" + std::to_string(r) + "}",
                    now_us, now_us, false, &out_);
  }

  /// Any message at server time `at_us`; returns the allocations Handle() made.
  long DeliverRaw(const std::string& topic, const std::string& payload, std::int64_t at_us) {
    out_.Clear();
    Arm();
    engine_->Handle(topic, payload, at_us, at_us, false, &out_);
    const long n = Disarm();
    Take();
    return n;
  }

  void WarmUp() {
    for (int k = 0; k < kWarmUp; ++k) Deliver(sim.Next());
  }

  const PlantSession& session() const { return *engine_->Find(kPlantId); }
  const Engine& engine() const { return *engine_; }
  const std::string& topic() const { return topic_; }
  /// The allocations of Handle()'s convenience form, which copies the publications out.
  long DeliverCopying(const LoopSim::Sample& s) {
    Arm();
    const std::vector<Publication> copied = engine_->Handle(topic_, s.payload, s.recv_us);
    const long n = Disarm();
    for (const Publication& p : copied) {
      engine_->OnPublished(p, true);
      auto c = proto::decode_cmd(p.message.payload, proto::Limits{});
      if (c.ok()) sim.OnCommand(c.value());
    }
    return n;
  }

  LoopSim sim;
  std::size_t commands = 0;
  std::size_t bad_commands = 0;
  std::size_t horizon_columns = 0;  // of the newest command

 private:
  // The published commands reach the simulated plant.
  void Take() {
    for (const Publication& p : out_) {
      engine_->OnPublished(p, true);
      if (p.kind != Publication::Kind::kCommand) continue;
      auto c = proto::decode_cmd(p.message.payload, proto::Limits{});
      if (!c.ok()) {
        ++bad_commands;
        continue;
      }
      horizon_columns = c.value().horizon ? c.value().horizon->u.size() : 0;
      sim.OnCommand(c.value());
      ++commands;
    }
  }

  std::unique_ptr<Engine> engine_;
  std::string topic_;
  Outbox out_;
};

// The default logger writes to a string for the test's duration: what was logged is checked,
// and the console stays quiet.
class CapturedLog {
 public:
  CapturedLog() : previous_(spdlog::default_logger()) {
    auto sink = std::make_shared<spdlog::sinks::ostream_sink_st>(text_);
    spdlog::set_default_logger(std::make_shared<spdlog::logger>("no_alloc", sink));
    spdlog::set_level(spdlog::level::info);
  }
  ~CapturedLog() { spdlog::set_default_logger(previous_); }
  std::string text() const { return text_.str(); }

 private:
  std::shared_ptr<spdlog::logger> previous_;
  std::ostringstream text_;
};

class NoAllocPath : public ::testing::TestWithParam<int> {};

TEST_P(NoAllocPath, MeasurementToCommandAllocatesNothingOnceWarm) {
#if !AEMC_COUNT_MALLOC
  GTEST_SKIP() << "allocations are not counted under AddressSanitizer (or without glibc)";
#endif
  CapturedLog log;
  ClosedLoop loop(GetParam());
  {
    // The counter counts: an allocation made while armed is seen.
    Arm();
    std::string* volatile s = new std::string(100, 'x');
    const long seen = Disarm();
    delete s;
    ASSERT_GE(seen, 1);
  }

  LoopSim::Sample first = loop.sim.Next();
  loop.Deliver(first);
  loop.SetTarget(1.0, first.recv_us + 1000);
  for (int k = 0; k < kWarmUp; ++k) loop.Deliver(loop.sim.Next());
  // Warm the late and duplicate paths too (the controller's replay, the rejection counters).
  {
    const LoopSim::Sample a = loop.sim.Next();
    const LoopSim::Sample b = loop.sim.Next();
    loop.Deliver(b);
    loop.Deliver(a, b.recv_us + 1000);
    loop.Deliver(b, b.recv_us + 2000);
  }
  const std::string warm_log = log.text();
  const PlantCounters& c = loop.session().counters();
  const std::uint64_t processed0 = c.Get(Counter::kProcessed);
  const std::uint64_t late0 = c.Get(Counter::kLateReplayed);
  const std::size_t commands0 = loop.commands;

  long in_order = 0, late = 0;
  int late_n = 0;
  for (int k = 0; k < kCounted; ++k) {
    if (k % 50 == 25) {
      // Out of order: a sample overtaken by the next two, arriving after them.
      const LoopSim::Sample held = loop.sim.Next();
      const LoopSim::Sample n1 = loop.sim.Next();
      const LoopSim::Sample n2 = loop.sim.Next();
      in_order += loop.Deliver(n1) + loop.Deliver(n2);
      late += loop.Deliver(held, n2.recv_us + 500);
      ++late_n;
    } else {
      in_order += loop.Deliver(loop.sim.Next());
    }
  }
  EXPECT_EQ(in_order, 0) << "allocations in " << kCounted << " in-order measurements";
  EXPECT_EQ(late, 0) << "allocations in " << late_n << " late measurements";

  // The loop ran: every measurement accepted and answered, the late ones replayed.
  const std::uint64_t delivered = static_cast<std::uint64_t>(kCounted + 2 * late_n);
  EXPECT_EQ(c.Get(Counter::kProcessed) - processed0, delivered);
  EXPECT_EQ(c.Get(Counter::kLateReplayed) - late0, static_cast<std::uint64_t>(late_n));
  EXPECT_EQ(loop.commands - commands0, delivered);
  EXPECT_EQ(loop.bad_commands, 0u);
  EXPECT_EQ(loop.horizon_columns, static_cast<std::size_t>(GetParam()));
  EXPECT_EQ(loop.session().delay().learned(), true);
  // Nothing is logged for an accepted measurement (the warm-up's duplicate was).
  EXPECT_EQ(log.text(), warm_log);
  // And the count covers Handle(): its copying form is seen to allocate.
  EXPECT_GT(loop.DeliverCopying(loop.sim.Next()), 0);
}

TEST_P(NoAllocPath, UnloggedRejectionsAllocateNothing) {
#if !AEMC_COUNT_MALLOC
  GTEST_SKIP() << "allocations are not counted under AddressSanitizer (or without glibc)";
#endif
  CapturedLog log;
  ClosedLoop loop(GetParam());
  for (int k = 0; k < kWarmUp; ++k) loop.Deliver(loop.sim.Next());
  // A duplicate logs its line (allowed to allocate); those within the next second are only
  // counted. Each is followed by a new measurement, so the rejections are not consecutive
  // (five in a row would be taken for a plant restart).
  LoopSim::Sample previous = loop.sim.Next();
  loop.Deliver(previous);
  loop.Deliver(previous, previous.recv_us + 10);
  long allocations = 0;
  for (int k = 0; k < 20; ++k) {
    const LoopSim::Sample s = loop.sim.Next();
    allocations += loop.Deliver(s);
    allocations += loop.Deliver(previous, s.recv_us + 10);
    previous = s;
  }
  EXPECT_EQ(allocations, 0);
  EXPECT_EQ(loop.session().counters().Get(Counter::kDuplicates), 21u);
  EXPECT_EQ(loop.session().counters().Get(Counter::kResyncs), 0u);
}

// Floods (issue 11 item 4): messages for an undeclared plant (an id longer than the inline
// buffer) and payloads over max_payload_bytes on a served topic cost a look-up, a size check
// and a counter each: nothing is allocated once their first line is logged.
TEST_P(NoAllocPath, FloodsOfUndeclaredPlantsAndOversizedPayloadsAllocateNothing) {
#if !AEMC_COUNT_MALLOC
  GTEST_SKIP() << "allocations are not counted under AddressSanitizer (or without glibc)";
#endif
  CapturedLog log;
  ClosedLoop loop(GetParam());
  loop.WarmUp();
  const std::string ghost = "aemc/v1/plant/" + std::string(kPlantId) + "-undeclared/meas";
  const std::string ghost_payload = loop.sim.Next().payload;
  const std::string oversized(8000, 'x');
  const std::int64_t t = loop.sim.Next().recv_us;
  loop.DeliverRaw(ghost, ghost_payload, t);  // the first of each is logged
  loop.DeliverRaw(loop.topic(), oversized, t);
  long allocations = 0;
  for (int k = 1; k <= 200; ++k) {
    allocations += loop.DeliverRaw(ghost, ghost_payload, t + k);
    allocations += loop.DeliverRaw(loop.topic(), oversized, t + k);
  }
  EXPECT_EQ(allocations, 0);
  EXPECT_EQ(loop.engine().unknown_plant(), 201u);
  EXPECT_EQ(loop.session().counters().Get(Counter::kRejectedTooLarge), 201u);
  // The served plant is answered as before.
  const std::uint64_t processed = loop.session().counters().Get(Counter::kProcessed);
  loop.Deliver(loop.sim.Next());
  EXPECT_EQ(loop.session().counters().Get(Counter::kProcessed), processed + 1);
}

TEST_P(NoAllocPath, PeriodicCommandsAllocateNothingOnceWarm) {
#if !AEMC_COUNT_MALLOC
  GTEST_SKIP() << "allocations are not counted under AddressSanitizer (or without glibc)";
#endif
  CapturedLog log;
  ClosedLoop loop(GetParam(), /*periodic=*/true);
  // Each measurement, then the timer 20 ms later (between two measurements).
  const auto step = [&loop] {
    const LoopSim::Sample s = loop.sim.Next();
    return loop.Deliver(s) + loop.Tick(s.recv_us + 20000);
  };
  for (int k = 0; k < kWarmUp; ++k) step();
  const std::size_t commands0 = loop.commands;
  long allocations = 0;
  for (int k = 0; k < kCounted; ++k) allocations += step();
  EXPECT_EQ(allocations, 0);
  EXPECT_EQ(loop.commands - commands0, static_cast<std::size_t>(kCounted));
  EXPECT_EQ(loop.bad_commands, 0u);
  EXPECT_EQ(loop.horizon_columns, static_cast<std::size_t>(GetParam()));
}

INSTANTIATE_TEST_SUITE_P(Horizon, NoAllocPath, ::testing::Values(0, 10),
                         [](const ::testing::TestParamInfo<int>& i) {
                           return "horizon_steps_" + std::to_string(i.param);
                         });

}  // namespace
}  // namespace aemc::server
