#!/usr/bin/env bash
# The Debian package of the daemon: cpack -G DEB from the built tree into a temporary folder,
# then its control fields (name, version, Depends covering every shared library the binary
# needs, the conffile) and its files (the binary, the unit with /usr paths, the default
# config, nothing of the development package).
# Usage: deb_test.sh BUILD_DIR SOURCE_DIR VERSION
set -euo pipefail
build=$1 source=$2 version=$3
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail() { echo "FAIL: $*" >&2; exit 1; }

cpack --config "$build/CPackConfig.cmake" -G DEB -B "$tmp/out" > "$tmp/cpack.log" 2>&1 \
  || { cat "$tmp/cpack.log"; fail "cpack"; }
deb=$(find "$tmp/out" -maxdepth 1 -name '*.deb')
[ "$(echo "$deb" | wc -l)" = 1 ] && [ -n "$deb" ] || fail "expected one .deb, got: $deb"

[ "$(dpkg-deb -f "$deb" Package)" = aemc-server ] || fail "Package"
[ "$(dpkg-deb -f "$deb" Version)" = "$version" ] || fail "Version"
depends=$(dpkg-deb -f "$deb" Depends)
echo "Depends: $depends"
# Every shared library aemc-server needs comes from a package the .deb depends on.
# (No pipeline here ends early, as `awk ... exit`, `head -1` or `grep -q` would: with pipefail
# the writer's SIGPIPE fails the line at random and set -e ends the script without a word.)
ldcache=$(ldconfig -p)
depends_list=$(echo "$depends" | tr ',' '\n' | sed 's/^ *//; s/ .*//')
for so in $(objdump -p "$build/bin/aemc-server" | awk '$1 == "NEEDED" {print $2}'); do
  path=$(echo "$ldcache" | awk -v so="$so" '$1 == so && !found {print $NF; found = 1}')
  [ -n "$path" ] || fail "$so not found by ldconfig"
  owners=$(dpkg -S "$(readlink -f "$path")" 2>/dev/null || dpkg -S "$path" 2>/dev/null || true)
  pkg=$(echo "$owners" | awk -F: 'NR == 1 {print $1}')
  [ -n "$pkg" ] || fail "$so ($path) belongs to no package"
  # The package itself or a name it provides (libspdlog1.10 provides libspdlog1.10-fmt9).
  names=$(printf '%s\n%s\n' "$pkg" \
          "$(dpkg-query -W -f='${Provides}' "$pkg" | tr ',' '\n' | sed 's/^ *//; s/ .*//')")
  echo "$depends_list" | grep -qxF "$names" \
    || fail "$so (package $pkg, provides: $(echo $names)) is not in Depends"
done
# Paho MQTT C++ is linked statically (it is no Debian package); Paho C is Debian's.
echo "$depends_list" | grep -qx 'libpaho-mqtt1.3' || fail "Depends lacks Debian's Paho C"

dpkg-deb -c "$deb" | awk '{print $NF}' > "$tmp/files"
for f in ./usr/bin/aemc-server ./usr/lib/systemd/system/aemc-server.service \
         ./etc/aemc/server.json; do
  grep -qx "$f" "$tmp/files" || { cat "$tmp/files"; fail "$f not in the package"; }
done
! grep -Eq '\.(a|so|h)$|cmake/aemc|aemc-plant$|aemc-sim$' "$tmp/files" \
  || { cat "$tmp/files"; fail "development or tool files in the daemon package"; }

mkdir "$tmp/ctl" "$tmp/root"
dpkg-deb -e "$deb" "$tmp/ctl"
dpkg-deb -x "$deb" "$tmp/root"
grep -qx /etc/aemc/server.json "$tmp/ctl/conffiles" || fail "server.json is not a conffile"
unit=$tmp/root/usr/lib/systemd/system/aemc-server.service
grep -qx "ExecStart=/usr/bin/aemc-server --config /etc/aemc/server.json --log-level info" "$unit" \
  || { cat "$unit"; fail "unit ExecStart"; }
grep -qx 'ExecReload=/bin/kill -HUP $MAINPID' "$unit" || { cat "$unit"; fail "unit ExecReload"; }
! grep -q /usr/local "$unit" || fail "unit still names /usr/local"
cmp "$tmp/root/etc/aemc/server.json" "$source/config/server.json" || fail "server.json differs"
[ -x "$tmp/root/usr/bin/aemc-server" ] || fail "aemc-server not executable"
"$tmp/root/usr/bin/aemc-server" --version | grep -q "^aemc-server $version" || fail "--version"
echo "install_deb: ok"
