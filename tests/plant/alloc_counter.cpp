// Replacement global operator new/delete that count allocations for the no-allocation tests.
#include "alloc_counter.h"

#include <atomic>
#include <cstdlib>
#include <new>

namespace {
std::atomic<bool> g_armed{false};
std::atomic<long> g_count{0};
}  // namespace

void* operator new(std::size_t size) {
  if (g_armed.load(std::memory_order_relaxed)) g_count.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(size == 0 ? 1 : size)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

namespace aemc::plant::test {

void start_counting_allocations() {
  g_count.store(0);
  g_armed.store(true);
}

long stop_counting_allocations() {
  g_armed.store(false);
  return g_count.load();
}

}  // namespace aemc::plant::test
