// libFuzzer target for the daemon's session entry point, server::Engine::Handle(), on a config
// of one mass plant ("mass", stamp timing, a command horizon) and one rotary plant ("rotary",
// 16-bit hardware counter), restart detection off (resync_after_rejects 0).
//
// Input: a sequence of records, each
//   byte 0      selector: bits 0-2 the message kind (below), bit 3 retained
//   bytes 1-2   time since the previous record, little endian, in units of 100 us
//   bytes 3-4   payload length n, little endian (cut to what is left of the input)
//   n bytes     payload
// Kinds: 0 mass meas, 1 mass target, 2 rotary meas, 3 rotary target, 4 meas of an undeclared
// plant, 5 a topic the server does not serve (the mass plant's cmd), 6 Engine::Tick (no payload
// used), 7 the payload is "<topic>\n<payload>" (any topic). A tail shorter than a header is
// ignored. Each input runs on a fresh Engine, so a crash reproduces from its input alone.
//
// Checked for every record, besides no crash and no sanitizer report:
//  - a measurement for a declared plant is counted as received and then either processed or
//    rejected under exactly one reason; a target is received and rejected at most once;
//  - rejected (by the plant's counters) or not routed to a plant (unknown_plant, unknown_topic):
//    nothing is published and no session state changes (estimate, last stamp and interval,
//    eigenvalues, reference target, learned delay, command seqs);
//  - a message for one plant never changes the other plant's session;
//  - every publication is a message the protocol codec accepts, and commands are numbered +1.
#include <spdlog/spdlog.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <string>
#include <string_view>
#include <vector>

#include "aemc/proto/codec.h"
#include "aemc/server/config.h"
#include "aemc/server/engine.h"

namespace {

using aemc::server::Counter;
using aemc::server::Engine;
using aemc::server::Outbox;
using aemc::server::PlantSession;
using aemc::server::Publication;

const char kConfig[] = R"({
  "server_id": "fuzz", "topic_prefix": "aemc/v1", "workers": 1,
  "state_rate_hz": 50, "counters_log_period_s": 0,
  "plants": [
    {"id": "mass",
     "controller": {
       "model": {"kind": "mass", "mass_kg": 50.0},
       "eso": {"kind": "static", "eigenvalues_rad_s": [-2.5, -3.0, -3.5]},
       "control": {"eigenvalues_rad_s": [-0.8, -1.0], "u_min": [-200.0], "u_max": [200.0]},
       "reference": {"v_max": 0.5, "a_max": 0.2},
       "interval": {"min_interval_s": 1e-4, "max_interval_s": 2.0},
       "history_capacity": 16, "command_capacity": 32, "resync_after_rejects": 0},
     "timing": {"mode": "stamp"},
     "execution": {"mode": "on_measurement"},
     "command": {"valid_us": 300000, "apply_margin_us": 20000, "horizon_steps": 3,
                 "safe_u": [0.0]},
     "max_payload_bytes": 1024},
    {"id": "rotary",
     "controller": {
       "model": {"kind": "rotary", "inertia_kg_m2": 0.01},
       "eso": {"kind": "dynamic", "mapping": "euler", "gamma_max": 1.0,
               "eigenvalues_rad_s": [-20.0, -25.0, -30.0, -35.0]},
       "control": {"mapping": "euler", "gamma_max": 1.0, "eigenvalues_rad_s": [-8.0, -10.0],
                   "u_min": [-0.5], "u_max": [0.5]},
       "reference": {"v_max": 20.0, "a_max": 50.0},
       "interval": {"min_interval_s": 1e-4, "max_interval_s": 3.0},
       "history_capacity": 16, "command_capacity": 32, "resync_after_rejects": 0},
     "timing": {"mode": "counter", "counter_bits": 16, "tick_s": 1e-4},
     "execution": {"mode": "on_measurement"},
     "command": {"valid_us": 200000}}
  ]
})";

[[noreturn]] void Fail(const std::string& what, std::size_t record, std::string_view topic,
                       std::string_view payload) {
  std::fprintf(stderr, "fuzz_session: record %zu on %.*s: %s\n  payload: %.*s\n", record,
               static_cast<int>(topic.size()), topic.data(), what.c_str(),
               static_cast<int>(payload.size()), payload.data());
  std::abort();
}

void AppendDoubles(const double* p, std::size_t n, std::vector<double>* out) {
  out->insert(out->end(), p, p + n);
}

// Everything a rejected input must leave untouched; doubles compared bit for bit.
struct Snapshot {
  std::vector<double> values;
  std::vector<std::int64_t> ints;
  std::map<std::string, std::uint64_t> counters;
  std::uint64_t rejected = 0;

