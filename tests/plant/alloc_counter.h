// Counts global operator new calls while armed (the replacement lives in alloc_counter.cpp, its
// own translation unit so the compiler cannot pair inlined new/free calls).
#pragma once

namespace aemc::plant::test {

/// Starts counting from zero.
void start_counting_allocations();
/// Stops counting and returns the number of operator new calls since the start.
long stop_counting_allocations();

}  // namespace aemc::plant::test
