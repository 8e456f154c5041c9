// aemc-load helpers: summaries, /proc CPU readings, generated configurations.
#include "load_support.h"

#include <dirent.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

namespace aemc::load {

Summary Summarize(std::vector<std::int64_t>& v) {
  Summary s;
  if (v.empty()) return s;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  // Nearest rank: the smallest value with at least p of the sample at or below it.
  auto rank = [&](double p) {
    const double r = std::ceil(p * static_cast<double>(n));
    const std::size_t k = r < 1.0 ? 0 : static_cast<std::size_t>(r) - 1;
    return static_cast<double>(v[std::min(k, n - 1)]);
  };
  s.count = n;
  s.p50_us = rank(0.50);
  s.p99_us = rank(0.99);
  s.max_us = static_cast<double>(v.back());
  double sum = 0.0;
  for (std::int64_t x : v) sum += static_cast<double>(x);
  s.mean_us = sum / static_cast<double>(n);
  return s;
}

std::uint64_t SchedDeltaNs(const CpuSample& a, const CpuSample& b) {
  std::uint64_t d = 0;
  for (const auto& [tid, ns] : b.thread_ns) {
    const auto it = a.thread_ns.find(tid);
    const std::uint64_t before = it == a.thread_ns.end() ? 0 : it->second;
    if (ns > before) d += ns - before;
  }
  return d;
}

long TicksPerSecond() {
  const long t = ::sysconf(_SC_CLK_TCK);
  return t > 0 ? t : 100;
}

namespace {

// utime, stime, cutime, cstime: fields 14 to 17 of /proc/<pid>/stat, counted after the ")"
// that ends the command name (which may itself contain spaces and parentheses).
bool ReadStatTicks(const std::string& path, std::uint64_t* own, std::uint64_t* children) {
  std::ifstream in(path);
  std::string line;
  if (!std::getline(in, line)) return false;
  const auto close = line.rfind(')');
  if (close == std::string::npos) return false;
  std::istringstream rest(line.substr(close + 1));
  std::string field;
  std::uint64_t v[4] = {0, 0, 0, 0};
  // After ")": the first token is field 3 (state).
  for (int i = 3; i <= 17; ++i) {
    if (!(rest >> field)) return false;
    if (i >= 14) v[i - 14] = std::stoull(field);
  }
  *own = v[0] + v[1];
  if (children != nullptr) *children = v[2] + v[3];
  return true;
}

}  // namespace

CpuSample ReadCpu(pid_t pid) {
  CpuSample s;
  const std::string base = "/proc/" + std::to_string(pid);
  try {
    if (!ReadStatTicks(base + "/stat", &s.ticks, nullptr)) return s;
  } catch (const std::exception&) {
    return s;
  }
  DIR* d = ::opendir((base + "/task").c_str());
  if (d == nullptr) return s;
  // Bounded: a process has far fewer threads than this.
  for (int i = 0; i < 100000; ++i) {
    const dirent* e = ::readdir(d);
    if (e == nullptr) break;
    if (e->d_name[0] == '.') continue;
    std::ifstream in(base + "/task/" + e->d_name + "/schedstat");
    std::uint64_t run_ns = 0;
    if (in >> run_ns) s.thread_ns[std::atoi(e->d_name)] = run_ns;
  }
  ::closedir(d);
  s.ok = true;
  return s;
}

MachineCpu ReadMachineCpu() {
  MachineCpu m;
  std::ifstream in("/proc/stat");
  std::string cpu;
  std::uint64_t v[8] = {0, 0, 0, 0, 0, 0, 0, 0};  // user nice system idle iowait irq softirq steal
  if (!(in >> cpu) || cpu != "cpu") return m;
  for (auto& x : v) {
    if (!(in >> x)) return m;
  }
  m.busy = v[0] + v[1] + v[2] + v[5] + v[6] + v[7];
  m.total = m.busy + v[3] + v[4];
  m.ok = true;
  return m;
}

std::map<int, std::uint64_t> ReadAllProcessTicks() {
  std::map<int, std::uint64_t> out;
  DIR* d = ::opendir("/proc");
  if (d == nullptr) return out;
  for (int i = 0; i < 1000000; ++i) {  // bounded: far more than any pid count
    const dirent* e = ::readdir(d);
    if (e == nullptr) break;
    if (e->d_name[0] < '1' || e->d_name[0] > '9') continue;
    std::uint64_t own = 0, children = 0;
    try {
      if (ReadStatTicks(std::string("/proc/") + e->d_name + "/stat", &own, &children)) {
        out[std::atoi(e->d_name)] = own + children;
      }
    } catch (const std::exception&) {
      // a malformed line: skip the process
    }
  }
  ::closedir(d);
  return out;
}

std::uint64_t OtherProcessTicks(const std::map<int, std::uint64_t>& a,
                                const std::map<int, std::uint64_t>& b,
                                const std::vector<int>& exclude) {
  std::uint64_t d = 0;
  for (const auto& [pid, ticks] : b) {
    if (std::find(exclude.begin(), exclude.end(), pid) != exclude.end()) continue;
    const auto it = a.find(pid);
    if (it == a.end()) continue;  // started in the window: seen once its parent reaps it
    if (ticks > it->second) d += ticks - it->second;
  }
  return d;
}

std::string LoadAverage() {
  std::ifstream in("/proc/loadavg");
  std::string a, b, c;
  if (!(in >> a >> b >> c)) return "";
  return a + " " + b + " " + c;
}

std::string PlantId(int i) { return "load" + std::to_string(i); }

std::string MakeServerConfig(const ServerConfigParams& p) {
  using nlohmann::json;
  // The controller of config/server.json (the cloud-in-the-loop mass plant).
  const json controller = {{"model", {{"kind", "mass"}, {"mass_kg", p.mass_kg}}},
                           {"eso",
                            {{"kind", "static"},
                             {"discretization", "zoh"},
                             {"mapping", "exact"},
                             {"eigenvalues_rad_s", {-1.0, -1.0, -1.0}}}},
                           {"control",
                            {{"discretization", "zoh"},
                             {"mapping", "exact"},
                             {"eigenvalues_rad_s", {-0.8, -0.8}},
                             {"u_min", {-500.0}},
                             {"u_max", {500.0}}}},
                           {"reference", {{"v_max", 1.0}, {"a_max", 0.5}}},
                           {"interval", {{"min_interval_s", 1e-06}, {"max_interval_s", 5.0}}},
                           {"history_capacity", 64},
                           {"command_capacity", 256},
                           {"predict_to_apply", true}};
  json plants = json::array();
  for (int i = 0; i < p.plants; ++i) {
    plants.push_back(
        {{"id", PlantId(i)},
         {"controller", controller},
         {"timing", {{"mode", "stamp"}}},
         {"execution", {{"mode", "on_measurement"}}},
         {"command", {{"valid_us", p.valid_us}, {"apply_margin_us", 0}, {"horizon_steps", 0}}},
         {"max_payload_bytes", 4096}});
  }
  const json config = {{"server_id", p.server_id},
                       {"topic_prefix", p.topic_prefix},
                       {"broker",
                        {{"uri", p.broker_uri},
                         {"keepalive_s", 10},
                         {"reconnect_min_s", 1},
                         {"reconnect_max_s", 8}}},
                       {"workers", p.workers},
                       {"state_rate_hz", p.state_rate_hz},
                       {"counters_log_period_s", p.counters_log_period_s},
                       {"plants", std::move(plants)}};
  return config.dump(2) + "\n";
}

std::string MakeMosquittoConfig(int port) {
  // config/mosquitto.conf (the deployed broker) on another port.
  return "listener " + std::to_string(port) +
         " 127.0.0.1\n"
         "allow_anonymous true\n"
         "persistence false\n"
         "set_tcp_nodelay true\n"
         "log_dest stderr\n"
         "log_type error\n"
         "log_type warning\n"
         "log_type notice\n";
}

}  // namespace aemc::load
