#!/usr/bin/env bash
# Installs the firmware toolchain and the AVR emulator, only when missing: `make firmware` and
# `make test` need them (the tests run the firmware on simavr); `make run` does not.
set -euo pipefail
need=()
command -v avr-gcc >/dev/null 2>&1 || need+=(gcc-avr binutils-avr)
[ -f /usr/lib/avr/include/avr/io.h ] || need+=(avr-libc)
[ -f /usr/include/simavr/sim_avr.h ] || need+=(libsimavr-dev)
[ -f /usr/include/libelf.h ] || need+=(libelf-dev)
command -v pkg-config >/dev/null 2>&1 || need+=(pkg-config)
command -v cc >/dev/null 2>&1 || need+=(gcc)
command -v make >/dev/null 2>&1 || need+=(make)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" != 0 ]; then
    echo "setup-firmware: missing system packages: ${need[*]}; install them with apt-get (needs root)" >&2
    exit 1
  fi
  echo "setup-firmware: installing ${need[*]} with apt-get"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi
