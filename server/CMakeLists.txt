# aemc_server: configuration, plant sessions, the threaded runtime and the CLI of aemc-server;
# aemc-server itself is a thin main() over it.
add_library(aemc_server
  src/cli.cpp
  src/config.cpp
  src/counters.cpp
  src/engine.cpp
  src/server.cpp
  src/session.cpp
  src/version.cpp)
add_library(aemc::server ALIAS aemc_server)
target_include_directories(aemc_server PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(aemc_server
  PUBLIC aemc::control aemc::loop aemc::proto_loop aemc::proto aemc::controller_config aemc::mqtt
         nlohmann_json::nlohmann_json spdlog::spdlog Threads::Threads
  PRIVATE CLI11::CLI11)
target_compile_definitions(aemc_server PRIVATE AEMC_VERSION="${PROJECT_VERSION}")
aemc_target_settings(aemc_server)

add_executable(aemc-server main.cpp)
target_link_libraries(aemc-server PRIVATE aemc::server)
aemc_target_settings(aemc-server)
