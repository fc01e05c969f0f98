#!/usr/bin/env bash
# Install the tools of the benchmarks:
#   rt-tests   cyclictest, the operating system's latency floor for bench/scan.py
#   valgrind   cachegrind, the instruction counts of bench/instructions.py (and its test,
#              tests/test_bench_instructions.py, which .ci/run requires once installed)
# Without them bench/scan.py reports the floor as unavailable and the instruction-count test
# skips. Idempotent, quiet, needs root when something is missing (.ci/debian-packages.sh).
set -euo pipefail
exec bash "$(dirname "$0")/debian-packages.sh" bench-packages rt-tests valgrind
