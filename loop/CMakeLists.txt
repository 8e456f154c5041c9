# aemc::loop: the loop core shared by the daemon, the simulator, aemc-plant, the tests and the
# load generator. Above control/ and the plant library; no MQTT, no JSON, no clock.
add_library(aemc_loop
  src/plant_station.cpp
  src/seq_window.cpp
  src/server_loop.cpp)
add_library(aemc::loop ALIAS aemc_loop)
target_include_directories(aemc_loop PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(aemc_loop PUBLIC aemc::control aemc::plant)
target_compile_features(aemc_loop PUBLIC cxx_std_17)
aemc_target_settings(aemc_loop)
