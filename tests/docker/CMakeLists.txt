# Static check of docker/ (no Docker engine in CI): Debian's python3-yaml.
add_test(NAME docker_compose_static
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/check_compose.py ${CMAKE_BINARY_DIR}/bin)
set_tests_properties(docker_compose_static PROPERTIES LABELS unit TIMEOUT 60)
