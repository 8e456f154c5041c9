# End-to-end: mosquitto + aemc-server + aemc-plant as processes on loopback (Debian python).
if(TARGET aemc-server AND TARGET aemc-plant AND TARGET aemc-sim)
  foreach(case steady restart)
    add_test(NAME e2e_${case}
      COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/e2e.py --case ${case}
              --bin-dir ${CMAKE_BINARY_DIR}/bin --out ${CMAKE_CURRENT_BINARY_DIR}/${case})
    set_tests_properties(e2e_${case} PROPERTIES LABELS e2e TIMEOUT 180 RUN_SERIAL ON)
  endforeach()
endif()
