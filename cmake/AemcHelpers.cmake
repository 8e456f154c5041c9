# Shared build settings for aemc targets: warnings, sanitizers, test registration.

function(aemc_target_settings target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic -Wshadow -Wconversion)
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    # GCC 12 flags Eigen's inline-storage temporaries (bounded dynamic sizes) as
    # maybe-uninitialized inside Eigen's own product kernels: a known false positive.
    target_compile_options(${target} PRIVATE -Wno-maybe-uninitialized)
  endif()
  if(AEMC_WERROR)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
  if(AEMC_SANITIZE)
    target_compile_options(${target} PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer
                                             -fno-sanitize-recover=undefined)
    target_link_options(${target} PRIVATE -fsanitize=address,undefined)
  endif()
endfunction()

# The optimisation of a test's own sources (CI time). The code under test is in the libraries
# and programs, which keep their build type's flags (-O3 in Release, -O1 under the sanitizers);
# a test's sources only drive it, and compile in about 70 % of the time at -O1 in place of -O3
# (Release) and about half at -O0 in place of -O1 (ASan + UBSan): measured on
# tests/server/session_test.cpp and tests/control/generic_model_test.cpp, alternating builds on
# one machine. The sanitizers instrument them all the same.
function(aemc_test_optimisation target)
  target_compile_options(${target} PRIVATE $<$<CONFIG:Release>:-O1> $<$<CONFIG:Asan>:-O0>)
endfunction()

# aemc_add_test(NAME <name> LABEL <unit|integration|e2e> SOURCES ... LIBS ... [TIMEOUT s]
#               [BUILD_TYPE_FLAGS])
# Builds a GoogleTest executable and registers each of its tests with ctest under the label.
# BUILD_TYPE_FLAGS keeps the build type's optimisation for its sources (a test that compiles the
# code under test itself, as control_no_alloc_test does); otherwise aemc_test_optimisation.
function(aemc_add_test)
  cmake_parse_arguments(T "BUILD_TYPE_FLAGS" "NAME;LABEL;TIMEOUT" "SOURCES;LIBS" ${ARGN})
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 120)
  endif()
  add_executable(${T_NAME} ${T_SOURCES})
  aemc_target_settings(${T_NAME})
  if(NOT T_BUILD_TYPE_FLAGS)
    aemc_test_optimisation(${T_NAME})
  endif()
  target_link_libraries(${T_NAME} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main)
  set_target_properties(${T_NAME} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
  include(GoogleTest)
  gtest_discover_tests(${T_NAME}
    PROPERTIES LABELS ${T_LABEL} TIMEOUT ${T_TIMEOUT}
    DISCOVERY_TIMEOUT 60)
endfunction()
