# aemc::control: the time-adaptive EMC math. Eigen only: no I/O, no clocks, no threads.
add_library(aemc_control
  src/model.cpp src/discretize.cpp src/poles.cpp src/eso.cpp src/control_law.cpp
  src/reference.cpp src/timing.cpp src/history.cpp src/controller_unit.cpp src/delay.cpp
  src/certificate.cpp src/unit_checkpoint.cpp)
add_library(aemc::control ALIAS aemc_control)
target_include_directories(aemc_control PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(aemc_control PUBLIC Eigen3::Eigen)
target_compile_features(aemc_control PUBLIC cxx_std_17)
set_target_properties(aemc_control PROPERTIES POSITION_INDEPENDENT_CODE ON)
aemc_target_settings(aemc_control)
