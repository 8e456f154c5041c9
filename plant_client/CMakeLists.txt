# plant_client: the plant models, network impairments and plant-side command buffer
# (library aemc::plant, shared by aemc-sim and aemc-plant), then the aemc-plant executable.

add_library(aemc_plant
  src/command_buffer.cpp
  src/disturbance.cpp
  src/json_config.cpp
  src/link.cpp
  src/mass.cpp
  src/noise.cpp
  src/rng.cpp
  src/rotary.cpp
  src/validate.cpp
)
add_library(aemc::plant ALIAS aemc_plant)
target_include_directories(aemc_plant
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:include>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_compile_features(aemc_plant PUBLIC cxx_std_17)
# nlohmann_json is public because json_config.h names nlohmann::json (forward header only).
target_link_libraries(aemc_plant PUBLIC nlohmann_json::nlohmann_json)
aemc_target_settings(aemc_plant)

# ---- aemc-plant executable (issue 5): one block, added here by its owner ----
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
  PUBLIC aemc::plant aemc::proto aemc::controller_config aemc::mqtt nlohmann_json::nlohmann_json
         spdlog::spdlog Threads::Threads
  PRIVATE CLI11::CLI11)
target_compile_definitions(aemc_plant_app PRIVATE AEMC_VERSION="${PROJECT_VERSION}")
aemc_target_settings(aemc_plant_app)

add_executable(aemc-plant main.cpp)
target_link_libraries(aemc-plant PRIVATE aemc::plant_app)
aemc_target_settings(aemc-plant)
