# libFuzzer targets (AEMC_FUZZ=ON, clang only). Each target fuzz_<name> is built from
# fuzz_<name>.cpp and has its seed corpus in corpus/<name>/; scripts/fuzz builds and runs every
# target whose name starts with fuzz_. To add one, add an aemc_add_fuzzer() line at the bottom.
if(NOT AEMC_FUZZ)
  return()
endif()
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "AEMC_FUZZ=ON needs clang (libFuzzer); configure with CXX=clang++, "
                      "got ${CMAKE_CXX_COMPILER_ID}")
endif()

# aemc_add_fuzzer(<fuzz_name> LIBS <libraries>...)
function(aemc_add_fuzzer name)
  cmake_parse_arguments(F "" "" "LIBS" ${ARGN})
  if(NOT name MATCHES "^fuzz_")
    message(FATAL_ERROR "fuzz target ${name}: the name must start with fuzz_")
  endif()
  string(REGEX REPLACE "^fuzz_" "" corpus ${name})
  if(NOT EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${corpus})
    message(FATAL_ERROR "fuzz target ${name}: no seed corpus in corpus/${corpus}/")
  endif()
  add_executable(${name} ${name}.cpp)
  aemc_target_settings(${name})
  target_link_libraries(${name} PRIVATE ${F_LIBS})
  target_compile_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined
                                         -fno-sanitize-recover=undefined
                                         -fno-omit-frame-pointer -g)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined)
endfunction()

aemc_add_fuzzer(fuzz_codec LIBS aemc::proto)
aemc_add_fuzzer(fuzz_session LIBS aemc::server)
