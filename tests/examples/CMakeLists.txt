# The examples, each built and run: examples/cpp_plant against a real mosquitto and the real
# aemc-server, 25 s in real time; the tracking bound comes from aemc-sim. COST: started first,
# beside one other test (see tests/python/CMakeLists.txt).
if(TARGET cpp_plant AND TARGET aemc-server AND TARGET aemc-sim)
  add_test(NAME example_cpp_plant_closed_loop
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/cpp_plant_closed_loop.py
            --bin-dir ${CMAKE_BINARY_DIR}/bin --out ${CMAKE_CURRENT_BINARY_DIR}/cpp_plant)
  set_tests_properties(example_cpp_plant_closed_loop PROPERTIES LABELS integration TIMEOUT 90
                       COST 60)
endif()
