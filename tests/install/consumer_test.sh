#!/usr/bin/env bash
# cmake --install of the built tree into a temporary prefix, the installed files checked, then
# consumer/ (a C++ program on aemc::control and aemc::loop, a C program on aemc::plant_c)
# configured against find_package(aemc) in that prefix without Paho anywhere on the path, built
# and run; then sdk_consumer/ (a plant on aemc::plant_sdk, find_package(aemc COMPONENTS
# plant_sdk)) with Paho MQTT C++ from PAHO_DIR (aemc's .deps) on CMAKE_PREFIX_PATH.
# Usage: consumer_test.sh BUILD_DIR CONSUMER_SRC GENERATOR C_COMPILER CXX_COMPILER
#                         SDK_CONSUMER_SRC PAHO_DIR
set -euo pipefail
build=$1 src=$2 generator=$3 cc=$4 cxx=$5 sdk_src=$6 paho=$7
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
prefix=$tmp/prefix
fail() { echo "FAIL: $*" >&2; exit 1; }

cmake --install "$build" --prefix "$prefix" > "$tmp/install.log" || { cat "$tmp/install.log"; fail "cmake --install"; }

for f in bin/aemc-server bin/aemc-plant bin/aemc-sim include/aemc/plant_c.h \
         include/aemc/control/model.h include/aemc/loop/plant_station.h \
         include/aemc/proto/codec.h include/aemc/plant/command_buffer.h \
         include/aemc/proto/loop_messages.h include/aemc/plant_sdk/plant_client.h \
         include/aemc/plant_sdk/plant_core.h include/aemc/mqtt/transport.h etc/aemc/server.json \
         lib/systemd/system/aemc-server.service share/aemc/schemas; do
  [ -e "$prefix/$f" ] || fail "$f not installed"
done
libdir=$(dirname "$(find "$prefix" -name aemcConfig.cmake -path '*/cmake/aemc/*')")
[ -n "$libdir" ] || fail "no aemcConfig.cmake installed"
libdir=$(cd "$libdir/../.." && pwd)
for lib in libaemc_control.a libaemc_proto.a libaemc_plant.a libaemc_loop.a \
           libaemc_proto_loop.a libaemc_controller_config.a libaemc_plant_c.so \
           libaemc_plant_sdk.a libaemc_mqtt.a libaemc_mqtt_config.a; do
  [ -e "$libdir/$lib" ] || fail "$libdir/$lib not installed"
done
# The core package knows nothing of Paho or the MQTT transport: they are the plant_sdk
# component's, in its own targets file.
cmakedir=$libdir/cmake/aemc
[ -e "$cmakedir/aemcPlantSdkTargets.cmake" ] || fail "no aemcPlantSdkTargets.cmake installed"
if grep -il 'paho\|aemc::mqtt\|plant_sdk' "$cmakedir"/aemcTargets*.cmake; then
  fail "the core targets file refers to Paho, the transport or the SDK"
fi
grep -q 'PahoMqttCpp::' "$cmakedir/aemcPlantSdkTargets.cmake" \
  || fail "the plant_sdk targets do not name Paho MQTT C++"
# The C library exports the C API and nothing else.
# (Captured, not `| grep -q .`: an early-exiting reader would let pipefail hide a match.)
extra=$(nm -D --defined-only "$libdir/libaemc_plant_c.so" | awk '$2 ~ /[TDB]/ {print $3}' \
        | { grep -v '^aemc_' || true; })
if [ -n "$extra" ]; then
  echo "$extra" >&2
  fail "libaemc_plant_c.so exports symbols other than aemc_*"
fi
# The unit names the installed binary and config.
grep -qx "ExecStart=$prefix/bin/aemc-server --config $prefix/etc/aemc/server.json --log-level info" \
  "$prefix/lib/systemd/system/aemc-server.service" || fail "unit paths not rewritten to the prefix"
"$prefix/bin/aemc-server" --version | grep -q '^aemc-server ' || fail "aemc-server --version"
"$prefix/bin/aemc-plant" --version | grep -q '^aemc-plant ' || fail "aemc-plant --version"

cmake -S "$src" -B "$tmp/build" -G "$generator" -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_C_COMPILER="$cc" -DCMAKE_CXX_COMPILER="$cxx" -DCMAKE_PREFIX_PATH="$prefix" \
  -DCMAKE_FIND_USE_PACKAGE_REGISTRY=OFF > "$tmp/configure.log" 2>&1 \
  || { cat "$tmp/configure.log"; fail "consumer configure"; }
grep -q "aemc found: $prefix" "$tmp/configure.log" || { cat "$tmp/configure.log"; fail "aemc not found in the prefix"; }
cmake --build "$tmp/build" > "$tmp/build.log" 2>&1 || { cat "$tmp/build.log"; fail "consumer build"; }
"$tmp/build/cpp_consumer" || fail "cpp_consumer"
"$tmp/build/c_consumer" || fail "c_consumer"

# The SDK consumer: Paho MQTT C++ from PAHO_DIR, found by aemc's config (find_dependency).
cmake -S "$sdk_src" -B "$tmp/sdk_build" -G "$generator" -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_CXX_COMPILER="$cxx" -DCMAKE_PREFIX_PATH="$prefix;$paho" \
  -DCMAKE_FIND_USE_PACKAGE_REGISTRY=OFF > "$tmp/sdk_configure.log" 2>&1 \
  || { cat "$tmp/sdk_configure.log"; fail "sdk consumer configure"; }
grep -q "aemc found: $prefix" "$tmp/sdk_configure.log" \
  || { cat "$tmp/sdk_configure.log"; fail "aemc not found in the prefix (sdk consumer)"; }
grep -q "PahoMqttCpp found: $paho" "$tmp/sdk_configure.log" \
  || { cat "$tmp/sdk_configure.log"; fail "Paho MQTT C++ not found in $paho"; }
cmake --build "$tmp/sdk_build" > "$tmp/sdk_build.log" 2>&1 \
  || { cat "$tmp/sdk_build.log"; fail "sdk consumer build"; }
"$tmp/sdk_build/sdk_consumer" || fail "sdk_consumer"
# Without Paho on the path the component is not found, and says why.
if cmake -S "$sdk_src" -B "$tmp/sdk_nopaho" -G "$generator" -DCMAKE_CXX_COMPILER="$cxx" \
     -DCMAKE_PREFIX_PATH="$prefix" -DCMAKE_FIND_USE_PACKAGE_REGISTRY=OFF \
     > "$tmp/sdk_nopaho.log" 2>&1; then
  fail "plant_sdk found without Paho MQTT C++ on the path"
fi
grep -q "PahoMqttCpp" "$tmp/sdk_nopaho.log" || { cat "$tmp/sdk_nopaho.log"; fail "no word of PahoMqttCpp"; }
# An unknown component is refused, by name.
mkdir -p "$tmp/unknown"
printf 'cmake_minimum_required(VERSION 3.25)\nproject(u NONE)\nfind_package(aemc REQUIRED COMPONENTS nosuch)\n' \
  > "$tmp/unknown/CMakeLists.txt"
if cmake -S "$tmp/unknown" -B "$tmp/unknown/build" -DCMAKE_PREFIX_PATH="$prefix" \
     -DCMAKE_FIND_USE_PACKAGE_REGISTRY=OFF > "$tmp/unknown.log" 2>&1; then
  fail "find_package(aemc COMPONENTS nosuch) succeeded"
fi
grep -q "unknown component nosuch" "$tmp/unknown.log" || { cat "$tmp/unknown.log"; fail "no word of the unknown component"; }
echo "install_consumer: ok"
