# aemc_cluster: membership and shard ownership on etcd (its v3 JSON gateway over libcurl), for
# running several aemc-server instances over one set of plants (docs/cluster.md).
# libcurl: Debian's libcurl4-openssl-dev; base64 of the gateway's keys and values: OpenSSL's
# EVP_EncodeBlock/EVP_DecodeBlock (libssl-dev, already a dependency of aemc::mqtt).
find_package(CURL REQUIRED)
find_package(OpenSSL REQUIRED)

add_library(aemc_cluster
  src/base64.cpp
  src/config.cpp
  src/etcd_client.cpp
  src/fencing.cpp
  src/ownership.cpp
  src/shards.cpp)
add_library(aemc::cluster ALIAS aemc_cluster)
target_include_directories(aemc_cluster PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(aemc_cluster
  PUBLIC nlohmann_json::nlohmann_json
  PRIVATE CURL::libcurl OpenSSL::Crypto spdlog::spdlog)
target_compile_features(aemc_cluster PUBLIC cxx_std_17)
aemc_target_settings(aemc_cluster)
