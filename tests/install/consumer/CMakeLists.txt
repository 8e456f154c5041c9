# A project outside aemc that uses the installed package, as a lab user's would.
cmake_minimum_required(VERSION 3.25)
project(aemc_consumer LANGUAGES C CXX)
find_package(aemc 0.1 REQUIRED)
message(STATUS "aemc found: ${aemc_DIR}")

add_executable(cpp_consumer cpp_consumer.cpp)
target_link_libraries(cpp_consumer PRIVATE aemc::control aemc::loop aemc::proto_loop)

add_executable(c_consumer c_consumer.c)
target_link_libraries(c_consumer PRIVATE aemc::plant_c)
set_target_properties(c_consumer PROPERTIES C_STANDARD 99 LINKER_LANGUAGE C)
