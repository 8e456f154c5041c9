# Protocol v1 tests: the codec unit tests and the codec/schema agreement check.
aemc_add_test(NAME proto_codec_test LABEL unit
  SOURCES codec_test.cpp topics_test.cpp
  LIBS aemc::proto)

# Codec/schema agreement: the generator writes payloads with the codec's verdict and the
# script validates them with Debian's python3-jsonschema (always /usr/bin/python3: it has it).
add_executable(proto_schema_examples schema_examples.cpp)
aemc_target_settings(proto_schema_examples)
target_link_libraries(proto_schema_examples PRIVATE aemc::proto)
set_target_properties(proto_schema_examples PROPERTIES
  RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
add_test(NAME proto_schema_agreement
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/check_schemas.py
          --schemas ${AEMC_PROTO_SCHEMA_DIR}
          --examples-exe $<TARGET_FILE:proto_schema_examples>
          --work ${CMAKE_CURRENT_BINARY_DIR}/schema_examples)
set_tests_properties(proto_schema_agreement PROPERTIES LABELS unit TIMEOUT 120)

aemc_add_test(NAME proto_controller_config_test LABEL unit
  SOURCES controller_config_test.cpp
  LIBS aemc::controller_config)

# The per-message codec paths against the DOM codec; its own program because it counts the
# heap allocations of the whole process.
aemc_add_test(NAME proto_codec_fast_test LABEL unit
  SOURCES codec_fast_test.cpp
  LIBS aemc::proto)

# The Paho transport against a real mosquitto (socket options, reconnects).
if(TARGET aemc_mqtt)
  if(NOT TARGET aemc_test_support)
    add_subdirectory(${CMAKE_CURRENT_SOURCE_DIR}/../support ${CMAKE_BINARY_DIR}/tests/support)
  endif()
  aemc_add_test(NAME proto_paho_transport_test LABEL integration TIMEOUT 90
    SOURCES paho_transport_test.cpp
    LIBS aemc::mqtt aemc::test_support spdlog::spdlog)
endif()

# Wire <-> loop conversions at the edges of the loop core's fixed capacities.
aemc_add_test(NAME proto_loop_messages_test LABEL unit
  SOURCES loop_messages_test.cpp
  LIBS aemc::proto_loop aemc::loop aemc::proto)
