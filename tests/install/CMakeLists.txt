# Label "install": cmake --install into a temporary prefix and small C and C++ consumer projects
# built against the installed package (one on the plant_sdk component, with Paho from .deps); the Debian package of the daemon built by CPack and its
# contents checked. Both reuse the built tree (nothing of the project is rebuilt).
add_test(NAME install_consumer
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/consumer_test.sh ${CMAKE_BINARY_DIR}
          ${CMAKE_CURRENT_SOURCE_DIR}/consumer ${CMAKE_GENERATOR} ${CMAKE_C_COMPILER}
          ${CMAKE_CXX_COMPILER} ${CMAKE_CURRENT_SOURCE_DIR}/sdk_consumer
          ${AEMC_DEPS_DIR}/paho-mqtt-cpp-1.2.0)
add_test(NAME install_deb
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/deb_test.sh ${CMAKE_BINARY_DIR} ${PROJECT_SOURCE_DIR}
          ${PROJECT_VERSION})
# Each stages its own copy of the install tree; cpack's staging stays inside its temporary
# folder, so the two may run in parallel.
set_tests_properties(install_consumer install_deb PROPERTIES LABELS install TIMEOUT 300)
