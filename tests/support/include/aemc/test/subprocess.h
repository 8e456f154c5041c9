// A child process for integration tests: started with argv, output to a file, signalled,
// waited for with a timeout, killed in the destructor.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <functional>
#include <optional>
#include <string>
#include <vector>

namespace aemc::test {

class Subprocess {
 public:
  Subprocess() = default;
  /// Starts argv[0] (a path) with `argv`; stdout and stderr go to `log_file` (truncated).
  /// The child gets SIGKILL if the test process dies. @throws std::runtime_error.
  Subprocess(const std::vector<std::string>& argv, const std::string& log_file);
  ~Subprocess();
  Subprocess(Subprocess&& other) noexcept;
  Subprocess& operator=(Subprocess&& other) noexcept;
  Subprocess(const Subprocess&) = delete;
  Subprocess& operator=(const Subprocess&) = delete;

  pid_t pid() const { return pid_; }
  /// True while started and not yet reaped.
  bool running();
  void Signal(int sig);
  /// Waits up to `timeout` for the exit; the exit code (128 + signal if killed by one), or
  /// nullopt on timeout.
  std::optional<int> Wait(std::chrono::milliseconds timeout);
  /// SIGKILL and reap (no-op if not running).
  void Kill();
  const std::string& log_file() const { return log_file_; }
  /// The log so far.
  std::string ReadLog() const;

 private:
  pid_t pid_ = -1;
  std::optional<int> exit_code_;
  std::string log_file_;
};

/// Polls `ready` every 10 ms until it returns true. @throws std::runtime_error with the
/// process's log if `process` exits first ("<what> exited at start-up") or `timeout` passes
/// ("<what> not ready after <timeout> ms"; the process is killed then).
void WaitReady(Subprocess& process, const std::function<bool()>& ready,
               std::chrono::milliseconds timeout, const std::string& what);

/// A fresh directory under $TMPDIR (or /tmp), removed with its files by the destructor.
class TempDir {
 public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::string& path() const { return path_; }
  /// path()/name, written with `content`.
  std::string Write(const std::string& name, const std::string& content) const;

 private:
  std::string path_;
};

/// A TCP port on 127.0.0.1 that was free a moment ago (bound to port 0, then released).
int FreeLoopbackPort();
/// True if something accepts TCP connections on 127.0.0.1:port.
bool CanConnect(int port);

}  // namespace aemc::test
