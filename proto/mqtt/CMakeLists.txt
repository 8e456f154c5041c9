# aemc_mqtt: the Transport interface and its Paho MQTT C++ implementation (MQTT 5), shared by
# aemc-server and aemc-plant.
find_package(OpenSSL REQUIRED)  # the diagnostic handshake of src/tls_probe.cpp
add_library(aemc_mqtt src/paho_transport.cpp src/broker_socket.cpp src/tls_probe.cpp)
add_library(aemc::mqtt ALIAS aemc_mqtt)
target_include_directories(aemc_mqtt PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(aemc_mqtt PRIVATE PahoMqttCpp::paho-mqttpp3-static spdlog::spdlog OpenSSL::SSL
                                PUBLIC Threads::Threads)
target_compile_features(aemc_mqtt PUBLIC cxx_std_17)
aemc_target_settings(aemc_mqtt)
