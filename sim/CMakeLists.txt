# aemc::sim (scenarios, controllers under comparison, the event-driven runner) and aemc-sim.
add_library(aemc_sim src/scenario.cpp src/controllers.cpp src/runner.cpp src/cli.cpp)
add_library(aemc::sim ALIAS aemc_sim)
target_include_directories(aemc_sim PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(aemc_sim PUBLIC aemc::control aemc::loop aemc::plant aemc::plant_sensors aemc::plant_linear aemc::controller_config
                                      nlohmann_json::nlohmann_json
                               PRIVATE CLI11::CLI11)
aemc_target_settings(aemc_sim)

add_executable(aemc-sim main.cpp)
target_link_libraries(aemc-sim PRIVATE aemc::sim)
aemc_target_settings(aemc-sim)
