# Unit tests of the control library.
aemc_add_test(NAME control_test LABEL unit
  SOURCES poles_test.cpp model_test.cpp eso_test.cpp control_law_test.cpp
          reference_timing_test.cpp controller_unit_test.cpp certificate_test.cpp
          generic_model_test.cpp multirate_test.cpp checkpoint_test.cpp
          mimo_test.cpp
  LIBS aemc::control)

# The library compiled again with Eigen's runtime allocation guard armed. Not in a sanitizer
# build: the same sources run under ASan through aemc_control in control_test, and this second
# compile of control/ was the slowest part of that build (about 280 s of CPU of 2200); the
# Release pass runs it.
if(NOT AEMC_SANITIZE)
  get_target_property(_control_sources aemc_control SOURCES)
  list(TRANSFORM _control_sources PREPEND ${PROJECT_SOURCE_DIR}/control/)
  aemc_add_test(NAME control_no_alloc_test LABEL unit BUILD_TYPE_FLAGS
    SOURCES no_alloc_test.cpp ${_control_sources}
    LIBS Eigen3::Eigen)
  target_include_directories(control_no_alloc_test PRIVATE ${PROJECT_SOURCE_DIR}/control/include)
  target_compile_definitions(control_no_alloc_test PRIVATE EIGEN_RUNTIME_NO_MALLOC)
  # Eigen's guard is an eigen_assert: keep asserts on in this test even in Release.
  target_compile_options(control_no_alloc_test PRIVATE -UNDEBUG)
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    # The replaced global operator new/delete pair is malloc/free by design.
    target_compile_options(control_no_alloc_test PRIVATE -Wno-mismatched-new-delete)
  endif()
endif()
