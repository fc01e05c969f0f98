#!/usr/bin/env bash
# Install the Debian packages of the independent peers the interoperability tests run
# (tests/peers.py):
#   mbpoll          a Modbus master (libmodbus), against the Modbus view and sim-plant
#   libmodbus-dev   libmodbus headers, for the C client and the C server the tests build with cc
#   pkgconf, gcc    their compile flags (pkg-config libmodbus) and the compiler
#   can-utils       cansend/candump, CAN peers of the CAN driver on vcan0
# Idempotent, quiet, needs root when something is missing (.ci/debian-packages.sh).
set -euo pipefail
exec bash "$(dirname "$0")/debian-packages.sh" peer-packages \
  mbpoll libmodbus-dev pkgconf gcc can-utils
