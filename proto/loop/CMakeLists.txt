# aemc::proto_loop: wire messages <-> the loop core's typed messages (above both proto and loop;
# added by the top-level CMakeLists.txt once both exist).
add_library(aemc_proto_loop src/loop_messages.cpp)
add_library(aemc::proto_loop ALIAS aemc_proto_loop)
target_include_directories(aemc_proto_loop PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(aemc_proto_loop PUBLIC aemc::proto aemc::loop)
aemc_target_settings(aemc_proto_loop)
