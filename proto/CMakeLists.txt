# aemc_proto: the wire protocol v1 (JSON Schemas in schemas/, strict codec, topic names).
add_library(aemc_proto
  src/codec.cpp
  src/codec_fast.cpp
  src/messages.cpp
  src/reject.cpp
  src/topics.cpp)
add_library(aemc::proto ALIAS aemc_proto)
target_include_directories(aemc_proto PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(aemc_proto PUBLIC nlohmann_json::nlohmann_json)
target_compile_features(aemc_proto PUBLIC cxx_std_17)
aemc_target_settings(aemc_proto)

# The schema files, for tests and tools that validate payloads outside C++.
set(AEMC_PROTO_SCHEMA_DIR ${CMAKE_CURRENT_SOURCE_DIR}/schemas CACHE INTERNAL
    "Directory of the protocol v1 JSON Schema files")

if(AEMC_FUZZ)
  # Coverage and sanitizer instrumentation, so libFuzzer sees inside the codec; consumers get
  # the sanitizer runtimes through the interface link options.
  target_compile_options(aemc_proto PRIVATE -fsanitize=fuzzer-no-link,address,undefined
                                            -fno-sanitize-recover=undefined
                                            -fno-omit-frame-pointer -g)
  target_link_options(aemc_proto INTERFACE -fsanitize=address,undefined)
endif()

# aemc::controller_config: JSON -> control::ControllerConfig, shared by aemc-server and aemc-sim.
# (Kept out of aemc_proto so the codec and its fuzzer stay free of Eigen.)
add_library(aemc_controller_config src/controller_config.cpp)
add_library(aemc::controller_config ALIAS aemc_controller_config)
target_include_directories(aemc_controller_config PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(aemc_controller_config PUBLIC aemc::control nlohmann_json::nlohmann_json)
aemc_target_settings(aemc_controller_config)

# aemc::mqtt: the Paho MQTT C++ binding shared by aemc-server and aemc-plant.
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/mqtt/CMakeLists.txt)
  add_subdirectory(mqtt)
endif()
