# aemc-server tests: session logic and the threaded runtime with an in-process fake transport
# (unit), and the daemon against a real mosquitto per test (integration).
if(NOT TARGET aemc_test_support)
  add_subdirectory(${CMAKE_CURRENT_SOURCE_DIR}/../support ${CMAKE_BINARY_DIR}/tests/support)
endif()

# civetweb's client for the GETs of the metrics and health endpoint.
find_package(civetweb CONFIG REQUIRED)

aemc_add_test(NAME server_unit_test LABEL unit
  SOURCES config_test.cpp session_test.cpp server_test.cpp metrics_test.cpp
          checkpoint_session_test.cpp mimo_session_test.cpp reload_unit_test.cpp
  LIBS aemc::server aemc::test_support civetweb::civetweb)
target_compile_definitions(server_unit_test PRIVATE AEMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

aemc_add_test(NAME server_integration_test LABEL integration TIMEOUT 90
  SOURCES integration_test.cpp
  LIBS aemc::server aemc::test_support)
target_compile_definitions(server_integration_test PRIVATE
  AEMC_SERVER_EXE="$<TARGET_FILE:aemc-server>" AEMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(server_integration_test aemc-server)

# Its own executable: it replaces the C allocator's entry points to count every allocation.
aemc_add_test(NAME server_no_alloc_test LABEL unit
  SOURCES no_alloc_path_test.cpp
  LIBS aemc::server)

# The shipped hardened broker configuration (config/mosquitto-acl.conf and its ACL) with the
# daemon: plant users reach only their own topics.
aemc_add_test(NAME server_broker_acl_test LABEL integration TIMEOUT 90
  SOURCES broker_acl_test.cpp
  LIBS aemc::server aemc::test_support)
target_compile_definitions(server_broker_acl_test PRIVATE AEMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# aemc-server --metrics against a real mosquitto: /readyz, /livez, /metrics against the counters
# topic, bad values and a busy port, systemd's READY=1 and WATCHDOG=1 on a socket of the test's.
aemc_add_test(NAME server_metrics_integration_test LABEL integration TIMEOUT 90
  SOURCES metrics_integration_test.cpp
  LIBS aemc::server aemc::test_support civetweb::civetweb)
target_compile_definitions(server_metrics_integration_test PRIVATE
  AEMC_SERVER_EXE="$<TARGET_FILE:aemc-server>")
add_dependencies(server_metrics_integration_test aemc-server)

# aemc-server's SIGHUP reload against a real mosquitto: plants added, changed and removed at run
# time, unchanged ones untouched, bad files refused and counted.
aemc_add_test(NAME server_reload_test LABEL integration TIMEOUT 60
  SOURCES reload_test.cpp
  LIBS aemc::server aemc::test_support)
target_compile_definitions(server_reload_test PRIVATE AEMC_SERVER_EXE="$<TARGET_FILE:aemc-server>")
add_dependencies(server_reload_test aemc-server)
