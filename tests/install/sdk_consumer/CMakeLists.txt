# A lab user's plant project on the installed C++ plant SDK (component plant_sdk), with Paho
# MQTT C++ found through CMAKE_PREFIX_PATH (aemc's .deps).
cmake_minimum_required(VERSION 3.25)
project(aemc_sdk_consumer LANGUAGES CXX)
find_package(aemc 0.1 REQUIRED COMPONENTS plant_sdk)
message(STATUS "aemc found: ${aemc_DIR}")
message(STATUS "PahoMqttCpp found: ${PahoMqttCpp_DIR}")

add_executable(sdk_consumer sdk_consumer.cpp)
target_link_libraries(sdk_consumer PRIVATE aemc::plant_sdk)
set_target_properties(sdk_consumer PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON)
