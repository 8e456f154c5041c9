// aemc-load helpers: latency summaries, process CPU from /proc, the generated daemon and
// broker configurations.
#pragma once

#include <sys/types.h>

#include <cstdint>
#include <map>
#include <string>
#include <vector>

namespace aemc::load {

/// Nearest-rank summary of a sample of durations [us].
struct Summary {
  std::size_t count = 0;
  double p50_us = 0.0;
  double p99_us = 0.0;
  double max_us = 0.0;
  double mean_us = 0.0;
};

/// Sorts `v` and summarises it (all zero for an empty sample).
Summary Summarize(std::vector<std::int64_t>& v);

/// CPU time consumed by a process so far.
struct CpuSample {
  bool ok = false;
  /// utime + stime from /proc/<pid>/stat, in clock ticks (sysconf(_SC_CLK_TCK) per second).
  std::uint64_t ticks = 0;
  /// Run time of each live thread from /proc/<pid>/task/<tid>/schedstat [ns]: nanosecond
  /// resolution, but threads that ended are not in it.
  std::map<int, std::uint64_t> thread_ns;
};

/// CPU time between two samples of one process from the per-thread run times [ns]: threads
/// alive at `b` count from `a` (or from their start if they are new); threads that ended in
/// between are missing (the utime + stime ticks include them).
std::uint64_t SchedDeltaNs(const CpuSample& a, const CpuSample& b);

/// Reads /proc for `pid`; ok = false if the process is gone or /proc is unreadable.
CpuSample ReadCpu(pid_t pid);

/// Whole-machine CPU time from the "cpu" line of /proc/stat [clock ticks].
struct MachineCpu {
  bool ok = false;
  std::uint64_t busy = 0;   ///< user + nice + system + irq + softirq + steal
  std::uint64_t total = 0;  ///< busy + idle + iowait
};
MachineCpu ReadMachineCpu();

/// utime + stime + cutime + cstime of every process in /proc, by pid [clock ticks]. The
/// children's fields catch short-lived processes (compilers) once their parent reaps them.
std::map<int, std::uint64_t> ReadAllProcessTicks();

/// CPU of the processes alive at `b`, except `exclude`, between the two readings [ticks]:
/// what other work took from the machine meanwhile.
std::uint64_t OtherProcessTicks(const std::map<int, std::uint64_t>& a,
                                const std::map<int, std::uint64_t>& b,
                                const std::vector<int>& exclude);

/// The first three fields of /proc/loadavg ("" if unreadable).
std::string LoadAverage();

/// Clock ticks per second (sysconf(_SC_CLK_TCK)).
long TicksPerSecond();

/// Parameters of the generated aemc-server configuration.
struct ServerConfigParams {
  std::string server_id = "aemc-load";
  std::string topic_prefix = "aemc/v1";
  std::string broker_uri = "tcp://127.0.0.1:1883";
  int plants = 1;
  int workers = 2;
  double state_rate_hz = 1.0;
  double counters_log_period_s = 10.0;
  double mass_kg = 50.0;
  std::int64_t valid_us = 10000000;
};

/// Plant id of plant i: "load<i>".
std::string PlantId(int i);

/// A daemon configuration (docs/config-server.md) with `plants` mass plants load0..: stamp
/// timing, on-measurement execution (one command per measurement, with in_reply_to), no
/// horizon, `valid_us` validity, the controller of config/server.json.
std::string MakeServerConfig(const ServerConfigParams& p);

/// A mosquitto configuration: one listener on 127.0.0.1:port, anonymous, no persistence,
/// and only error, warning and notice logs (logging every PUBLISH would load the broker).
std::string MakeMosquittoConfig(int port);

}  // namespace aemc::load
