# Install rules, the exported CMake package aemc (find_package(aemc), targets aemc::...) and the
# CPack Debian package of the daemon. Included by the top-level CMakeLists.txt after the parts.
#
# Components: "server" (aemc-server, its systemd unit and the default /etc/aemc/server.json, the
# only component in the .deb), "tools" (aemc-plant, aemc-sim), "dev" (headers, libraries, the
# CMake package, libaemc_plant_c). A plain `cmake --install build --prefix P` installs all three.
#
# The package holds the libraries a plant-side or offline user builds on; none of them links
# Paho, so find_package(aemc) needs Eigen3 and nlohmann_json only, and a consumer needs neither
# .deps nor Paho. The C++ plant SDK and the MQTT transport under it (aemc_plant_sdk, aemc_mqtt,
# aemc_mqtt_config, on the source-built Paho MQTT C++ in .deps) are a package component of
# their own, in their own export set: find_package(aemc COMPONENTS plant_sdk) loads it and
# finds Paho MQTT C++ (PahoMqttCpp), spdlog and OpenSSL then, and only then.
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

set(AEMC_INSTALL_CMAKEDIR ${CMAKE_INSTALL_LIBDIR}/cmake/aemc)

# Exported libraries, bottom up, and the folders of their public headers.
set(_aemc_libs "")
foreach(lib aemc_control aemc_proto aemc_controller_config aemc_plant aemc_loop aemc_proto_loop
            aemc_plant_c)
  if(TARGET ${lib})
    list(APPEND _aemc_libs ${lib})
  endif()
endforeach()
# Installs the libraries LIBS in export set EXPORT as aemc::<name without aemc_>, and the
# public headers of the source folders DIRS (component dev).
function(aemc_install_libs)
  cmake_parse_arguments(I "" "EXPORT" "LIBS;DIRS" ${ARGN})
  foreach(lib ${I_LIBS})
    string(REGEX REPLACE "^aemc_" "" _name ${lib})
    set_target_properties(${lib} PROPERTIES EXPORT_NAME ${_name})
  endforeach()
  install(TARGETS ${I_LIBS} EXPORT ${I_EXPORT}
    ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} COMPONENT dev
    LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR} COMPONENT dev
    INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  foreach(dir ${I_DIRS})
    if(EXISTS ${PROJECT_SOURCE_DIR}/${dir})
      install(DIRECTORY ${PROJECT_SOURCE_DIR}/${dir}/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}
              COMPONENT dev FILES_MATCHING PATTERN "*.h")
    endif()
  endforeach()
endfunction()

if(_aemc_libs)
  aemc_install_libs(EXPORT aemcTargets LIBS ${_aemc_libs}
    DIRS control/include proto/include plant/include loop/include proto/loop/include
         plant_c/include)
  # The protocol's JSON Schemas, for tools that validate payloads outside C++.
  install(DIRECTORY ${PROJECT_SOURCE_DIR}/proto/schemas/ DESTINATION ${CMAKE_INSTALL_DATADIR}/aemc/schemas
          COMPONENT dev)

  install(EXPORT aemcTargets NAMESPACE aemc:: DESTINATION ${AEMC_INSTALL_CMAKEDIR} COMPONENT dev)

  # The plant SDK component (its targets refer to aemcTargets' by their aemc:: names).
  if(TARGET aemc_plant_sdk)
    aemc_install_libs(EXPORT aemcPlantSdkTargets LIBS aemc_mqtt aemc_mqtt_config aemc_plant_sdk
      DIRS proto/mqtt/include plant_client/sdk/include)
    install(EXPORT aemcPlantSdkTargets NAMESPACE aemc:: DESTINATION ${AEMC_INSTALL_CMAKEDIR}
            COMPONENT dev)
  endif()
  configure_package_config_file(${PROJECT_SOURCE_DIR}/cmake/aemcConfig.cmake.in
    ${PROJECT_BINARY_DIR}/aemcConfig.cmake INSTALL_DESTINATION ${AEMC_INSTALL_CMAKEDIR})
  write_basic_package_version_file(${PROJECT_BINARY_DIR}/aemcConfigVersion.cmake
    COMPATIBILITY SameMinorVersion)
  install(FILES ${PROJECT_BINARY_DIR}/aemcConfig.cmake ${PROJECT_BINARY_DIR}/aemcConfigVersion.cmake
          DESTINATION ${AEMC_INSTALL_CMAKEDIR} COMPONENT dev)
endif()

# Executables.
foreach(exe aemc-plant aemc-sim)
  if(TARGET ${exe})
    install(TARGETS ${exe} RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR} COMPONENT tools)
  endif()
