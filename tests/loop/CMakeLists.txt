# The loop core: seq window, server loop, plant station, and the property that the server's
# model of the plant's command buffer equals the buffer.
aemc_add_test(NAME loop_unit_test LABEL unit
  SOURCES seq_window_test.cpp server_loop_test.cpp buffer_model_test.cpp
  LIBS aemc::loop)
aemc_add_test(NAME loop_station_test LABEL unit SOURCES plant_station_test.cpp LIBS aemc::loop)
