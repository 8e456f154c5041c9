# The C99 microcontroller core (examples/mcu): built as strict C99 in several capacity / number
# type variants, each checked against the C++ station on random command streams; its objects
# checked for heap (and any other library) calls; and, with clang, cross-compiled for a 32-bit
# Cortex-M0 without a C library.
set(AEMC_MCU_DIR ${PROJECT_SOURCE_DIR}/examples/mcu)
set(AEMC_MCU_C_FLAGS -pedantic -Wall -Wextra -Wconversion -Wshadow -Werror -ffp-contract=off)

# aemc_mcu_core(<name> <defines>...): one build of the core with these AEMC_MCU_* values.
function(aemc_mcu_core name)
  add_library(${name} STATIC ${AEMC_MCU_DIR}/aemc_mcu.c ${AEMC_MCU_DIR}/aemc_mcu_codec.c)
  set_target_properties(${name} PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
  target_include_directories(${name} PUBLIC ${AEMC_MCU_DIR})
  target_compile_definitions(${name} PUBLIC ${ARGN})
  target_compile_options(${name} PRIVATE ${AEMC_MCU_C_FLAGS})
  if(AEMC_SANITIZE AND NOT name STREQUAL "aemc_mcu")
    target_compile_options(${name} PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer
                                           -fno-sanitize-recover=undefined)
  endif()
endfunction()

# The defaults of aemc_mcu.h, as a user builds it (checked for library calls below), and the
# same as the codec test's (sanitized in the sanitizer build).
aemc_mcu_core(aemc_mcu)
aemc_mcu_core(aemc_mcu_defaults)
# Test variants: nu up to 3 (the loop core's kMaxInputs), 8 horizon entries, 4 waiting, double
# (compared exactly) and float (to a tolerance); and the smallest sensible one.
aemc_mcu_core(aemc_mcu_t3 AEMC_MCU_MAX_NU=3 AEMC_MCU_MAX_HORIZON=8 AEMC_MCU_MAX_PENDING=4)
aemc_mcu_core(aemc_mcu_small AEMC_MCU_MAX_NU=1 AEMC_MCU_MAX_HORIZON=2 AEMC_MCU_MAX_PENDING=1)
aemc_mcu_core(aemc_mcu_float AEMC_MCU_MAX_NU=3 AEMC_MCU_MAX_HORIZON=8 AEMC_MCU_MAX_PENDING=4
              AEMC_MCU_REAL=float)

include(GoogleTest)
foreach(variant t3 small float)
  # aemc_add_test's settings, with the variant as a prefix of the (shared) test names.
  set(exe mcu_agreement_${variant}_test)
  add_executable(${exe} mcu_agreement_test.cpp)
  aemc_target_settings(${exe})
  aemc_test_optimisation(${exe})
  target_link_libraries(${exe} PRIVATE aemc_mcu_${variant} aemc::loop aemc::proto_loop aemc::proto
                                       GTest::gtest GTest::gtest_main)
  # command_stream.h and plant_c_driver.h (the stream's event type) from the C API's tests.
  target_include_directories(${exe} PRIVATE
    ${PROJECT_SOURCE_DIR}/tests/plant_c ${PROJECT_SOURCE_DIR}/plant_c/include)
  set_target_properties(${exe} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
  gtest_discover_tests(${exe} TEST_PREFIX mcu_${variant}.
    PROPERTIES LABELS unit TIMEOUT 60 DISCOVERY_TIMEOUT 60)
endforeach()

# No heap and no library: the object's undefined symbols may only be mem* (a compiler may turn
# a copy loop into a memcpy call).
find_program(AEMC_NM NAMES nm)
if(AEMC_NM)
  add_test(NAME mcu_no_heap
    COMMAND ${CMAKE_COMMAND} -DNM=${AEMC_NM} -DLIB=$<TARGET_FILE:aemc_mcu>
            "-DALLOWED=^mem(cpy|set|move)$"
            -P ${CMAKE_CURRENT_SOURCE_DIR}/check_symbols.cmake)
  set_tests_properties(mcu_no_heap PROPERTIES LABELS unit TIMEOUT 30)
endif()

# Cortex-M0 (thumbv6m: 32-bit, no FPU, no 64-bit divide) without a C library: the freestanding
# headers only, strict C99 with -Werror, and only the compiler runtime's helpers undefined.
# (binutils' nm reads the ARM objects; clang is in scripts/setup's full profile.)
find_program(AEMC_CLANG NAMES clang clang-14)
if(AEMC_CLANG AND AEMC_NM)
  foreach(part aemc_mcu aemc_mcu_codec)
    add_test(NAME mcu_cortex_m0_build_${part}
      COMMAND ${CMAKE_COMMAND} -DCLANG=${AEMC_CLANG} -DNM=${AEMC_NM}
              -DSOURCE=${AEMC_MCU_DIR}/${part}.c -DOUT=${CMAKE_CURRENT_BINARY_DIR}/${part}_m0.o
              -DTARGET=thumbv6m-none-eabi "-DALLOWED=^(__aeabi_[a-z0-9]+|mem(cpy|set|move))$"
              -P ${CMAKE_CURRENT_SOURCE_DIR}/check_symbols.cmake)
    set_tests_properties(mcu_cortex_m0_build_${part} PROPERTIES LABELS unit TIMEOUT 60)
  endforeach()
endif()

# The C99 cmd decoder and meas encoder against the C++ codec: every cmd schema example (the
# generator of tests/proto, run by the test), commands the C++ encoder writes, measurements
# the C99 encoder writes.
if(TARGET proto_schema_examples)
  add_executable(mcu_codec_agreement mcu_codec_agreement.cpp)
  aemc_target_settings(mcu_codec_agreement)
  target_link_libraries(mcu_codec_agreement PRIVATE aemc_mcu_defaults aemc::proto)
  set_target_properties(mcu_codec_agreement PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
  add_test(NAME mcu_codec_agreement
    COMMAND mcu_codec_agreement $<TARGET_FILE:proto_schema_examples>
            ${CMAKE_CURRENT_BINARY_DIR}/codec_examples)
  set_tests_properties(mcu_codec_agreement PROPERTIES LABELS unit TIMEOUT 60)
endif()

# The main loop example (examples/mcu/main_loop.c, what docs/mcu.md shows) on a simulated
# platform: commands applied and echoed, then the horizon's end, the ramp and the fallback.
add_executable(mcu_main_loop_example ${AEMC_MCU_DIR}/main_loop.c)
set_target_properties(mcu_main_loop_example PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON
  C_EXTENSIONS OFF RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
target_compile_options(mcu_main_loop_example PRIVATE ${AEMC_MCU_C_FLAGS})
target_link_libraries(mcu_main_loop_example PRIVATE aemc_mcu)
add_test(NAME mcu_main_loop_example COMMAND mcu_main_loop_example)
set_tests_properties(mcu_main_loop_example PROPERTIES LABELS unit TIMEOUT 30)
