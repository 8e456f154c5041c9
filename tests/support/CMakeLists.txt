# aemc_test_support: integration-test fixtures: a private mosquitto on a free loopback port
# (MosquittoBroker), a private etcd (EtcdServer), child processes (Subprocess, TempDir) and a
# plain Paho MQTT 5 client.
add_library(aemc_test_support STATIC
  src/etcd_server.cpp
  src/mosquitto_broker.cpp
  src/mqtt_client.cpp
  src/subprocess.cpp)
add_library(aemc::test_support ALIAS aemc_test_support)
target_include_directories(aemc_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(aemc_test_support PUBLIC Threads::Threads
                                        PRIVATE PahoMqttCpp::paho-mqttpp3-static)
target_compile_features(aemc_test_support PUBLIC cxx_std_17)
aemc_target_settings(aemc_test_support)
