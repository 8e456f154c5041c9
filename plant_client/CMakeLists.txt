# plant_client: the aemc-plant application, a host on top of the loop core (aemc::loop, whose
# PlantStation drives the plant library aemc::plant from plant/).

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
  PUBLIC aemc::loop aemc::proto_loop aemc::plant aemc::proto aemc::controller_config aemc::mqtt
         nlohmann_json::nlohmann_json spdlog::spdlog Threads::Threads
  PRIVATE CLI11::CLI11)
target_compile_definitions(aemc_plant_app PRIVATE AEMC_VERSION="${PROJECT_VERSION}")
aemc_target_settings(aemc_plant_app)

add_executable(aemc-plant main.cpp)
target_link_libraries(aemc-plant PRIVATE aemc::plant_app)
aemc_target_settings(aemc-plant)
