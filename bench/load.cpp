// aemc-load: N simulated plants at R Hz over MQTT against aemc-server. Measures the
// measurement-to-command round trip (publish of meas seq k to arrival of the cmd with
// in_reply_to = k), the daemon's CPU per message, what happened to every message, and, in the
// same run and on the same connections, the broker's own echo round trip as the floor.
//
// By default it starts a mosquitto on a free loopback port and aemc-server with a generated
// configuration; --broker and --no-spawn use external ones. Every phase is time-bounded.
#include <signal.h>
#include <sys/prctl.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include "aemc/loop/plant_station.h"
#include "aemc/mqtt/paho_transport.h"
#include "aemc/proto/codec.h"
#include "aemc/proto/loop_messages.h"
#include "aemc/proto/topics.h"
#include "aemc/test/subprocess.h"
#include "load_mqtt.h"
#include "load_support.h"

namespace aemc::load {
namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;

std::int64_t ToUs(Clock::time_point t) {
  return std::chrono::duration_cast<std::chrono::microseconds>(t.time_since_epoch()).count();
}
std::int64_t NowUs() { return ToUs(Clock::now()); }

std::atomic<bool> g_interrupted{false};

// Start-up gate: plant 0 sends a measurement every kProbePeriod until the daemon answers.
constexpr std::size_t kMaxProbes = 240;
constexpr auto kProbePeriod = std::chrono::milliseconds(250);
void OnSignal(int) { g_interrupted = true; }

// Sleeps until `t` in short steps so SIGINT/SIGTERM end a phase early.
void SleepUntil(Clock::time_point t) {
  for (int i = 0; i < 10000000 && !g_interrupted.load(); ++i) {
    const auto now = Clock::now();
    if (now >= t) return;
    std::this_thread::sleep_for(std::min<Clock::duration>(t - now, std::chrono::milliseconds(50)));
  }
}

struct Options {
  int plants = 100;
  double rate_hz = 25.0;
  double duration_s = 10.0;
  double warmup_s = 2.0;
  int plants_per_connection = 100;
  std::string broker;  // empty: spawn a mosquitto
  bool no_spawn = false;
  std::string server;  // empty: aemc-server next to this executable
  int server_pid = 0;
  std::string server_id = "aemc-load";
  std::string prefix = "aemc/v1";
  int workers = 1;
  double state_rate_hz = 1.0;
  double counters_period_s = 10.0;
  double reply_timeout_s = 1.0;
  double echo_rate_hz = 0.0;  // 0: the plants' rate
  std::string mosquitto = "/usr/sbin/mosquitto";
  bool broker_nagle = false;
  std::string server_log_level = "info";
  std::string json_file;
  std::string write_config;
  std::string log_dir;
  std::string client = "lean";  // "lean" (load_mqtt.h) or "paho" (aemc::mqtt, as aemc-plant)
  bool server_watch_undeclared = false;  // the spawned daemon's --watch-undeclared-plants
  // Flood during the window from a connection of its own: at most flood_count messages, evenly
  // at flood_rate_hz (0: spread over the window), none after the window.
  int flood_count = 0;
  std::string flood_kind = "unknown";  // unknown, malformed or oversized (see FloodPayload)
  int flood_bytes = 0;                 // 0: the kind's default size
  double flood_rate_hz = 0.0;
};

// The flood's payload: "unknown" a valid measurement (for undeclared plant ids), "malformed" a
// measurement cut short after a long array (the whole of it is read before the parse fails),
// "oversized" JSON over the daemon's max_payload_bytes (4096 in the generated config).
std::string FloodPayload(const std::string& kind, int bytes) {
  if (kind == "unknown" && bytes <= 0) {
    proto::Meas m;
    m.seq = 1;
    m.t_us = 1000000;
    m.y = {0.0};
    return proto::encode(m);
  }
  const std::size_t n = static_cast<std::size_t>(
      bytes > 0 ? bytes : (kind == "malformed" ? 200 : (kind == "oversized" ? 60000 : 64)));
  if (kind == "malformed") {
    std::string p = "{\"v\":1,\"seq\":1,\"t_us\":1000000,\"y\":[";
    while (p.size() + 4 <= n) p += "0.5,";
    return p;  // no closing bracket or brace
  }
  std::string p = "{\"v\":1,\"pad\":\"";
  if (p.size() + 2 < n) p.append(n - p.size() - 2, 'x');
  return p + "\"}";
}

// One message in flight: a measurement or an echo probe, indexed by seq - 1.
struct Slot {
  std::int64_t sent_us = 0;    // 0: not sent
  std::int64_t recv_us = 0;    // first reply
  std::int64_t server_us = 0;  // the command's t_us: the daemon's send time, same clock
  std::uint32_t replies = 0;
  bool failed = false;  // the transport refused the publish
};

// The plant side of a simulated plant: the real loop::PlantStation (command buffer, echo, seq)
// on the generator's clock, one input, the safe command 0; the dynamics below stay trivial.
loop::StationConfig LoadStationConfig() {
  loop::StationConfig c;
  c.buffer.nu = 1;
  c.buffer.max_horizon = static_cast<std::size_t>(control::kMaxHorizon);
  return c;
}

struct Plant {
  std::string id;
  std::string meas_topic;
  std::size_t conn = 0;
  std::int64_t last_t_us = 0;
  double y = 0.05;  // [m], off the reference so the commands are not all zero
  double v = 0.0;
  loop::PlantStation station{LoadStationConfig(), nullptr};
  std::vector<Slot> slots;
};

// A broker echo stream on one plant connection: hops 1 = published to a topic the same
// connection subscribes to; hops 2 = to a reflector connection that republishes it at once
// (the shape of the daemon's path, with no work in between).
struct EchoStream {
  std::string topic;  // published to
  std::size_t conn = 0;
  int hops = 1;
  std::uint64_t next_seq = 1;
  std::vector<Slot> slots;
};

struct Inbound {
  std::string topic;
  std::string payload;
  std::int64_t recv_us = 0;
};

// The daemon's status and counters topics.
struct Monitor {
  std::mutex mu;
  std::condition_variable cv;
  bool online = false;
  std::uint64_t counters_messages = 0;
  std::string counters_payload;
};

// A file next to this executable.
std::string NextToSelf(const std::string& name) {
  std::error_code ec;
  const auto self = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (ec) return name;
  return (self.parent_path() / name).string();
}

std::string Tail(const std::string& s, std::size_t n = 3000) {
  return s.size() <= n ? s : "...\n" + s.substr(s.size() - n);
}

std::string ReadFile(const std::string& path) {
  std::ifstream in(path);
  std::ostringstream os;
  os << in.rdbuf();
  return os.str();
}

struct CpuWindow {
  CpuSample a, b;
  bool ok() const { return a.ok && b.ok; }
  double ticks_ms() const {
    return static_cast<double>(b.ticks - a.ticks) * 1000.0 / static_cast<double>(TicksPerSecond());
  }
  double sched_ms() const { return static_cast<double>(SchedDeltaNs(a, b)) / 1e6; }
};

json CpuJson(const CpuWindow& w, double window_s, std::size_t messages) {
  if (!w.ok()) return nullptr;
  const double per = messages > 0 ? 1000.0 / static_cast<double>(messages) : 0.0;
  return {{"stat_cpu_ms", w.ticks_ms()},
          {"schedstat_cpu_ms", w.sched_ms()},
          {"core_fraction", w.sched_ms() / (window_s * 1000.0)},
          {"stat_us_per_message", w.ticks_ms() * per},
          {"schedstat_us_per_message", w.sched_ms() * per},
          {"threads", w.b.thread_ns.size()}};
}

json SummaryJson(const Summary& s) {
  return {{"count", s.count},
          {"p50_us", s.p50_us},
          {"p99_us", s.p99_us},
          {"max_us", s.max_us},
          {"mean_us", s.mean_us}};
}

int Run(const Options& o) {
  const std::int64_t period_ns = std::llround(1e9 / o.rate_hz);
  const double echo_rate = o.echo_rate_hz > 0.0 ? o.echo_rate_hz : o.rate_hz;
  const std::int64_t echo_period_ns = std::llround(1e9 / echo_rate);
  const std::size_t n_plants = static_cast<std::size_t>(o.plants);
  const std::size_t ppc = static_cast<std::size_t>(o.plants_per_connection);
  const std::size_t n_conns = (n_plants + ppc - 1) / ppc;
  const proto::Topics topics(o.prefix);
  const std::string run_tag = "aemc-load-" + std::to_string(::getpid());
  const std::string echo_prefix = "aemc-load/" + std::to_string(::getpid());

  // --write-config: the daemon configuration for an external run, and nothing else.
  if (!o.write_config.empty()) {
    ServerConfigParams wp;
    wp.server_id = o.server_id;
    wp.topic_prefix = o.prefix;
    wp.broker_uri = o.broker.empty() ? wp.broker_uri : o.broker;
    wp.plants = o.plants;
    wp.workers = o.workers;
    wp.state_rate_hz = o.state_rate_hz;
    wp.counters_log_period_s = o.counters_period_s;
    std::ofstream f(o.write_config);
    f << MakeServerConfig(wp);
    if (!f) {
      std::cerr << "aemc-load: cannot write " << o.write_config << "\n";
      return 1;
    }
    std::cout << "aemc-load: wrote the configuration of " << o.plants << " plants to "
              << o.write_config << "\n";
    return 0;
  }

  // Work directory: configs and child logs.
  std::optional<test::TempDir> tmp;
  std::string dir = o.log_dir;
  if (dir.empty()) {
    tmp.emplace();
    dir = tmp->path();
  } else {
    std::filesystem::create_directories(dir);
  }

  // Broker.
  test::Subprocess broker;
  std::string broker_uri = o.broker;
  std::string broker_log;
  if (broker_uri.empty()) {
    const int port = test::FreeLoopbackPort();
    std::string conf = MakeMosquittoConfig(port);
    if (o.broker_nagle) conf += "set_tcp_nodelay false\n";  // the later setting wins
    const std::string conf_file = dir + "/mosquitto.conf";
    std::ofstream(conf_file) << conf;
    broker_log = dir + "/mosquitto.log";
    broker = test::Subprocess({o.mosquitto, "-c", conf_file}, broker_log);
    bool up = false;
    for (int i = 0; i < 500 && !up; ++i) {  // 5 s
      if (!broker.running()) break;
      up = test::CanConnect(port);
      if (!up) std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    if (!up) {
      std::cerr << "aemc-load: mosquitto did not start on port " << port << ":\n"
                << Tail(ReadFile(broker_log)) << "\n";
      return 1;
    }
    broker_uri = "tcp://127.0.0.1:" + std::to_string(port);
  }

  // Daemon configuration.
  ServerConfigParams sp;
  sp.server_id = o.server_id;
  sp.topic_prefix = o.prefix;
  sp.broker_uri = broker_uri;
  sp.plants = o.plants;
  sp.workers = o.workers;
  sp.state_rate_hz = o.state_rate_hz;
  sp.counters_log_period_s = o.counters_period_s;
  const std::string server_config = MakeServerConfig(sp);

  // Monitor connection: the daemon's status and counters.
  Monitor mon;
  const std::string status_topic = topics.server_status(o.server_id);
  const std::string counters_topic = o.prefix + "/server/" + o.server_id + "/counters";
  auto make_transport = [&](const std::string& suffix) -> std::unique_ptr<mqtt::Transport> {
    if (o.client == "paho") {
      mqtt::ClientOptions co;
      co.uri = broker_uri;
      co.client_id = run_tag + "-" + suffix;
      co.max_inflight = 65535;
      return mqtt::MakePahoTransport(co);
    }
    RawClientOptions ro;
    ro.uri = broker_uri;
    ro.client_id = run_tag + "-" + suffix;
    return MakeRawTransport(ro);
  };
  std::unique_ptr<mqtt::Transport> monitor = make_transport("mon");
  monitor->SetMessageHandler([&](mqtt::Message&& m) {
    std::lock_guard<std::mutex> lock(mon.mu);
    if (m.topic == status_topic) {
      const auto s = proto::decode_status(m.payload);
      mon.online = s.ok() && s.value().state == proto::Status::State::kOnline;
    } else if (m.topic == counters_topic) {
      ++mon.counters_messages;
      mon.counters_payload = std::move(m.payload);
    }
    mon.cv.notify_all();
  });
  monitor->Subscribe(status_topic, 1);
  monitor->Subscribe(counters_topic, 0);
  monitor->Start();
  if (!monitor->WaitConnected(std::chrono::seconds(10))) {
    std::cerr << "aemc-load: no connection to the broker " << broker_uri << "\n";
    return 1;
  }

  // Daemon.
  test::Subprocess server;
  std::string server_log;
  pid_t server_pid = o.server_pid;
  if (!o.no_spawn) {
    const std::string cfg_file = dir + "/server.json";
    std::ofstream(cfg_file) << server_config;
    server_log = dir + "/aemc-server.log";
    const std::string exe = o.server.empty() ? NextToSelf("aemc-server") : o.server;
    if (::access(exe.c_str(), X_OK) != 0) {
      std::cerr << "aemc-load: no executable aemc-server at " << exe << " (use --server)\n";
      return 1;
    }
    std::vector<std::string> argv = {exe,          "--config",         cfg_file,
                                     "--broker",   broker_uri,         "--log-level",
                                     o.server_log_level, "--require-broker"};
    if (o.server_watch_undeclared) argv.push_back("--watch-undeclared-plants");
    server = test::Subprocess(argv, server_log);
    server_pid = server.pid();
  }

  // Plants, echo streams and their reply topics (read-only once the run starts).
  const std::size_t max_seq =
      static_cast<std::size_t>(std::ceil((o.warmup_s + o.duration_s) * o.rate_hz)) + 16 +
      kMaxProbes;
  const std::size_t max_echo_seq =
      static_cast<std::size_t>(std::ceil((o.warmup_s + o.duration_s) * echo_rate)) + 16;
  std::vector<Plant> plants(n_plants);
  std::unordered_map<std::string, std::size_t> cmd_topic_to_plant;
  for (std::size_t i = 0; i < n_plants; ++i) {
    plants[i].id = PlantId(static_cast<int>(i));
    plants[i].meas_topic = topics.meas(plants[i].id);
    plants[i].conn = i / ppc;
    plants[i].slots.resize(max_seq);
    cmd_topic_to_plant.emplace(topics.cmd(plants[i].id), i);
  }
  std::vector<EchoStream> echoes(2 * n_conns);
  std::unordered_map<std::string, std::size_t> echo_reply_to_stream;
  for (std::size_t g = 0; g < n_conns; ++g) {
    EchoStream& self = echoes[g];
    self.topic = echo_prefix + "/self/" + std::to_string(g);
    self.conn = g;
    self.hops = 1;
    self.slots.resize(max_echo_seq);
    echo_reply_to_stream.emplace(self.topic, g);
    EchoStream& relay = echoes[n_conns + g];
    relay.topic = echo_prefix + "/relay/" + std::to_string(g) + "/req";
    relay.conn = g;
    relay.hops = 2;
    relay.slots.resize(max_echo_seq);
    echo_reply_to_stream.emplace(echo_prefix + "/relay/" + std::to_string(g) + "/rep", n_conns + g);
  }

  // Inbound commands and echoes, on the connections' reader threads (the lean client's own, or
  // Paho's callback thread): decode, account, apply the command to the plant.
  std::mutex mu;  // plants, echoes
  std::uint64_t bad_cmd = 0, unexpected_cmd = 0, bad_echo = 0, unknown_topic = 0;
  std::atomic<std::uint64_t> replies_total{0};
  proto::Limits limits;  // ny = nu = 1
  auto handle = [&](const Inbound& m) {
    if (auto it = cmd_topic_to_plant.find(m.topic); it != cmd_topic_to_plant.end()) {
      auto r = proto::decode_cmd(m.payload, limits);
      std::lock_guard<std::mutex> lock(mu);
      if (!r.ok()) {
        ++bad_cmd;
        return;
      }
      const proto::Cmd& c = r.value();
      Plant& p = plants[it->second];
      const std::uint64_t k = c.in_reply_to;
      if (k == 0 || k > p.slots.size() || p.slots[k - 1].sent_us == 0) {
        ++unexpected_cmd;
        return;
      }
      Slot& s = p.slots[k - 1];
      if (s.replies++ == 0) {
        s.recv_us = m.recv_us;
        s.server_us = c.t_us;
        replies_total.fetch_add(1, std::memory_order_relaxed);
      }
      p.station.OnCommand(proto::ToLoop(c), m.recv_us);
    } else if (auto e = echo_reply_to_stream.find(m.topic); e != echo_reply_to_stream.end()) {
      auto r = proto::decode_meas(m.payload, limits);
      std::lock_guard<std::mutex> lock(mu);
      EchoStream& es = echoes[e->second];
      if (!r.ok() || r.value().seq == 0 || r.value().seq > es.slots.size()) {
        ++bad_echo;
        return;
      }
      Slot& s = es.slots[r.value().seq - 1];
      if (s.replies++ == 0) s.recv_us = m.recv_us;
    } else {
      std::lock_guard<std::mutex> lock(mu);
      ++unknown_topic;
    }
  };

  // Connections: one per plants_per_connection plants, plus the reflector.
  std::vector<std::unique_ptr<mqtt::Transport>> conns;
  for (std::size_t g = 0; g < n_conns; ++g) {
    auto t = make_transport("p" + std::to_string(g));
    t->SetMessageHandler([&handle](mqtt::Message&& m) {
      const std::int64_t recv_us = NowUs();  // first, before any work
      handle(Inbound{std::move(m.topic), std::move(m.payload), recv_us});
    });
    for (std::size_t i = g * ppc; i < std::min(n_plants, (g + 1) * ppc); ++i) {
      t->Subscribe(topics.cmd(plants[i].id), 0);
    }
    t->Subscribe(echoes[g].topic, 0);
    t->Subscribe(echo_prefix + "/relay/" + std::to_string(g) + "/rep", 0);
    conns.push_back(std::move(t));
  }
  std::unique_ptr<mqtt::Transport> reflector = make_transport("refl");
  std::atomic<std::uint64_t> reflected{0};
  {
    mqtt::Transport* r = reflector.get();
    reflector->SetMessageHandler([r, &reflected](mqtt::Message&& m) {
      if (m.topic.size() < 4) return;
      std::string topic = m.topic.substr(0, m.topic.size() - 3) + "rep";
      if (r->Publish(std::move(topic), std::move(m.payload), 0, false) ==
          mqtt::PublishResult::kOk) {
        reflected.fetch_add(1, std::memory_order_relaxed);
      }
    });
  }
  reflector->Subscribe(echo_prefix + "/relay/+/req", 0);
  reflector->Start();
  std::unique_ptr<mqtt::Transport> flood;
  if (o.flood_count > 0) {
    flood = make_transport("flood");
    flood->Start();
    if (!flood->WaitConnected(std::chrono::seconds(10))) {
      std::cerr << "aemc-load: the flood connection did not connect\n";
      return 1;
    }
  }
  for (auto& t : conns) t->Start();
  for (auto& t : conns) {
    if (!t->WaitConnected(std::chrono::seconds(10))) {
      std::cerr << "aemc-load: a plant connection did not connect\n";
      return 1;
    }
  }
  if (!reflector->WaitConnected(std::chrono::seconds(10))) {
    std::cerr << "aemc-load: the reflector connection did not connect\n";
    return 1;
  }
  // The subscriptions are sent on connect; give the broker a moment before the first probe.
  std::this_thread::sleep_for(std::chrono::milliseconds(200));

  // Publishes the next measurement of plant `index` (or probe of echo stream `index`), stamped
  // `now`; false if refused or out of seqs.
  std::uint64_t publish_failed = 0;
  std::atomic<std::uint64_t> sent_total{0};
  auto publish_one = [&](bool is_echo, std::size_t index, std::int64_t now) -> bool {
    proto::Meas m;
    std::string topic;
    std::size_t conn = 0;
    Slot* slot = nullptr;
    {
      std::lock_guard<std::mutex> lock(mu);
      if (is_echo) {
        EchoStream& es = echoes[index];
        if (es.next_seq <= es.slots.size()) {
          m.seq = es.next_seq++;
          m.t_us = now;
          m.y = {0.0};
          slot = &es.slots[m.seq - 1];
          topic = es.topic;
          conn = es.conn;
        }
      } else {
        Plant& p = plants[index];
        if (p.station.next_seq() <= p.slots.size()) {
          // Plant model step over the real interval: x'' = u / m, u the latest in force.
          p.station.Advance(now);
          const double dt = p.last_t_us > 0 ? static_cast<double>(now - p.last_t_us) * 1e-6 : 0.0;
          const double a = p.station.input()[0] / sp.mass_kg;
          p.y += p.v * dt + 0.5 * a * dt * dt;
          p.v += a * dt;
          if (!std::isfinite(p.y) || !std::isfinite(p.v)) p.y = p.v = 0.0;
          p.last_t_us = now;
          const loop::Measurement lm = p.station.Sample(now, control::VecY::Constant(1, p.y));
          proto::ToWire(lm, &m);
          slot = &p.slots[m.seq - 1];
          topic = p.meas_topic;
          conn = p.conn;
        }
      }
      if (slot != nullptr) slot->sent_us = now;
    }
    if (slot != nullptr) {
      const auto r = conns[conn]->Publish(std::move(topic), proto::encode(m), 0, false);
      if (r != mqtt::PublishResult::kOk) {
        std::lock_guard<std::mutex> lock(mu);
        slot->failed = true;
        slot->sent_us = 0;
        ++publish_failed;
        return false;
      }
      if (!is_echo) sent_total.fetch_add(1, std::memory_order_relaxed);
    }
    return slot != nullptr;
  };

  // Gate: the daemon answers plant 0 (its retained online status alone is not enough: it
  // may be subscribed but not yet, or the status publish may have been refused).
  const auto gate_start = Clock::now();
  bool answered = false;
  for (std::size_t k = 0; k < kMaxProbes && !answered && !g_interrupted.load(); ++k) {
    if (!o.no_spawn && !server.running()) break;
    publish_one(false, 0, NowUs());
    const auto until = Clock::now() + kProbePeriod;
    while (Clock::now() < until && !answered) {
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
      std::lock_guard<std::mutex> lock(mu);
      for (std::size_t j = 0; j + 1 < plants[0].station.next_seq() && !answered; ++j) {
        answered = plants[0].slots[j].replies > 0;
      }
    }
  }
  const double gate_s = std::chrono::duration<double>(Clock::now() - gate_start).count();
  bool online_seen = false;
  {
    std::lock_guard<std::mutex> lock(mon.mu);
    online_seen = mon.online;
  }
  if (!answered) {
    std::cerr << "aemc-load: the daemon did not answer plant " << plants[0].id << " within "
              << gate_s << " s (online status " << (online_seen ? "seen" : "not seen") << ")\n";
    if (!server_log.empty()) std::cerr << Tail(ReadFile(server_log)) << "\n";
    return 1;
  }

  // Schedule: plant i at phase i/N of the period; the echo streams at their own rate, spread
  // evenly in between, merged with the plants by time.
  std::vector<std::int64_t> plant_offset_ns(n_plants);
  for (std::size_t i = 0; i < n_plants; ++i) {
    plant_offset_ns[i] =
        period_ns * static_cast<std::int64_t>(i) / static_cast<std::int64_t>(n_plants);
  }
  const auto t0 = Clock::now() + std::chrono::milliseconds(100);
  const auto t_w0 = t0 + std::chrono::microseconds(std::llround(o.warmup_s * 1e6));
  const auto t_w1 = t_w0 + std::chrono::microseconds(std::llround(o.duration_s * 1e6));
  const std::int64_t t0_us = ToUs(t0), w0_us = ToUs(t_w0), w1_us = ToUs(t_w1);

  std::vector<std::int64_t> send_lag_ns;  // window only, sender thread
  send_lag_ns.reserve(static_cast<std::size_t>(std::ceil(
                          o.duration_s * (o.rate_hz * static_cast<double>(n_plants) +
                                          echo_rate * static_cast<double>(echoes.size())))) +
                      64);
  std::atomic<bool> window_sampled{false};
  std::thread sender([&] {
    ::prctl(PR_SET_TIMERSLACK, 1000UL);  // 1 us: the default 50 us would blur the phases
    const std::size_t n_echo = echoes.size();
    // Two merged periodic streams: plants (period pk, plant pi) and echoes (ek, ei).
    std::size_t pi = 0, ei = 0;
    std::int64_t pk = 0, ek = 0;
    auto plant_time = [&] {
      return t0 + std::chrono::nanoseconds(pk * period_ns + plant_offset_ns[pi]);
    };
    auto echo_time = [&] {
      return t0 +
             std::chrono::nanoseconds(ek * echo_period_ns +
                                      echo_period_ns * (2 * static_cast<std::int64_t>(ei) + 1) /
                                          (2 * static_cast<std::int64_t>(n_echo)));
    };
    const std::size_t max_events = (max_seq + 2) * n_plants + (max_echo_seq + 2) * n_echo;
    for (std::size_t count = 0; count < max_events && !g_interrupted.load(); ++count) {
      const auto tp = plant_time();
      const auto te = n_echo > 0 ? echo_time() : Clock::time_point::max();
      const bool is_echo = te < tp;
      const auto t = is_echo ? te : tp;
      if (t >= t_w1) break;
      std::this_thread::sleep_until(t);
      const auto now_tp = Clock::now();
      const std::int64_t now = ToUs(now_tp);
      if (t >= t_w0) send_lag_ns.push_back((now_tp - t).count());
      publish_one(is_echo, is_echo ? ei : pi, now);
      if (is_echo) {
        if (++ei == n_echo) ei = 0, ++ek;
      } else {
        if (++pi == n_plants) pi = 0, ++pk;
      }
    }
    // Alive until the window's CPU has been read: an ended thread drops out of schedstat.
    for (int i = 0; i < 1000 && !window_sampled.load() && !g_interrupted.load(); ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
  });

  // Flood: its own connection and thread, in the window only.
  std::uint64_t flood_sent = 0, flood_refused = 0;
  double flood_rate = 0.0;
  std::thread flooder;
  if (flood) {
    flood_rate = o.flood_rate_hz > 0.0 ? o.flood_rate_hz : o.flood_count / o.duration_s;
    flooder = std::thread([&] {
      const std::int64_t step_ns = std::max<std::int64_t>(1, std::llround(1e9 / flood_rate));
      const std::string payload = FloodPayload(o.flood_kind, o.flood_bytes);
      for (int k = 0; k < o.flood_count && !g_interrupted.load(); ++k) {
        const auto t = t_w0 + std::chrono::nanoseconds(k * step_ns);
        if (t >= t_w1) break;
        std::this_thread::sleep_until(t);
        const std::string topic =
            o.flood_kind == "unknown"
                ? topics.meas("ghost" + std::to_string(k % 1000))
                : plants[static_cast<std::size_t>(k) % n_plants].meas_topic;
        if (flood->Publish(topic, payload, 0, false) == mqtt::PublishResult::kOk) {
          ++flood_sent;
        } else {
          ++flood_refused;
        }
      }
    });
  }

  // Measured window: CPU of the daemon, the broker and this process.
  SleepUntil(t_w0);
  CpuWindow cpu_server, cpu_broker, cpu_self;
  cpu_server.a = server_pid > 0 ? ReadCpu(server_pid) : CpuSample{};
  const pid_t broker_pid = broker.pid();  // -1 once stopped
  cpu_broker.a = broker_pid > 0 ? ReadCpu(broker_pid) : CpuSample{};
  cpu_self.a = ReadCpu(::getpid());
  const MachineCpu machine_a = ReadMachineCpu();
  const auto procs_a = ReadAllProcessTicks();
  const std::string loadavg_before = LoadAverage();
  const auto w0_actual = Clock::now();
  SleepUntil(t_w1);
  cpu_server.b = server_pid > 0 ? ReadCpu(server_pid) : CpuSample{};
  cpu_broker.b = broker_pid > 0 ? ReadCpu(broker_pid) : CpuSample{};
  cpu_self.b = ReadCpu(::getpid());
  const MachineCpu machine_b = ReadMachineCpu();
  const auto procs_b = ReadAllProcessTicks();
  const std::string loadavg_after = LoadAverage();
  window_sampled = true;
  const double window_s = std::chrono::duration<double>(Clock::now() - w0_actual).count();
  sender.join();
  if (flooder.joinable()) flooder.join();

  // Drain: every measurement answered, or the reply timeout after the last one.
  const auto drain_end =
      Clock::now() + std::chrono::microseconds(std::llround(o.reply_timeout_s * 1e6));
  while (Clock::now() < drain_end && replies_total.load() < sent_total.load() &&
         !g_interrupted.load()) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(50));  // stragglers of the echoes

  // Stop the daemon (it publishes its final counters) and read its counters.
  std::optional<int> server_exit;
  bool final_counters = false;
  if (!o.no_spawn) {
    std::uint64_t before = 0;
    {
      std::lock_guard<std::mutex> lock(mon.mu);
      before = mon.counters_messages;
    }
    server.Signal(SIGTERM);
    {
      std::unique_lock<std::mutex> lock(mon.mu);
      final_counters = mon.cv.wait_for(lock, std::chrono::seconds(5),
                                       [&] { return mon.counters_messages > before; });
    }
    server_exit = server.Wait(std::chrono::seconds(10));
    if (!server_exit) server.Kill();
  }
  for (auto& t : conns) t->Stop(std::nullopt, std::chrono::milliseconds(1000));
  reflector->Stop(std::nullopt, std::chrono::milliseconds(1000));
  if (flood) flood->Stop(std::nullopt, std::chrono::milliseconds(1000));
  monitor->Stop(std::nullopt, std::chrono::milliseconds(1000));
  if (broker.pid() > 0) {
    broker.Signal(SIGTERM);
    if (!broker.Wait(std::chrono::seconds(5))) broker.Kill();
  }

  // Figures. Window = measurements and echo messages published in [w0, w1).
  const std::int64_t timeout_us = std::llround(o.reply_timeout_s * 1e6);
  std::vector<std::int64_t> rtt, up, down;
  std::uint64_t w_sent = 0, w_replied = 0, w_late = 0, w_missing = 0, dup = 0, run_sent = 0,
                run_replied = 0, answered_in_window = 0, probes = 0;
  std::size_t plants_without_reply = 0;
  for (const Plant& p : plants) {
    bool any = false;
    for (const Slot& s : p.slots) {
      if (s.replies > 1) dup += s.replies - 1;
      if (s.sent_us == 0) continue;
      if (s.sent_us < t0_us) {  // start-up probe
        ++probes;
        continue;
      }
      ++run_sent;
      if (s.replies > 0) {
        ++run_replied;
        any = true;
        if (s.recv_us >= w0_us && s.recv_us < w1_us) ++answered_in_window;
      }
      if (s.sent_us < w0_us || s.sent_us >= w1_us) continue;
      ++w_sent;
      if (s.replies == 0) {
        ++w_missing;
        continue;
      }
      ++w_replied;
      const std::int64_t d = s.recv_us - s.sent_us;
      if (d > timeout_us) ++w_late;
      rtt.push_back(d);
      up.push_back(s.server_us - s.sent_us);
      down.push_back(s.recv_us - s.server_us);
    }
    if (!any) ++plants_without_reply;
  }
  std::vector<std::int64_t> echo1, echo2;
  std::uint64_t e_sent[2] = {0, 0}, e_missing[2] = {0, 0};
  for (const EchoStream& es : echoes) {
    const int h = es.hops == 1 ? 0 : 1;
    for (const Slot& s : es.slots) {
      if (s.sent_us < w0_us || s.sent_us >= w1_us) continue;
      ++e_sent[h];
      if (s.replies == 0) {
        ++e_missing[h];
        continue;
      }
      (h == 0 ? echo1 : echo2).push_back(s.recv_us - s.sent_us);
    }
  }
  const Summary s_rtt = Summarize(rtt);
  const Summary s_up = Summarize(up);
  const Summary s_down = Summarize(down);
  const Summary s_echo1 = Summarize(echo1);
  const Summary s_echo2 = Summarize(echo2);
  for (auto& x : send_lag_ns) x /= 1000;  // -> us
  const Summary s_lag = Summarize(send_lag_ns);

  // The daemon's counters for these plants.
  json server_counters = nullptr;
  std::string counters_payload;
  {
    std::lock_guard<std::mutex> lock(mon.mu);
    counters_payload = mon.counters_payload;
  }
  if (!counters_payload.empty()) {
    try {
      const json c = json::parse(counters_payload);
      std::map<std::string, std::uint64_t> sum;
      std::uint64_t rejected = 0;
      const auto& pl = c.at("plants");
      for (std::size_t i = 0; i < n_plants; ++i) {
        const auto it = pl.find(plants[i].id);
        if (it == pl.end()) continue;
        for (const auto& [name, v] : it->items()) {
          const std::uint64_t x = v.get<std::uint64_t>();
          sum[name] += x;
          if (name.rfind("rejected_", 0) == 0 || name == "too_old" || name == "duplicates") {
            rejected += x;
          }
        }
      }
      server_counters = {{"final", final_counters},
                         {"received", sum["received"]},
                         {"processed", sum["processed"]},
                         {"commands_sent", sum["commands_sent"]},
                         {"rejected", rejected},
                         {"late_replayed", sum["late_replayed"]},
                         {"publish_failed", sum["publish_failed"]},
                         {"server", c.at("server")}};
    } catch (const std::exception& e) {
      std::cerr << "aemc-load: unreadable counters message: " << e.what() << "\n";
    }
  }

  const std::size_t cpu_messages = answered_in_window;
  // The whole machine over the window, and what other processes took of it (from their own
  // CPU times: /proc/stat's busy time is sampled at the tick and misses short bursts).
  const double tick_ms = 1000.0 / static_cast<double>(TicksPerSecond());
  const double capacity_ms = window_s * 1000.0 * std::thread::hardware_concurrency();
  std::vector<int> ours = {static_cast<int>(::getpid())};
  if (server_pid > 0) ours.push_back(static_cast<int>(server_pid));
  if (broker_pid > 0) ours.push_back(static_cast<int>(broker_pid));
  const double other_ms = static_cast<double>(OtherProcessTicks(procs_a, procs_b, ours)) * tick_ms;
  double stat_busy_ms = 0.0;
  if (machine_a.ok && machine_b.ok) {
    stat_busy_ms = static_cast<double>(machine_b.busy - machine_a.busy) * tick_ms;
  }
  const json machine = {{"capacity_ms", capacity_ms},
                        {"other_processes_ms", other_ms},
                        {"other_processes_fraction", other_ms / capacity_ms},
                        {"proc_stat_busy_ms", stat_busy_ms},
                        {"loadavg_before", loadavg_before},
                        {"loadavg_after", loadavg_after}};

  json out = {{"config",
               {{"plants", o.plants},
                {"rate_hz", o.rate_hz},
                {"duration_s", o.duration_s},
                {"warmup_s", o.warmup_s},
                {"window_s", window_s},
                {"plants_per_connection", o.plants_per_connection},
                {"client", o.client},
                {"connections", n_conns},
                {"echo_rate_hz", echo_rate},
                {"echo_streams_per_kind", n_conns},
                {"reply_timeout_s", o.reply_timeout_s},
                {"workers", o.workers},
                {"broker", broker_uri},
                {"broker_spawned", o.broker.empty()},
                {"broker_tcp_nodelay", !o.broker_nagle},
                {"server_spawned", !o.no_spawn},
                {"server_pid", server_pid},
                {"startup_gate_s", gate_s},
                {"startup_probes", probes},
                {"online_status_seen", online_seen},
                {"cores", std::thread::hardware_concurrency()},
                {"server_watch_undeclared", o.server_watch_undeclared}}},
              {"flood",
               {{"kind", o.flood_count > 0 ? json(o.flood_kind) : json(nullptr)},
                {"count", o.flood_count},
                {"payload_bytes",
                 o.flood_count > 0 ? FloodPayload(o.flood_kind, o.flood_bytes).size() : 0},
                {"rate_hz", flood_rate},
                {"sent", flood_sent},
                {"refused", flood_refused}}},
              {"round_trip", SummaryJson(s_rtt)},
              {"meas_to_daemon_send", SummaryJson(s_up)},
              {"daemon_send_to_plant", SummaryJson(s_down)},
              {"broker_echo_1hop", SummaryJson(s_echo1)},
              {"broker_echo_2hop", SummaryJson(s_echo2)},
              {"send_lag", SummaryJson(s_lag)},
              {"accounted",
               {{"window_sent", w_sent},
                {"window_replied", w_replied},
                {"window_replied_after_timeout", w_late},
                {"window_missing", w_missing},
                {"run_sent", run_sent},
                {"run_replied", run_replied},
                {"run_missing", run_sent - run_replied},
                {"answered_in_window", answered_in_window},
                {"duplicate_replies", dup},
                {"unexpected_cmds", unexpected_cmd},
                {"undecodable_cmds", bad_cmd},
                {"publish_failed", publish_failed},
                {"plants_without_reply", plants_without_reply},
                {"echo_1hop_sent", e_sent[0]},
                {"echo_1hop_missing", e_missing[0]},
                {"echo_2hop_sent", e_sent[1]},
                {"echo_2hop_missing", e_missing[1]},
                {"bad_echo", bad_echo},
                {"unknown_topic", unknown_topic},
                {"reflected", reflected.load()}}},
              {"cpu",
               {{"server", CpuJson(cpu_server, window_s, cpu_messages)},
                {"broker", CpuJson(cpu_broker, window_s, cpu_messages)},
                {"load", CpuJson(cpu_self, window_s, cpu_messages)}}},
              {"machine", machine},
              {"server_counters", server_counters},
              {"server_exit", server_exit ? json(*server_exit) : json(nullptr)}};

  // Human table.
  auto row = [](const char* name, const Summary& s) {
    char buf[200];
    std::snprintf(buf, sizeof(buf), "  %-34s %8zu %9.0f %9.0f %9.0f %9.0f\n", name, s.count,
                  s.p50_us, s.p99_us, s.max_us, s.mean_us);
    return std::string(buf);
  };
  std::ostringstream os;
  os << "aemc-load: " << o.plants << " plant(s) at " << o.rate_hz << " Hz, window " << window_s
     << " s after " << o.warmup_s << " s warm-up; " << n_conns << " plant connection(s) of up to "
     << o.plants_per_connection << " plants + 1 reflector + 1 monitor (" << o.client
     << " client); broker " << broker_uri
     << (o.broker.empty() ? " (spawned mosquitto)" : " (external)") << "; server pid " << server_pid
     << (o.no_spawn ? " (external)" : " (spawned)") << "; " << std::thread::hardware_concurrency()
     << " cores\n";
  if (o.broker_nagle) os << "  diagnostics: broker with Nagle (set_tcp_nodelay false)\n";
  if (o.server_watch_undeclared) os << "  daemon: --watch-undeclared-plants\n";
  if (flood) {
    os << "  flood: " << o.flood_kind << ", " << flood_sent << " sent (" << flood_refused
       << " refused) of " << o.flood_count << " at " << flood_rate << " Hz, "
       << FloodPayload(o.flood_kind, o.flood_bytes).size() << " bytes each"
       << (o.flood_kind == "unknown" ? ", for undeclared plants ghost0..999"
                                      : ", on the served plants' meas topics")
       << "\n";
  }
  os << "  latency [us]                          count       p50       p99       max      mean\n";
  os << row("meas -> cmd round trip", s_rtt);
  os << row("  meas -> daemon sends cmd", s_up);
  os << row("  daemon sends cmd -> plant", s_down);
  os << row("broker echo, 1 hop (same conn)", s_echo1);
  os << row("broker echo, 2 hops (reflector)", s_echo2);
  os << row("sender lag behind schedule", s_lag);
  char buf[400];
  auto cpu_line = [&](const char* name, const CpuWindow& w) {
    if (!w.ok()) {
      std::snprintf(buf, sizeof(buf), "  %-8s CPU: not measured\n", name);
    } else {
      const double per = cpu_messages > 0 ? 1000.0 / static_cast<double>(cpu_messages) : 0.0;
      std::snprintf(buf, sizeof(buf),
                    "  %-8s CPU: %8.1f ms stat, %8.1f ms schedstat = %5.1f %% of a core; "
                    "%6.1f us/msg (stat), %6.1f us/msg (schedstat)\n",
                    name, w.ticks_ms(), w.sched_ms(), 100.0 * w.sched_ms() / (window_s * 1000.0),
                    w.ticks_ms() * per, w.sched_ms() * per);
    }
    return std::string(buf);
  };
  os << "  CPU over the window, per measurement answered in it (" << cpu_messages << "):\n";
  os << cpu_line("daemon", cpu_server) << cpu_line("broker", cpu_broker)
     << cpu_line("aemc-load", cpu_self);
  std::snprintf(buf, sizeof(buf),
                "  machine: other processes used %.0f ms CPU of the window's %.0f (%.1f %%); "
                "load average %s before, %s after\n",
                other_ms, capacity_ms, 100.0 * other_ms / capacity_ms, loadavg_before.c_str(),
                loadavg_after.c_str());
  os << buf;
  os << "  accounted (window): sent " << w_sent << ", replied " << w_replied << " (" << w_late
     << " after the " << o.reply_timeout_s << " s timeout), missing " << w_missing
     << "; echo 1 hop sent " << e_sent[0] << " missing " << e_missing[0] << ", 2 hops sent "
     << e_sent[1] << " missing " << e_missing[1] << "\n";
  os << "  accounted (run):    sent " << run_sent << ", replied " << run_replied << ", missing "
     << run_sent - run_replied << ", duplicate replies " << dup << ", unexpected cmds "
     << unexpected_cmd << ", undecodable " << bad_cmd << ", publish failed " << publish_failed
     << ", plants without any reply " << plants_without_reply << "\n";
  if (!server_counters.is_null()) {
    const json& sc = server_counters;
    os << "  daemon counters (" << (final_counters ? "final, whole run" : "last periodic")
       << "): received " << sc["received"] << ", processed " << sc["processed"]
       << ", commands_sent " << sc["commands_sent"] << ", rejected " << sc["rejected"]
       << ", publish_failed " << sc["publish_failed"]
       << " (transport refused: " << sc["server"].value("publish_error", 0) << " error, "
       << sc["server"].value("publish_not_connected", 0) << " not connected), queue_dropped "
       << sc["server"].value("queue_dropped", 0) << ", publish_backpressure "
       << sc["server"].value("publish_backpressure", 0) << ", unknown_plant "
       << sc["server"].value("unknown_plant", 0) << "\n";
  } else {
    os << "  daemon counters: none received\n";
  }
  os << "  start-up: daemon answered after " << probes << " probe(s), " << gate_s
     << " s; its retained online status " << (online_seen ? "was" : "was NOT") << " seen\n";
  if (server_exit) os << "  daemon exit code " << *server_exit << "\n";
  std::cout << os.str() << std::flush;

  if (!o.json_file.empty()) {
    std::ofstream f(o.json_file);
    f << out.dump(2) << "\n";
    if (!f) {
      std::cerr << "aemc-load: cannot write " << o.json_file << "\n";
      return 1;
    }
  }
  if (g_interrupted.load()) return 130;
  return 0;
}

}  // namespace
}  // namespace aemc::load

