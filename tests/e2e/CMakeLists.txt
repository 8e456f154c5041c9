# End-to-end: mosquitto + aemc-server + aemc-plant as processes on loopback (Debian python).
if(TARGET aemc-server AND TARGET aemc-plant AND TARGET aemc-sim)
  foreach(case steady restart)
    add_test(NAME e2e_${case}
      COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/e2e.py --case ${case}
              --bin-dir ${CMAKE_BINARY_DIR}/bin --out ${CMAKE_CURRENT_BINARY_DIR}/${case})
    set_tests_properties(e2e_${case} PROPERTIES LABELS e2e TIMEOUT 180 RUN_SERIAL ON)
  endforeach()
endif()
# The live dashboard in Debian's headless Chromium during a real loop (tests/dashboard; needs
# scripts/setup's full profile: chromium, node and the npm packages in dashboard/node_modules).
if(TARGET aemc-server AND TARGET aemc-plant)
  add_test(NAME e2e_dashboard
    COMMAND /usr/bin/python3 ${PROJECT_SOURCE_DIR}/tests/dashboard/dashboard_test.py
            --bin-dir ${CMAKE_BINARY_DIR}/bin --out ${PROJECT_SOURCE_DIR}/out/dashboard)
  set_tests_properties(e2e_dashboard PROPERTIES LABELS e2e TIMEOUT 120 RUN_SERIAL ON)
endif()
# Case study 3 between processes: two sensor channels from aemc-plant fused by aemc-server.
if(TARGET aemc-server AND TARGET aemc-plant AND TARGET aemc-sim)
  add_test(NAME integration_fused
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/fused.py
            --bin-dir ${CMAKE_BINARY_DIR}/bin --out ${CMAKE_CURRENT_BINARY_DIR}/fused)
  set_tests_properties(integration_fused PROPERTIES LABELS integration TIMEOUT 90 COST 60)
endif()
# Warm hand-over: aemc-server killed twice, restarted cold and then warm from the retained
# session checkpoint (tests/e2e/handover.py).
if(TARGET aemc-server AND TARGET aemc-plant)
  add_test(NAME integration_checkpoint_restart
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/handover.py
            --bin-dir ${CMAKE_BINARY_DIR}/bin --out ${CMAKE_CURRENT_BINARY_DIR}/handover)
  set_tests_properties(integration_checkpoint_restart PROPERTIES LABELS integration TIMEOUT 90
                       COST 60)
endif()

# Several inputs between processes: aemc-plant on config/plant-2axis.json (the "matrices"
# plant kind: the two-axis plant) and aemc-server on config/server-2axis.json.
if(TARGET aemc-server AND TARGET aemc-plant)
  add_test(NAME integration_twoaxis
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/twoaxis.py
            --bin-dir ${CMAKE_BINARY_DIR}/bin --out ${CMAKE_CURRENT_BINARY_DIR}/twoaxis)
  set_tests_properties(integration_twoaxis PROPERTIES LABELS integration TIMEOUT 90 COST 60)
endif()
# Instrumented and paced, the closed loops run alone in the sanitizer pass, as their tracking
# bounds assume (side by side there, a plant overran its period and missed its bound once).
if(AEMC_SANITIZE)
  foreach(t integration_fused integration_checkpoint_restart integration_twoaxis)
    if(TEST ${t})
      set_tests_properties(${t} PROPERTIES RUN_SERIAL ON)
    endif()
  endforeach()
endif()
