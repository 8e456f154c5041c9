// Fencing of commands by their seq: the epoch of the shard claim in the seq's high bits, and a
// thread-safe view of one instance's ownership for the publishing path (docs/protocol.md,
// "Command seqs in a cluster").
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>

namespace aemc::cluster {

/// A command seq in a cluster is (epoch + kSeqEpochBase) * 2^kSeqEpochShift + n, with epoch the
/// create_revision of the shard claim under which the command was sent and n = 1, 2, ... the
/// command's number in that claim's session. The base puts every cluster seq above the
/// single-instance seqs (microseconds since 1970, below 4096 * 2^40 until the year 2109), so a
/// running plant moved from one server to a cluster takes the cluster's commands at once.
constexpr int kSeqEpochShift = 40;
constexpr std::int64_t kSeqEpochBase = 4096;
/// Largest epoch with a seq below 2^63 (kept inside int64 for every JSON reader).
constexpr std::int64_t kMaxSeqEpoch =
    (std::int64_t{1} << (63 - kSeqEpochShift)) - 1 - kSeqEpochBase;
/// Commands per claim before its seqs would reach the next epoch's.
constexpr std::uint64_t kSeqsPerEpoch = (std::uint64_t{1} << kSeqEpochShift) - 1;

/// The first seq of a session started under `epoch`: (epoch + base) << shift | 1; nullopt if
/// epoch is not in [1, kMaxSeqEpoch].
std::optional<std::uint64_t> FirstSeqOfEpoch(std::int64_t epoch);
/// The epoch a cluster seq was sent under (seq >> shift) - base; 0 for a seq below the first
/// epoch's (a single-instance seq).
std::int64_t EpochOfSeq(std::uint64_t seq);

/// What the publishing threads read of one instance's ownership, written by the one thread
/// that steps cluster::Ownership. Lock-free: an atomic publish deadline and one atomic epoch per
/// shard (0: not held).
class OwnershipView {
 public:
  using Clock = std::chrono::steady_clock;
  /// @pre shards >= 1.
  explicit OwnershipView(int shards);

  /// Ownership::Owns() as of the writer's last update: held and now < the deadline.
  bool Owns(int shard, Clock::time_point now) const;
  bool MayPublish(Clock::time_point now) const;
  /// The epoch of a held shard, 0 if not held (whatever the deadline).
  std::int64_t Epoch(int shard) const;
  int shards() const { return shards_; }
  /// Shards held (whatever the deadline).
  int held() const;

  // The writer's side (the ownership thread).
  void Set(int shard, std::int64_t epoch);
  void Clear(int shard);
  void SetDeadline(Clock::time_point deadline);

 private:
  int shards_;
  std::unique_ptr<std::atomic<std::int64_t>[]> epochs_;
  std::atomic<std::int64_t> deadline_ns_{0};  // steady clock since its epoch; 0: none
};

}  // namespace aemc::cluster