int main(int argc, char** argv) {
  using aemc::load::Options;
  Options o;
  CLI::App app{
      "aemc-load: N simulated plants at R Hz over MQTT against aemc-server: "
      "measurement-to-command round trip, daemon CPU per message, messages accounted for, "
      "and the broker's echo as the floor",
      "aemc-load"};
  app.add_option("-n,--plants", o.plants, "Number of simulated plants (ids load0..)")
      ->check(CLI::Range(1, 10000))
      ->capture_default_str();
  app.add_option("-r,--rate", o.rate_hz, "Measurement rate of each plant [Hz]")
      ->check(CLI::Range(0.1, 1000.0))
      ->capture_default_str();
  app.add_option("-d,--duration", o.duration_s, "Measured window [s]")
      ->check(CLI::Range(0.1, 3600.0))
      ->capture_default_str();
  app.add_option("--warmup", o.warmup_s, "Warm-up before the window [s]")
      ->check(CLI::Range(0.0, 600.0))
      ->capture_default_str();
  app.add_option("--plants-per-connection", o.plants_per_connection,
                 "Plants sharing one MQTT client connection")
      ->check(CLI::Range(1, 10000))
      ->capture_default_str();
  app.add_option("--broker", o.broker,
                 "Use this broker (tcp://host:port) instead of spawning a mosquitto");
  app.add_flag("--no-spawn", o.no_spawn,
               "Use a running aemc-server that declares load0..load<N-1> (needs --broker; its "
               "config: --write-config)");
  app.add_option("--server", o.server, "aemc-server executable (default: next to aemc-load)");
  app.add_option("--server-pid", o.server_pid, "PID of the external daemon, for its CPU");
  app.add_option("--server-id", o.server_id, "server_id of the daemon")->capture_default_str();
  app.add_option("--prefix", o.prefix, "Topic prefix")->capture_default_str();
  app.add_option("--workers", o.workers, "Daemon worker threads (generated config)")
      ->check(CLI::Range(1, 64))
      ->capture_default_str();
  app.add_option("--state-rate", o.state_rate_hz, "Daemon state topic rate [Hz] (generated config)")
      ->check(CLI::Range(0.0, 1000.0))
      ->capture_default_str();
  app.add_option("--counters-period", o.counters_period_s,
                 "Daemon counters_log_period_s (generated config)")
      ->check(CLI::Range(0.0, 86400.0))
      ->capture_default_str();
  app.add_option("--reply-timeout", o.reply_timeout_s,
                 "A measurement without its command after this is missing [s]")
      ->check(CLI::Range(0.01, 60.0))
      ->capture_default_str();
  app.add_option("--echo-rate", o.echo_rate_hz,
                 "Rate of each broker echo stream [Hz] (default: --rate); one 1-hop and one "
                 "2-hop stream per plant connection")
      ->check(CLI::Range(0.0, 1000.0));
  app.add_option("--client", o.client,
                 "MQTT client of the simulated plants: lean (a minimal QoS 0 client, one reader "
                 "thread per connection, TCP_NODELAY) or paho (aemc::mqtt, what aemc-plant uses)")
      ->check(CLI::IsMember({"lean", "paho"}))
      ->capture_default_str();
  app.add_option("--mosquitto", o.mosquitto, "mosquitto executable")->capture_default_str();
  app.add_flag("--broker-nagle", o.broker_nagle,
               "Spawned broker: set_tcp_nodelay false (mosquitto's default; config/mosquitto.conf "
               "sets it true)");
  app.add_option("--server-log-level", o.server_log_level, "Spawned daemon's --log-level")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error", "critical", "off"}))
      ->capture_default_str();
  app.add_flag("--server-watch-undeclared", o.server_watch_undeclared,
               "Spawned daemon: --watch-undeclared-plants (wildcard subscription, unknown_plant)");
  app.add_option("--flood", o.flood_count,
                 "Flood messages published during the window from a connection of their own "
                 "(bounded: this many at most, none after the window)")
      ->check(CLI::Range(0, 10000000))
      ->capture_default_str();
  app.add_option("--flood-kind", o.flood_kind,
                 "unknown (valid measurements for undeclared plants ghost0..999), malformed "
                 "(cut-short measurements) or oversized (over max_payload_bytes) on the served "
                 "plants' meas topics")
      ->check(CLI::IsMember({"unknown", "malformed", "oversized"}))
      ->capture_default_str();
  app.add_option("--flood-bytes", o.flood_bytes,
                 "Flood payload size (default: unknown a real measurement, malformed 200, "
                 "oversized 60000)")
      ->check(CLI::Range(0, 10000000));
  app.add_option("--flood-rate", o.flood_rate_hz,
                 "Flood rate [messages/s] (default: --flood spread over the window)")
      ->check(CLI::Range(0.0, 10000000.0));
  app.add_option("--json", o.json_file, "Write all figures to this JSON file");
  app.add_option("--write-config", o.write_config,
                 "Only write the daemon config for -n plants (and --broker) to this file and "
                 "exit: start aemc-server with it, then run with --no-spawn");
  app.add_option("--log-dir", o.log_dir,
                 "Keep the configs and the broker and daemon logs here (default: a temp dir)");
  app.footer(
      "Exit codes: 0 run completed (whatever the figures), 1 set-up failed, 2 bad command "
      "line, 130 interrupted.");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  if (o.no_spawn && o.broker.empty() && o.write_config.empty()) {
    std::cerr << "aemc-load: --no-spawn needs --broker (the broker the daemon uses)\n";
    return 2;
  }
  if (!o.broker.empty() && !aemc::mqtt::IsValidBrokerUri(o.broker)) {
    std::cerr << "aemc-load: --broker: not a broker uri: " << o.broker << "\n";
    return 2;
  }
  struct sigaction sa {};
  sa.sa_handler = aemc::load::OnSignal;
  sigemptyset(&sa.sa_mask);
  ::sigaction(SIGINT, &sa, nullptr);
  ::sigaction(SIGTERM, &sa, nullptr);
  try {
    return aemc::load::Run(o);
  } catch (const std::exception& e) {
    std::cerr << "aemc-load: " << e.what() << "\n";
    return 1;
  }
}
