# plant: the plant library aemc::plant (plant models, network impairments, plant-side command
# buffer; no MQTT). Below the loop core; aemc-sim and the aemc-plant application sit on top.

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
# nlohmann_json is public because json_config.h names nlohmann::json (forward header only):
# the config readers are set-up code shared by aemc-sim and aemc-plant; the models, links and
# the command buffer never touch JSON.
target_link_libraries(aemc_plant PUBLIC nlohmann_json::nlohmann_json)
aemc_target_settings(aemc_plant)
