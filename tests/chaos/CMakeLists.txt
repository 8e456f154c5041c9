# Chaos suite (issue 11 item 6): mosquitto, aemc-server and aemc-plant as processes on loopback,
# one fault per case (Debian python). One ctest entry per group; the cases of a group run in
# parallel, each with its own broker on a free port, about 20 s of wall time per group.
if(TARGET aemc-server AND TARGET aemc-plant)
  foreach(group broker daemon clock input auth)
    add_test(NAME chaos_${group}
      COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/chaos.py --group ${group}
              --bin-dir ${CMAKE_BINARY_DIR}/bin --out ${CMAKE_CURRENT_BINARY_DIR}/${group})
    set_tests_properties(chaos_${group} PROPERTIES LABELS chaos TIMEOUT 120 RUN_SERIAL ON)
  endforeach()
endif()
