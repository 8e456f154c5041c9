# The loop core: seq window, server loop, plant station, and the property that the server's
# model of the plant's command buffer equals the buffer.
aemc_add_test(NAME loop_unit_test LABEL unit
  SOURCES seq_window_test.cpp server_loop_test.cpp buffer_model_test.cpp evidence_test.cpp
          checkpoint_test.cpp
  LIBS aemc::loop)
# The operator new replacement of the plant library's no-allocation tests (its own translation
# unit, so the compiler cannot pair inlined new/free calls).
aemc_add_test(NAME loop_station_test LABEL unit
  SOURCES plant_station_test.cpp ${PROJECT_SOURCE_DIR}/tests/plant/alloc_counter.cpp
  LIBS aemc::loop)
target_include_directories(loop_station_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/plant)
