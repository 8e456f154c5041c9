# python/aemc_plant, the pure-Python plant (Debian's /usr/bin/python3 with python3-paho-mqtt).
# Unit: the command buffer, station and pacer on scripted streams (no broker).
add_test(NAME python_plant_unit
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/buffer_test.py -v)
set_tests_properties(python_plant_unit PROPERTIES LABELS unit TIMEOUT 60)

# Unit: the Python decoder against the C++ codec's verdicts on the shared schema examples
# (the generator of tests/proto, run by the test itself).
if(TARGET proto_schema_examples)
  add_test(NAME python_plant_codec_agreement
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/codec_agreement.py
            --examples-exe $<TARGET_FILE:proto_schema_examples>
            --work ${CMAKE_CURRENT_BINARY_DIR}/codec_examples)
  set_tests_properties(python_plant_codec_agreement PROPERTIES LABELS unit TIMEOUT 120)
endif()

# Integration: mosquitto + aemc-server + examples/python_plant.py, a 25 s closed loop; the
# tracking bound comes from aemc-sim. Real time but light on CPU: it runs beside one other test,
# and its COST starts it first so that the 25-35 s closed loops overlap (CI time).
if(TARGET aemc-server AND TARGET aemc-sim)
  add_test(NAME python_plant_closed_loop
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/closed_loop.py
            --bin-dir ${CMAKE_BINARY_DIR}/bin --out ${CMAKE_CURRENT_BINARY_DIR}/closed_loop)
  set_tests_properties(python_plant_closed_loop PROPERTIES LABELS integration TIMEOUT 90
                       COST 60)
endif()

# Integration: the connection against a real mosquitto killed and restarted (reconnect, kept
# measurements, retained status, the last will of a SIGKILLed plant); no server needed.
add_test(NAME python_plant_reconnect
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/reconnect.py
          --out ${CMAKE_CURRENT_BINARY_DIR}/reconnect)
set_tests_properties(python_plant_reconnect PROPERTIES LABELS integration TIMEOUT 60)

# Unit: the Python station against the C++ one (the C API's shared library, through ctypes) on
# random command streams. Not in the sanitizer build: an ASan-instrumented library cannot be
# loaded into an uninstrumented python3 ("ASan runtime does not come first"); the C API itself
# runs under ASan there in plant_c_test and plant_c_agreement_test.
if(TARGET aemc_plant_c AND NOT AEMC_SANITIZE)
  add_test(NAME python_plant_c_station_agreement
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/c_station_agreement.py
            --lib $<TARGET_FILE:aemc_plant_c>)
  set_tests_properties(python_plant_c_station_agreement PROPERTIES LABELS unit TIMEOUT 120)
endif()
