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

# aemc_mqtt_config: the "broker" object both config files share (BrokerConfig, its JSON
# parser, the secret and TLS file checks, ClientOptions from it). Apart from aemc_mqtt so the
# transport stays free of the config parser (aemc::controller_config, which brings Eigen).
add_library(aemc_mqtt_config src/broker_config.cpp)
add_library(aemc::mqtt_config ALIAS aemc_mqtt_config)
target_link_libraries(aemc_mqtt_config PUBLIC aemc::mqtt
                                       PRIVATE aemc::controller_config nlohmann_json::nlohmann_json)
aemc_target_settings(aemc_mqtt_config)
