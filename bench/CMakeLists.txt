# Benchmarks: programs that print figures (never timed assertions in tests).
find_package(benchmark REQUIRED)
add_executable(aemc-bench-control control_bench.cpp)
target_link_libraries(aemc-bench-control PRIVATE aemc::control benchmark::benchmark)
aemc_target_settings(aemc-bench-control)
