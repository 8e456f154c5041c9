# plant_client: the aemc-plant application, a host on top of the loop core (aemc::loop, whose
# PlantStation drives the plant library aemc::plant from plant/).

# aemc_plant_sdk: the plant side of protocol v1 over MQTT for a user's own hardware (the
# station with an MQTT binding, pacing, config). Its time-driven core (PlantCore) is under both
# PlantClient and aemc-plant.
add_library(aemc_plant_sdk
  sdk/src/broker.cpp
  sdk/src/command_intake.cpp
  sdk/src/config.cpp
  sdk/src/pacer.cpp
  sdk/src/plant_client.cpp
  sdk/src/plant_core.cpp
  sdk/src/signals.cpp)
add_library(aemc::plant_sdk ALIAS aemc_plant_sdk)
target_include_directories(aemc_plant_sdk PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/sdk/include>)
target_link_libraries(aemc_plant_sdk
  PUBLIC aemc::loop aemc::proto_loop aemc::plant aemc::proto aemc::controller_config aemc::mqtt
         aemc::mqtt_config
         nlohmann_json::nlohmann_json Threads::Threads
  PRIVATE spdlog::spdlog)
target_compile_definitions(aemc_plant_sdk PRIVATE AEMC_VERSION="${PROJECT_VERSION}")
aemc_target_settings(aemc_plant_sdk)

# aemc_plant_app: config, the paced loop, summary and CLI of aemc-plant (tests link it);
# aemc-plant itself is a thin main() over it.
add_library(aemc_plant_app
  app/src/app.cpp
  app/src/cli.cpp
  app/src/config.cpp
  app/src/summary.cpp)
add_library(aemc::plant_app ALIAS aemc_plant_app)
target_include_directories(aemc_plant_app PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/app/include>)
target_link_libraries(aemc_plant_app
  PUBLIC aemc::plant_sdk aemc::loop aemc::proto_loop aemc::plant aemc::plant_sensors aemc::plant_linear aemc::proto
         aemc::controller_config aemc::mqtt nlohmann_json::nlohmann_json spdlog::spdlog
         Threads::Threads
  PRIVATE CLI11::CLI11)
target_compile_definitions(aemc_plant_app PRIVATE AEMC_VERSION="${PROJECT_VERSION}")
aemc_target_settings(aemc_plant_app)

add_executable(aemc-plant main.cpp)
target_link_libraries(aemc-plant PRIVATE aemc::plant_app)
aemc_target_settings(aemc-plant)
