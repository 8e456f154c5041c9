# Unit tests of aemc::plant (plant models, impairments, command buffer, configs).
foreach(t rng disturbance mass rotary link json_config)
  aemc_add_test(NAME plant_${t}_test LABEL unit SOURCES ${t}_test.cpp LIBS aemc::plant)
endforeach()
# Replaces global operator new to prove submit()/at() do not allocate.
aemc_add_test(NAME plant_command_buffer_test LABEL unit
  SOURCES command_buffer_test.cpp alloc_counter.cpp LIBS aemc::plant)
aemc_add_test(NAME plant_linear_test LABEL unit SOURCES linear_test.cpp
  LIBS aemc::plant_linear aemc::plant_sensors)
