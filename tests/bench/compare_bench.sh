#!/usr/bin/env bash
# Survey comparison on large clouds (timed CLI runs, not unit tests), Piazza and
# CloudCompare (when installed) on the same files in the same session:
#   - M3C2: 100 000 core points on two 2 M-point epochs of a synthetic terrain;
#   - alignment with scale (ICP) of 1 M points onto the 2 M reference;
#   - statistical outlier removal on 5 M points.
# Prints wall time, CPU share and peak memory of each run.
#
#   tests/bench/compare_bench.sh [BUILD_DIR] [WORK_DIR]
set -euo pipefail
build=${1:-build/release}
work=${2:-$(mktemp -d -t piazza_compare_bench_XXXXXX)}
piazza="$build/app/piazza"
generator="$build/tests/bench/compare_bench"
[ -x "$piazza" ] || { echo "no piazza binary at $piazza" >&2; exit 1; }
[ -x "$generator" ] || { echo "no compare_bench at $generator" >&2; exit 1; }
mkdir -p "$work"
cd "$work"
[ -f noisy5m.ply ] || "$OLDPWD/$generator" generate . 2>/dev/null || "$generator" generate .
case "$piazza" in /*) ;; *) piazza="$OLDPWD/$piazza" ;; esac

timed() {  # label, command...
  local label=$1
  shift
  /usr/bin/time -f "$label: %e s wall, %P CPU, %M KB peak" "$@" >"$label.log" 2>&1 ||
    { cat "$label.log"; exit 1; }
  grep -E "^$label:" "$label.log"
  grep -E "RMS|M3C2 distance:|kept|Processed finished|RMS:" "$label.log" | sed 's/^/    /'
}

timed piazza_m3c2 "$piazza" compare --reference epoch1.ply --compared epoch2.ply --core core.ply \
  --normal-radius 0.5 --cylinder-radius 0.25 --cylinder-half-length 1 --output m3c2.ply --force
timed piazza_align "$piazza" align --reference epoch1.ply --cloud moving.ply --output aligned.ply \
  --overlap 0.9 --force
timed piazza_sor "$piazza" clean --input noisy5m.ply --output clean.ply --sor 6,1 --force

if command -v CloudCompare >/dev/null; then
  export QT_QPA_PLATFORM=offscreen
  rm -f ./*REGISTRATION_MATRIX* ./noisy5m_SOR_*
  # CloudCompare's ICP starts from the clouds as they are (no coarse step of its own).
  timed cloudcompare_align CloudCompare -SILENT -AUTO_SAVE OFF -O moving.ply -O epoch1.ply -ICP \
    -ADJUST_SCALE -OVERLAP 90 -RANDOM_SAMPLING_LIMIT 100000
  cat ./*REGISTRATION_MATRIX* | sed 's/^/    /'
  timed cloudcompare_sor CloudCompare -SILENT -AUTO_SAVE OFF -O noisy5m.ply -SOR 6 1.0 \
    -C_EXPORT_FMT PLY -SAVE_CLOUDS
else
  echo "CloudCompare not installed: no peer runs"
fi
