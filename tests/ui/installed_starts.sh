#!/usr/bin/env bash
# Installs the build into a temporary prefix and starts the installed `piazza` with no
# arguments under Xvfb: it must show its main window, then quit cleanly on SIGTERM.
#   installed_starts.sh BUILD_DIR WORK_DIR XVFB_RUN
set -euo pipefail
build=$1 work=$2 xvfb_run=$3
rm -rf "$work"
mkdir -p "$work"
cmake --install "$build" --prefix "$work/prefix" >/dev/null
export PIAZZA_DATA="$work/data" XDG_CONFIG_HOME="$work/config"
"$xvfb_run" -a -s "-screen 0 1600x1000x24" bash -c '
  "$1" >"$2/out.log" 2>&1 &
  pid=$!
  for _ in $(seq 1 600); do
    grep -q "main window shown" "$2/out.log" && break
    kill -0 "$pid" 2>/dev/null || break
    sleep 0.1
  done
  kill -TERM "$pid" 2>/dev/null || true
  status=0
  wait "$pid" || status=$?
  echo "exit status $status" >>"$2/out.log"' _ "$work/prefix/bin/piazza" "$work"
cat "$work/out.log"
grep -q "main window shown" "$work/out.log"
grep -q "exit status 0" "$work/out.log"
