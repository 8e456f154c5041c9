#!/bin/sh
# RAM of one aemc_mcu core and of one decoded command for a few capacity choices, as compiled by
# clang for a 32-bit Cortex-M4F (thumbv7em) and for x86-64: the table in docs/mcu.md.
# Usage: examples/mcu/sizes.sh   (needs clang and binutils' nm; scripts/setup installs them)
set -eu
dir=$(cd "$(dirname "$0")" && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
printf '#include "aemc_mcu.h"\naemc_mcu_core g_core;\naemc_mcu_cmd g_cmd;\n' >"$tmp/sz.c"
echo "| MAX_NU | MAX_HORIZON | MAX_PENDING | REAL | core, Cortex-M (B) | cmd, Cortex-M (B) | core, x86-64 (B) |"
echo "|---|---|---|---|---|---|---|"
for cfg in "1 8 2 float" "1 32 4 float" "1 32 4 double" "2 32 4 double" "3 16 4 float" "4 32 8 float"; do
  set -- $cfg
  out=""
  for target in thumbv7em-none-eabi x86_64-linux-gnu; do
    clang --target=$target -ffreestanding -std=c99 -fno-common -I"$dir" -DAEMC_MCU_MAX_NU=$1 \
      -DAEMC_MCU_MAX_HORIZON=$2 -DAEMC_MCU_MAX_PENDING=$3 -DAEMC_MCU_REAL=$4 -c "$tmp/sz.c" \
      -o "$tmp/sz.o"
    core=$(nm -S "$tmp/sz.o" | awk '$4 == "g_core" {print $2}')
    cmd=$(nm -S "$tmp/sz.o" | awk '$4 == "g_cmd" {print $2}')
    if [ "$target" = thumbv7em-none-eabi ]; then
      out="$out | $(printf %d 0x$core) | $(printf %d 0x$cmd)"
    else
      out="$out | $(printf %d 0x$core)"
    fi
  done
  echo "| $1 | $2 | $3 | $4$out |"
done