endforeach()

if(TARGET aemc-server)
  install(TARGETS aemc-server RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR} COMPONENT server)
  # The configuration and unit live where the system looks for them, decided at install time:
  # prefix /usr (the .deb) -> /etc/aemc and /usr/lib/systemd/system; any other prefix P ->
  # P/etc/aemc and P/lib/systemd/system (a test prefix never writes outside itself). The unit's
  # paths are rewritten to the prefix it is installed under.
  install(CODE "
    if(CMAKE_INSTALL_PREFIX STREQUAL \"/usr\")
      set(_aemc_etc \"/etc/aemc\")
    else()
      set(_aemc_etc \"\${CMAKE_INSTALL_PREFIX}/etc/aemc\")
    endif()
    file(READ \"${PROJECT_SOURCE_DIR}/config/aemc-server.service\" _unit)
    # The source's leading comment is how to install it by hand: not for the installed copy.
    string(FIND \"\${_unit}\" \"[Unit]\" _start)
    string(SUBSTRING \"\${_unit}\" \${_start} -1 _unit)
    string(PREPEND _unit \"# systemd unit for aemc-server, installed by cmake --install or the aemc-server package.\n\")
    string(REPLACE \"/usr/local/bin/\" \"\${CMAKE_INSTALL_PREFIX}/${CMAKE_INSTALL_BINDIR}/\"
           _unit \"\${_unit}\")
    string(REPLACE \"/usr/local/share/doc/aemc/\" \"\${CMAKE_INSTALL_PREFIX}/${CMAKE_INSTALL_DOCDIR}/\"
           _unit \"\${_unit}\")
    string(REPLACE \"/etc/aemc/\" \"\${_aemc_etc}/\" _unit \"\${_unit}\")
    # Written straight to its destination (not through a file in the build tree, which two
    # installs at once, such as cpack and a test prefix, would race on).
    set(_aemc_unit_file \"\${CMAKE_INSTALL_PREFIX}/lib/systemd/system/aemc-server.service\")
    message(STATUS \"Installing: \$ENV{DESTDIR}\${_aemc_unit_file}\")
    file(WRITE \"\$ENV{DESTDIR}\${_aemc_unit_file}\" \"\${_unit}\")
    list(APPEND CMAKE_INSTALL_MANIFEST_FILES \"\${_aemc_unit_file}\")
    # file(INSTALL) puts DESTDIR in front and records the file in the install manifest.
    file(INSTALL DESTINATION \"\${_aemc_etc}\" TYPE FILE
         FILES \"${PROJECT_SOURCE_DIR}/config/server.json\")
  " COMPONENT server)
  install(FILES ${PROJECT_SOURCE_DIR}/README.md ${PROJECT_SOURCE_DIR}/docs/config-server.md
                ${PROJECT_SOURCE_DIR}/docs/protocol.md
          DESTINATION ${CMAKE_INSTALL_DOCDIR} COMPONENT server)
endif()

# CPack: one Debian package, aemc-server, from the "server" component. Run `cpack -G DEB` in
# the build folder after building (the tests do: tests/install).
set(CPACK_PACKAGE_NAME aemc-server)
set(CPACK_PACKAGE_VENDOR "aemc")
set(CPACK_PACKAGE_CONTACT "aemc maintainers <aemc@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY
    "aemc-server: asynchronous Embedded Model Control over MQTT (protocol v1)")
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_GENERATOR DEB)
# Installs with DESTDIR and the install-time prefix /usr, so /etc/aemc lands in /etc.
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_INSTALL_PREFIX /usr)
set(CPACK_SET_DESTDIR ON)
set(CPACK_COMPONENTS_ALL server)
set(CPACK_DEB_COMPONENT_INSTALL ON)
set(CPACK_COMPONENTS_GROUPING ALL_COMPONENTS_IN_ONE)
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEBIAN_PACKAGE_SECTION net)
# Depends from the binary's shared libraries (libc6, libstdc++6, libspdlog, libfmt, libssl3,
# Debian's Paho C libpaho-mqtt1.3); Paho MQTT C++ is linked statically.
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
set(CPACK_DEBIAN_PACKAGE_SUGGESTS mosquitto)
# /etc/aemc/server.json is a conffile: an upgrade keeps the local edits.
set(_aemc_conffiles ${PROJECT_BINARY_DIR}/install/conffiles)
file(WRITE ${_aemc_conffiles} "/etc/aemc/server.json\n")
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA ${_aemc_conffiles})
include(CPack)
