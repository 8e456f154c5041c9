# aemc-plant: its logic with an in-process fake transport (unit), and the real binary against a
# real loopback mosquitto with a scripted command publisher (integration).
aemc_add_test(NAME plant_app_test LABEL unit SOURCES app_test.cpp LIBS aemc::plant_app)
target_compile_definitions(plant_app_test PRIVATE AEMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
if(NOT TARGET aemc_test_support)
  add_subdirectory(${CMAKE_CURRENT_SOURCE_DIR}/../support ${CMAKE_BINARY_DIR}/tests/support)
endif()
aemc_add_test(NAME plant_app_integration_test LABEL integration TIMEOUT 60
  SOURCES plant_integration_test.cpp
  LIBS aemc::plant_app aemc::test_support)
target_compile_definitions(plant_app_integration_test PRIVATE
  AEMC_PLANT_EXE="$<TARGET_FILE:aemc-plant>" AEMC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(plant_app_integration_test aemc-plant)

# The C++ plant SDK (aemc::plant_sdk) with the same fake transport (unit).
aemc_add_test(NAME plant_sdk_test LABEL unit SOURCES sdk_test.cpp LIBS aemc::plant_sdk)
