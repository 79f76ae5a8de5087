#!/usr/bin/env bash
# Installs what is missing, builds Piazza (release) and runs it on its built-in default:
# the demo scene in the local data folder ($PIAZZA_DATA, else ~/.local/share/piazza).
# Arguments are passed to `piazza`, e.g. `bash packaging/run.sh synth --help`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash packaging/install-deps.sh
cmake --preset release >/dev/null
cmake --build --preset release --target piazza -j"$(nproc)"
exec build/release/app/piazza "$@"
