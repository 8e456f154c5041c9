// Epoch seqs and the lock-free ownership view.
#include "aemc/cluster/fencing.h"

namespace aemc::cluster {

std::optional<std::uint64_t> FirstSeqOfEpoch(std::int64_t epoch) {
  if (epoch < 1 || epoch > kMaxSeqEpoch) return std::nullopt;
  return (static_cast<std::uint64_t>(epoch + kSeqEpochBase) << kSeqEpochShift) | 1U;
}

std::int64_t EpochOfSeq(std::uint64_t seq) {
  const auto high = static_cast<std::int64_t>(seq >> kSeqEpochShift);
  return high > kSeqEpochBase ? high - kSeqEpochBase : 0;
}

OwnershipView::OwnershipView(int shards)
    : shards_(shards), epochs_(new std::atomic<std::int64_t>[static_cast<std::size_t>(shards)]) {
  for (int s = 0; s < shards_; ++s) epochs_[static_cast<std::size_t>(s)].store(0);
}

bool OwnershipView::MayPublish(Clock::time_point now) const {
  const std::int64_t d = deadline_ns_.load(std::memory_order_acquire);
  return d != 0 &&
         std::chrono::duration_cast<std::chrono::nanoseconds>(now.time_since_epoch()).count() < d;
}

bool OwnershipView::Owns(int shard, Clock::time_point now) const {
  return Epoch(shard) != 0 && MayPublish(now);
}

std::int64_t OwnershipView::Epoch(int shard) const {
  if (shard < 0 || shard >= shards_) return 0;
  return epochs_[static_cast<std::size_t>(shard)].load(std::memory_order_acquire);
}

int OwnershipView::held() const {
  int n = 0;
  for (int s = 0; s < shards_; ++s) n += Epoch(s) != 0 ? 1 : 0;
  return n;
}

void OwnershipView::Set(int shard, std::int64_t epoch) {
  if (shard >= 0 && shard < shards_) {
    epochs_[static_cast<std::size_t>(shard)].store(epoch, std::memory_order_release);
  }
}

void OwnershipView::Clear(int shard) { Set(shard, 0); }

void OwnershipView::SetDeadline(Clock::time_point deadline) {
  const std::int64_t ns =
      std::chrono::duration_cast<std::chrono::nanoseconds>(deadline.time_since_epoch()).count();
  deadline_ns_.store(deadline == Clock::time_point{} ? 0 : ns, std::memory_order_release);
}

}  // namespace aemc::cluster
