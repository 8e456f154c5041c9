// At most one log line per key and interval, and how many were held back: bad input from the
// network must not flood the log.
#pragma once

#include <chrono>
#include <cstdint>
#include <map>
#include <string>

namespace aemc::plant_sdk {

class RateLimiter {
 public:
  using Clock = std::chrono::steady_clock;
  explicit RateLimiter(double interval_s)
      : interval_(std::chrono::duration_cast<Clock::duration>(
            std::chrono::duration<double>(interval_s))) {}
  /// True if a line may be written now; *suppressed is the count held back since the last one.
  bool Allow(const std::string& key, Clock::time_point now, std::uint64_t* suppressed) {
    Entry& e = entries_[key];
    if (e.logged && now - e.last < interval_) {
      ++e.suppressed;
      return false;
    }
    *suppressed = e.suppressed;
    e = Entry{true, now, 0};
    return true;
  }

  /// " (N more since the last report)", or empty for none.
  static std::string Suffix(std::uint64_t suppressed) {
    return suppressed ? " (" + std::to_string(suppressed) + " more since the last report)" : "";
  }

 private:
  struct Entry {
    bool logged = false;
    Clock::time_point last;
    std::uint64_t suppressed = 0;
  };
  Clock::duration interval_;
  std::map<std::string, Entry> entries_;
};

}  // namespace aemc::plant_sdk
