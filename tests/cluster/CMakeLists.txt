# aemc::cluster: the pure parts (hash, fair share, base64, config checks; label unit), and the
# etcd client and shard ownership against a real etcd on loopback ports (label cluster).
aemc_add_test(NAME cluster_unit_test LABEL unit
  SOURCES base64_test.cpp config_test.cpp fencing_test.cpp shards_test.cpp
  LIBS aemc::cluster)
if(NOT TARGET aemc_test_support)
  add_subdirectory(${CMAKE_CURRENT_SOURCE_DIR}/../support ${CMAKE_BINARY_DIR}/tests/support)
endif()
find_program(AEMC_ETCD_EXE etcd PATHS /usr/bin NO_DEFAULT_PATH)
if(NOT AEMC_ETCD_EXE)
  set(AEMC_ETCD_EXE /usr/bin/etcd)  # scripts/setup installs Debian's etcd-server
endif()
aemc_add_test(NAME cluster_etcd_test LABEL cluster TIMEOUT 60
  SOURCES etcd_client_test.cpp ownership_test.cpp sigstop_test.cpp
  LIBS aemc::cluster aemc::test_support spdlog::spdlog)
target_compile_definitions(cluster_etcd_test PRIVATE AEMC_ETCD_EXE="${AEMC_ETCD_EXE}")
# One ownership instance per process, for the SIGSTOP/SIGCONT test.
add_executable(cluster_member member_main.cpp)
aemc_target_settings(cluster_member)
target_link_libraries(cluster_member PRIVATE aemc::cluster spdlog::spdlog)
set_target_properties(cluster_member PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
add_dependencies(cluster_etcd_test cluster_member)
target_compile_definitions(cluster_etcd_test PRIVATE
  AEMC_CLUSTER_MEMBER_EXE="$<TARGET_FILE:cluster_member>")
# Three aemc-server processes, 30 plants simulated in the test (loop::PlantStation) and 3
# aemc-plant processes on the e2e case's mass plant, one etcd and one mosquitto: ownership, a
# rolling restart, an etcd restart, fencing across SIGSTOP/SIGCONT, the take-over after kill -9
# (with the tracking error against the steady e2e bound, from aemc-sim) and SIGTERM. Release
# pass only (CI time: about 30 s of processes and 50 s of compiling under ASan); the cluster
# code runs under ASan in cluster_reload_test and the daemon's sessions in server_reload_test.
if(TARGET aemc-server AND TARGET aemc-plant AND TARGET aemc-sim AND NOT AEMC_SANITIZE)
  aemc_add_test(NAME cluster_server_test LABEL cluster TIMEOUT 120
    SOURCES server_cluster_test.cpp ${PROJECT_SOURCE_DIR}/bench/load_support.cpp
    LIBS aemc::cluster aemc::test_support aemc::loop aemc::proto_loop aemc::proto aemc::mqtt
         nlohmann_json::nlohmann_json spdlog::spdlog)
  target_include_directories(cluster_server_test PRIVATE ${PROJECT_SOURCE_DIR}/bench)
  target_compile_definitions(cluster_server_test PRIVATE AEMC_ETCD_EXE="${AEMC_ETCD_EXE}"
    AEMC_SERVER_EXE="$<TARGET_FILE:aemc-server>" AEMC_PLANT_EXE="$<TARGET_FILE:aemc-plant>"
    AEMC_SIM_EXE="$<TARGET_FILE:aemc-sim>" AEMC_CONFIG_DIR="${PROJECT_SOURCE_DIR}/config")
  add_dependencies(cluster_server_test aemc-server aemc-plant aemc-sim)
endif()
# One in-process cluster instance (aemc::server) on a real etcd and mosquitto: a reload's new
# plant is commanded under its shard's claim, and Ready() (/readyz) follows the lease.
if(TARGET aemc_server)
  aemc_add_test(NAME cluster_reload_test LABEL cluster TIMEOUT 60
    SOURCES reload_cluster_test.cpp
    LIBS aemc::server aemc::cluster aemc::test_support aemc::proto nlohmann_json::nlohmann_json)
  target_compile_definitions(cluster_reload_test PRIVATE AEMC_ETCD_EXE="${AEMC_ETCD_EXE}")
  target_include_directories(cluster_reload_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/server)
endif()
