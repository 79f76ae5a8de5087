#!/usr/bin/env bash
# Installs what is missing, builds everything with warnings as errors (dev preset) and runs
# the whole test suite (unit, command-line, COLMAP interoperability, the hub end to end on
# loopback, and under Xvfb the VTK panes against baseline images, the desktop app's GUI test
# and the installed program's start), fuzzes the request parsers for a bounded time, then
# checks that the sources are clang-format clean. Exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash packaging/install-deps.sh
cmake --preset dev >/dev/null
cmake --build --preset dev -j"$(nproc)"
ctest --preset dev -j"$(nproc)"

# libFuzzer on the hub's request parsing, 60 s, from the seed corpus (new inputs go to a
# temporary folder, not into the repository).
cmake --preset fuzz >/dev/null
cmake --build --preset fuzz
corpus=$(mktemp -d)
build/fuzz/tests/fuzz/fuzz_request -max_total_time=60 -rss_limit_mb=2048 -print_final_stats=1 \
  "$corpus" tests/fuzz/corpus 2>&1 | tail -n 12
rm -rf "$corpus"
bash packaging/check-format.sh
