# aemc::plant_c: the C API of the plant station and codec (aemc/plant_c.h), a shared library
# for C, LabVIEW, MATLAB MEX and Python ctypes users. Only the aemc_* functions are exported
# (exports.map); the C++ libraries inside it stay private to it.
add_library(aemc_plant_c SHARED src/plant_c.cpp)
add_library(aemc::plant_c ALIAS aemc_plant_c)
target_include_directories(aemc_plant_c PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:include>)
target_link_libraries(aemc_plant_c PRIVATE aemc::loop aemc::proto_loop aemc::proto aemc::plant
                                           aemc::controller_config nlohmann_json::nlohmann_json)
target_compile_definitions(aemc_plant_c PRIVATE AEMC_C_BUILDING)
set_target_properties(aemc_plant_c PROPERTIES
  OUTPUT_NAME aemc_plant_c
  VERSION ${PROJECT_VERSION}
  SOVERSION 1  # AEMC_C_API_VERSION
  CXX_VISIBILITY_PRESET hidden
  VISIBILITY_INLINES_HIDDEN ON
  LINK_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/exports.map)
target_link_options(aemc_plant_c PRIVATE
  "LINKER:--version-script=${CMAKE_CURRENT_SOURCE_DIR}/exports.map" "LINKER:--no-undefined")
aemc_target_settings(aemc_plant_c)
# The static libraries linked into the shared one need position independent code.
foreach(lib aemc_control aemc_proto aemc_controller_config aemc_plant aemc_loop aemc_proto_loop)
  set_target_properties(${lib} PROPERTIES POSITION_INDEPENDENT_CODE ON)
endforeach()
