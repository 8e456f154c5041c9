#!/usr/bin/env bash
# cmake --install of the built tree into a temporary prefix, the installed files checked, then
# consumer/ (a C++ program on aemc::control and aemc::loop, a C program on aemc::plant_c)
# configured against find_package(aemc) in that prefix, built and run.
# Usage: consumer_test.sh BUILD_DIR CONSUMER_SRC GENERATOR C_COMPILER CXX_COMPILER
set -euo pipefail
build=$1 src=$2 generator=$3 cc=$4 cxx=$5
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
prefix=$tmp/prefix
fail() { echo "FAIL: $*" >&2; exit 1; }

cmake --install "$build" --prefix "$prefix" > "$tmp/install.log" || { cat "$tmp/install.log"; fail "cmake --install"; }

for f in bin/aemc-server bin/aemc-plant bin/aemc-sim include/aemc/plant_c.h \
         include/aemc/control/model.h include/aemc/loop/plant_station.h \
         include/aemc/proto/codec.h include/aemc/plant/command_buffer.h \
         include/aemc/proto/loop_messages.h etc/aemc/server.json \
         lib/systemd/system/aemc-server.service share/aemc/schemas; do
  [ -e "$prefix/$f" ] || fail "$f not installed"
done
libdir=$(dirname "$(find "$prefix" -name aemcConfig.cmake -path '*/cmake/aemc/*')")
[ -n "$libdir" ] || fail "no aemcConfig.cmake installed"
libdir=$(cd "$libdir/../.." && pwd)
for lib in libaemc_control.a libaemc_proto.a libaemc_plant.a libaemc_loop.a \
           libaemc_proto_loop.a libaemc_controller_config.a libaemc_plant_c.so; do
  [ -e "$libdir/$lib" ] || fail "$libdir/$lib not installed"
done
# The MQTT transport is not part of the package (it stays inside the executables).
[ ! -e "$libdir/libaemc_mqtt.a" ] || fail "libaemc_mqtt.a installed"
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
echo "install_consumer: ok"
