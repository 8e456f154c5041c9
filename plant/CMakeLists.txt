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

# aemc::plant_sensors: several sensors on one mass plant (spec, JSON reader, seeding), shared by
# aemc-sim and aemc-plant so one seed gives one realisation in both. Apart from aemc_plant so
# that the plant library stays free of the config reader's Eigen.
add_library(aemc_plant_sensors sensors/src/sensors.cpp)
add_library(aemc::plant_sensors ALIAS aemc_plant_sensors)
target_include_directories(aemc_plant_sensors PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/sensors/include>)
target_link_libraries(aemc_plant_sensors PUBLIC aemc_plant PRIVATE aemc_controller_config)
aemc_target_settings(aemc_plant_sensors)

# aemc::plant_linear: the "matrices" plant kind (x' = A x + B u + E d, exact ZOH through
# control::Discretize), shared by aemc-sim and aemc-plant. Apart from aemc_plant for Eigen.
add_library(aemc_plant_linear linear/src/linear.cpp)
add_library(aemc::plant_linear ALIAS aemc_plant_linear)
target_include_directories(aemc_plant_linear PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/linear/include>)
target_link_libraries(aemc_plant_linear PUBLIC aemc_plant aemc::control PRIVATE aemc_controller_config)
aemc_target_settings(aemc_plant_linear)
