# Test suites, one folder per library; each registers its tests with a ctest label
# (unit, integration, e2e, chaos) through aemc_add_test().
# Shared test helpers (a real mosquitto on a free loopback port, MQTT test clients).
if(NOT TARGET aemc_test_support AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/support/CMakeLists.txt)
  add_subdirectory(support)
endif()
foreach(part control proto plant plant_client loop server sim cluster e2e chaos docker)
  if(NOT part IN_LIST AEMC_PARTS AND NOT part MATCHES "^(e2e|chaos|docker)$")
    continue()
  endif()
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
# python/aemc_plant (needs /usr/bin/python3; the closed loop also the server and the simulator).
add_subdirectory(python)
# The examples built and run (examples/cpp_plant on the C++ SDK).
add_subdirectory(examples)
# The C API and the install (consumer projects, the .deb), once the C API is there.
if(TARGET aemc_plant_c)
  add_subdirectory(plant_c)
  add_subdirectory(install)
endif()
# The C99 microcontroller core (examples/mcu) against the C++ station.
if(TARGET aemc_proto_loop)
  add_subdirectory(mcu)
endif()