  static Snapshot Of(const PlantSession& s) {
    Snapshot n;
    const auto& u = s.unit();
    const aemc::control::VecX x = u.estimate();
    AppendDoubles(x.data(), static_cast<std::size_t>(x.size()), &n.values);
    n.values.push_back(u.last_interval_s());
    for (const auto& l : {u.eso_eigenvalues(), u.control_eigenvalues()}) {
      for (Eigen::Index i = 0; i < l.size(); ++i) {
        n.values.push_back(l(i).real());
        n.values.push_back(l(i).imag());
      }
    }
    n.values.push_back(u.initialized() ? u.reference().target() : 0.0);
    n.values.push_back(s.delay().loop_delay_s());
    n.ints = {u.initialized() ? 1 : 0,
              u.last_stamp_us(),
              s.delay().learned() ? 1 : 0,
              s.delay().offset_down_us(),
              static_cast<std::int64_t>(s.last_command_seq()),
              static_cast<std::int64_t>(s.next_command_seq()),
              static_cast<std::int64_t>(u.counters().commands)};
    s.counters().ForEach([&](const char* name, std::uint64_t v) { n.counters[name] = v; });
    n.rejected = s.counters().rejected();
    return n;
  }

  bool SameState(const Snapshot& o) const {
    return ints == o.ints && values.size() == o.values.size() &&
           (values.empty() ||
            std::memcmp(values.data(), o.values.data(), values.size() * sizeof(double)) == 0);
  }
};

std::uint64_t Delta(const Snapshot& a, const Snapshot& b, Counter c) {
  const char* name = aemc::server::Name(c);
  return b.counters.at(name) - a.counters.at(name);
}

bool Summary() {
  static const bool on = std::getenv("AEMC_FUZZ_SESSION_SUMMARY") != nullptr;
  return on;
}

const aemc::server::ServerConfig& Config() {
  static const aemc::server::ServerConfig c =
      aemc::server::ParseServerConfig(nlohmann::json::parse(kConfig));
  return c;
}

