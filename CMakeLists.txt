# aemc: asynchronous Embedded Model Control for networked control.
cmake_minimum_required(VERSION 3.25)
project(aemc VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

option(BUILD_TESTING "Build the tests" ON)
option(AEMC_WERROR "Treat warnings as errors (on in CI)" OFF)
option(AEMC_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(AEMC_BUILD_BENCH "Build the benchmarks" ON)
option(AEMC_FUZZ "Build the libFuzzer targets (needs clang)" OFF)
set(AEMC_DEPS_DIR "${CMAKE_CURRENT_SOURCE_DIR}/.deps" CACHE PATH
    "Project-local prefix that scripts/setup fills (Paho MQTT C++)")

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
include(AemcHelpers)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(spdlog REQUIRED)
find_package(CLI11 CONFIG QUIET)
find_package(Threads REQUIRED)
# Paho MQTT C++ is only ever taken from the project-local prefix that scripts/setup builds.
find_package(PahoMqttCpp 1.2.0 EXACT CONFIG REQUIRED
             PATHS "${AEMC_DEPS_DIR}/paho-mqtt-cpp-1.2.0" NO_DEFAULT_PATH)

if(BUILD_TESTING)
  enable_testing()
  find_package(GTest REQUIRED)
endif()

# Parts to build (all by default); a subset speeds up work on one part.
set(AEMC_PARTS "control;proto;plant;loop;plant_client;server;sim;cluster" CACHE STRING "Parts to build")
# aemc-server links the cluster library (its optional "cluster" section).
if("server" IN_LIST AEMC_PARTS AND NOT "cluster" IN_LIST AEMC_PARTS)
  list(APPEND AEMC_PARTS cluster)
endif()
foreach(part ${AEMC_PARTS})
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
# Wire <-> loop message conversions, above both (server, aemc-plant, aemc-load, tests).
if(TARGET aemc_proto AND TARGET aemc_loop)
  add_subdirectory(proto/loop)
  # The C API of the plant station and codec (aemc/plant_c.h), above proto_loop.
  add_subdirectory(plant_c)
endif()
# Examples built with the project (a C++ plant on the SDK; run by tests/examples). Not in the
# sanitizer build (CI time): its one test is a paced closed loop, run in the Release pass; the
# SDK's code runs under ASan in plant_sdk_test and in aemc-plant (integration_fused).
if(TARGET aemc_plant_sdk AND NOT AEMC_SANITIZE)
  add_subdirectory(examples/cpp_plant)
endif()
# cmake --install, the exported CMake package and CPack (the Debian package of the daemon).
include(AemcInstall)
if(AEMC_BUILD_BENCH AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench/CMakeLists.txt)
  add_subdirectory(bench)
endif()
if(BUILD_TESTING)
  add_subdirectory(tests)
endif()
# libFuzzer targets (clang): scripts/fuzz configures a separate build with AEMC_FUZZ=ON.
if(AEMC_FUZZ)
  add_subdirectory(tests/fuzz)
endif()
