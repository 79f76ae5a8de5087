#!/usr/bin/env bash
# Runs capture_page_test.mjs (headless Chromium against a real hub) from the build tree's
# npm packages: run_capture_page_test.sh PIAZZA_BINARY NODE_MODULES_PARENT WORK_DIR
# [SCREENSHOT_DIR]. Exits 77 (skipped) when Chromium or ffmpeg is not installed.
set -euo pipefail
piazza=$1 packages=$2 work=$3 shots=${4:-}
for tool in "${PIAZZA_CHROMIUM:-chromium}" ffmpeg node; do
  if ! command -v "$tool" >/dev/null 2>&1; then
    echo "skipped: $tool is not installed (packaging/install-deps.sh installs it)"
    exit 77
  fi
done
# Node resolves puppeteer-core from the script's folder: run a copy next to node_modules.
mkdir -p "$packages/tests"
cp "$(dirname "${BASH_SOURCE[0]}")/capture_page_test.mjs" "$packages/tests/"
PIAZZA_CHROMIUM=$(command -v "${PIAZZA_CHROMIUM:-chromium}") \
  exec node "$packages/tests/capture_page_test.mjs" "$piazza" "$work" $shots