void CheckPublications(const Outbox& out, Engine& engine, const std::vector<Snapshot>& before,
                       std::size_t record, std::string_view topic, std::string_view payload) {
  aemc::proto::Limits limits;  // one output, one input, the codec's horizon limit
  std::vector<std::uint64_t> next(engine.size());
  for (std::size_t i = 0; i < engine.size(); ++i) {
    next[i] = static_cast<std::uint64_t>(before[i].ints[5]);
  }
  for (const Publication& p : out) {
    if (p.plant >= engine.size()) Fail("publication of no plant", record, topic, payload);
    const PlantSession& s = engine.session(p.plant);
    if (p.kind == Publication::Kind::kCommand) {
      const auto c = aemc::proto::decode_cmd(p.message.payload, limits);
      if (!c.ok()) {
        Fail("published command rejected by the codec: " + aemc::proto::to_string(c.error()) +
                 ": " + p.message.payload,
             record, topic, payload);
      }
      if (p.message.topic != engine.topics().cmd(s.id())) Fail("command topic", record, topic, payload);
      if (c.value().seq != next[p.plant]) Fail("command seq not +1", record, topic, payload);
      // Outbox slots are reused: nothing of an earlier publication may be left in one.
      const auto expiry_s = static_cast<std::uint32_t>((c.value().valid_us + 999999) / 1000000);
      if (p.message.qos != 0 || p.message.retained || p.message.message_expiry_s != expiry_s) {
        Fail("command qos, retain or expiry", record, topic, payload);
      }
      ++next[p.plant];
    } else {
      const auto st = aemc::proto::decode_state(p.message.payload, limits);
      if (!st.ok()) {
        Fail("published state rejected by the codec: " + aemc::proto::to_string(st.error()) +
                 ": " + p.message.payload,
             record, topic, payload);
      }
      if (p.message.topic != engine.topics().state(s.id())) {
        Fail("state topic", record, topic, payload);
      }
      if (p.message.qos != 0 || p.message.retained || p.message.message_expiry_s != 0) {
        Fail("state qos, retain or expiry", record, topic, payload);
      }
    }
    engine.OnPublished(p, true);
  }
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  spdlog::set_level(spdlog::level::off);  // rejections are logged; not wanted at this rate
  Config();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  Engine engine(Config(), 0);
  if (engine.size() != 2) std::abort();
  const std::string meas[2] = {engine.topics().meas("mass"), engine.topics().meas("rotary")};
  const std::string target[2] = {engine.topics().target("mass"),
                                 engine.topics().target("rotary")};
  const std::string ghost = engine.topics().meas("ghost");
  const std::string foreign = engine.topics().cmd("mass");

  std::int64_t now_us = 1000000;
  std::size_t at = 0;
  Outbox out;  // reused across records, as the server's worker does
  for (std::size_t record = 0; size - at >= 5; ++record) {
    const std::uint8_t sel = data[at];
    const int kind = sel & 7;
    const bool retained = (sel & 8) != 0;
    now_us += 100 * static_cast<std::int64_t>(data[at + 1] | (data[at + 2] << 8));
    std::size_t n = static_cast<std::size_t>(data[at + 3] | (data[at + 4] << 8));
    at += 5;
    if (n > size - at) n = size - at;
    std::string_view payload(reinterpret_cast<const char*>(data + at), n);
    at += n;

    std::string_view topic;
    std::string raw_topic;
    switch (kind) {
      case 0: topic = meas[0]; break;
      case 1: topic = target[0]; break;
      case 2: topic = meas[1]; break;
      case 3: topic = target[1]; break;
      case 4: topic = ghost; break;
      case 5: topic = foreign; break;
      case 6: break;
      default: {
        const std::size_t nl = payload.find('\n');
        raw_topic = std::string(payload.substr(0, nl));
        payload = nl == std::string_view::npos ? std::string_view() : payload.substr(nl + 1);
        topic = raw_topic;
      }
    }

    std::vector<Snapshot> before;
    for (std::size_t i = 0; i < engine.size(); ++i) before.push_back(Snapshot::Of(engine.session(i)));
    const std::uint64_t unknown_before = engine.unknown_plant() + engine.unknown_topic();
    out.Clear();
    if (kind == 6) {
      engine.Tick(now_us, &out);
    } else {
      engine.Handle(topic, payload, now_us, now_us, retained, &out);
    }
    std::vector<Snapshot> after;
    for (std::size_t i = 0; i < engine.size(); ++i) after.push_back(Snapshot::Of(engine.session(i)));
    CheckPublications(out, engine, before, record, topic, payload);
    if (kind == 6) continue;

    // Which plant the message reached, if any (a kind-7 topic may name either, or none).
    int plant = -1;
    bool is_meas = false;
    for (int i = 0; i < 2; ++i) {
      if (topic == meas[i]) {
        plant = i;
        is_meas = true;
      } else if (topic == target[i]) {
        plant = i;
      }
    }
    const std::uint64_t unknown = engine.unknown_plant() + engine.unknown_topic() - unknown_before;
    if (plant < 0) {
      if (unknown != 1) Fail("not routed, yet not counted as unknown", record, topic, payload);
      if (!out.empty()) Fail("an unrouted message published something", record, topic, payload);
      for (std::size_t i = 0; i < engine.size(); ++i) {
        if (!before[i].SameState(after[i]) || before[i].counters != after[i].counters) {
          Fail("an unrouted message changed a session", record, topic, payload);
        }
      }
      continue;
    }
    if (unknown != 0) Fail("a plant's message counted as unknown", record, topic, payload);
    const std::size_t p = static_cast<std::size_t>(plant);
    const std::size_t other = 1 - p;
    if (!before[other].SameState(after[other]) || before[other].counters != after[other].counters) {
      Fail("a message for one plant changed the other", record, topic, payload);
    }
    const Snapshot& b = before[p];
    const Snapshot& a = after[p];
    bool rejected = false;
    if (is_meas) {
      if (Delta(b, a, Counter::kReceived) != 1) Fail("meas not counted once", record, topic, payload);
      const std::uint64_t processed = Delta(b, a, Counter::kProcessed);
      const std::uint64_t reasons = a.rejected - b.rejected;  // rejected_*, too_old, duplicates
      if (processed + reasons != 1) {
        Fail("meas neither processed nor rejected under exactly one reason (processed +" +
                 std::to_string(processed) + ", reasons +" + std::to_string(reasons) + ")",
             record, topic, payload);
      }
      rejected = reasons == 1;
    } else {
      if (Delta(b, a, Counter::kTargetsReceived) != 1) {
        Fail("target not counted once", record, topic, payload);
      }
      const std::uint64_t r = Delta(b, a, Counter::kTargetsRejected);
      if (r > 1) Fail("target rejected twice", record, topic, payload);
      rejected = r == 1;
      if (!out.empty()) Fail("a target published something", record, topic, payload);
    }
    if (rejected) {
      if (!out.empty()) Fail("a rejected input published something", record, topic, payload);
      if (!b.SameState(a)) Fail("a rejected input changed the session", record, topic, payload);
    }
  }
  if (Summary()) {
    // AEMC_FUZZ_SESSION_SUMMARY=1: what each input did (to check the seeds reach their goal).
    for (std::size_t i = 0; i < engine.size(); ++i) {
      const PlantSession& s = engine.session(i);
      std::string line;
      s.counters().ForEach([&](const char* name, std::uint64_t v) {
        if (v != 0) line += " " + std::string(name) + "=" + std::to_string(v);
      });
      std::fprintf(stderr, "%s:%s delay_learned=%d apply_at_offset_us=%lld\n", s.id().c_str(),
                   line.c_str(), s.delay().learned() ? 1 : 0,
                   static_cast<long long>(s.delay().offset_down_us()));
    }
    std::fprintf(stderr, "unknown_plant=%llu unknown_topic=%llu\n",
                 static_cast<unsigned long long>(engine.unknown_plant()),
                 static_cast<unsigned long long>(engine.unknown_topic()));
  }
  return 0;
}
