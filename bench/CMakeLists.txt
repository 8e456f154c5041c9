# Benchmarks: programs that print figures (never timed assertions in tests).
find_package(benchmark REQUIRED)
add_executable(aemc-bench-control control_bench.cpp)
target_link_libraries(aemc-bench-control PRIVATE aemc::control benchmark::benchmark)
aemc_target_settings(aemc-bench-control)

# aemc-bench-engine: the daemon's per-message path in process (payload -> Engine -> command).
if(TARGET aemc_server)
  add_executable(aemc-bench-engine engine_bench.cpp)
  target_link_libraries(aemc-bench-engine PRIVATE aemc::server benchmark::benchmark)
  target_compile_definitions(aemc-bench-engine PRIVATE AEMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  aemc_target_settings(aemc-bench-engine)
endif()

# aemc-load: N simulated plants over MQTT against aemc-server (docs/results.md, "Daemon load").
# It spawns mosquitto and aemc-server with the child-process helpers of aemc_test_support.
if(TARGET aemc_mqtt AND TARGET aemc_proto AND TARGET CLI11::CLI11)
  if(NOT TARGET aemc_test_support)
    add_subdirectory(${PROJECT_SOURCE_DIR}/tests/support ${CMAKE_BINARY_DIR}/tests/support)
  endif()
  add_executable(aemc-load load.cpp load_mqtt.cpp load_support.cpp)
  target_link_libraries(aemc-load PRIVATE aemc::loop aemc::proto_loop aemc::proto aemc::mqtt aemc::test_support
                                          nlohmann_json::nlohmann_json CLI11::CLI11
                                          Threads::Threads)
  aemc_target_settings(aemc-load)
  if(TARGET aemc-server)
    add_dependencies(aemc-load aemc-server)  # spawned from the same bin/ by default
  endif()
endif()
