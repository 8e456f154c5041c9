# The C API (aemc/plant_c.h): a test program written in C (scripted stream, bad input), and the
# agreement of the C API, driven from C, with the C++ station on random streams.
add_executable(plant_c_test plant_c_test.c)
target_link_libraries(plant_c_test PRIVATE aemc::plant_c)
aemc_target_settings(plant_c_test)
set_target_properties(plant_c_test PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
add_test(NAME plant_c_test COMMAND plant_c_test)
set_tests_properties(plant_c_test PROPERTIES LABELS unit TIMEOUT 60)

aemc_add_test(NAME plant_c_agreement_test LABEL unit
  SOURCES plant_c_agreement_test.cpp plant_c_driver.c
  LIBS aemc::plant_c aemc::loop aemc::proto_loop aemc::proto)
target_include_directories(plant_c_agreement_test PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
