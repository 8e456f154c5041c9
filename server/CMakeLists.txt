# aemc_server: configuration, plant sessions, the threaded runtime and the CLI of aemc-server;
# aemc-server itself is a thin main() over it.
# Metrics and health over HTTP: Debian's prometheus-cpp (the registry's data model and text
# serialisation, core library only) and civetweb (the HTTP server for /metrics, /livez,
# /readyz); systemd notifications: libsystemd (sd_notify).
find_package(prometheus-cpp CONFIG REQUIRED)
find_package(civetweb CONFIG REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBSYSTEMD REQUIRED IMPORTED_TARGET libsystemd)

add_library(aemc_server
  src/cli.cpp
  src/config.cpp
  src/counters.cpp
  src/engine.cpp
  src/health_http.cpp
  src/metrics.cpp
  src/server.cpp
  src/session.cpp
  src/systemd.cpp
  src/version.cpp)
add_library(aemc::server ALIAS aemc_server)
target_include_directories(aemc_server PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(aemc_server
  PUBLIC aemc::control aemc::loop aemc::proto_loop aemc::proto aemc::controller_config aemc::mqtt
         aemc::mqtt_config aemc::cluster
         nlohmann_json::nlohmann_json spdlog::spdlog Threads::Threads
  PRIVATE CLI11::CLI11 prometheus-cpp::core civetweb::civetweb PkgConfig::LIBSYSTEMD)
target_compile_definitions(aemc_server PRIVATE AEMC_VERSION="${PROJECT_VERSION}")
aemc_target_settings(aemc_server)

add_executable(aemc-server main.cpp)
target_link_libraries(aemc-server PRIVATE aemc::server)
aemc_target_settings(aemc-server)
