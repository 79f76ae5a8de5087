#!/usr/bin/env bash
# Installs what is missing, builds everything with warnings as errors (dev preset) and runs
# the whole test suite (unit, command-line, COLMAP interoperability and rendering tests under
# Xvfb), then checks that the sources are clang-format clean. Exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash packaging/install-deps.sh
cmake --preset dev >/dev/null
cmake --build --preset dev -j"$(nproc)"
ctest --preset dev -j"$(nproc)"
bash packaging/check-format.sh
