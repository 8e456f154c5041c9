# Static check of docker/ (no Docker engine in CI): Debian's python3-yaml.
# The runtime image's libraries are checked against this build's binaries, but for a sanitizer
# build (they need libasan/libubsan, which no image has): the script then skips that part.
if(AEMC_SANITIZE)
  set(_compose_bin_dir "")
else()
  set(_compose_bin_dir ${CMAKE_BINARY_DIR}/bin)
endif()
add_test(NAME docker_compose_static
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/check_compose.py ${_compose_bin_dir})
set_tests_properties(docker_compose_static PROPERTIES LABELS unit TIMEOUT 60)
