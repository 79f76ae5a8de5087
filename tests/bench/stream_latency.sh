#!/usr/bin/env bash
# Streaming latency benchmark (a timed CLI run, not a unit test): renders a synthetic job of
# DEVICES x FRAMES frames at 1280x720 (phones walking full circles, interleaved in capture
# order), streams it through `piazza reconstruct`, and prints per model size the time from a
# frame's arrival to the first snapshot that shows it ("shown": registered and triangulated)
# and to the end of its AddFrame ("adjusted": local adjustment, and any global adjustment or
# merge it triggered, done), with the peak memory.
#
#   tests/bench/stream_latency.sh [BUILD_DIR] [WORK_DIR] [DEVICES] [FRAMES]
#
# Defaults: build/release, a fresh temporary folder, 4 devices x 100 frames (400 frames).
set -euo pipefail
build=${1:-build/release}
work=${2:-$(mktemp -d -t piazza_latency_XXXXXX)}
devices=${3:-4}
frames=${4:-100}
piazza="$build/app/piazza"
[ -x "$piazza" ] || { echo "no piazza binary at $piazza (build the release preset first)" >&2; exit 1; }

if [ ! -d "$work/synth/images" ]; then
  "$piazza" synth --output "$work/synth" --devices "$devices" --frames "$frames" --arc 360 \
    --seed 4 --no-depth >/dev/null
fi
rm -rf "$work/out"
/usr/bin/time -v "$piazza" reconstruct --images "$work/synth/images" --output "$work/out" \
  2>"$work/reconstruct.log" >/dev/null || { tail -20 "$work/reconstruct.log" >&2; exit 1; }
peak_kb=$(grep "Maximum resident set size" "$work/reconstruct.log" | awk '{print $NF}')
wall=$(grep "Elapsed (wall clock)" "$work/reconstruct.log" | awk '{print $NF}')

python3 - "$work/out/report.json" "$peak_kb" "$wall" <<'PY'
import json, statistics, sys
report = json.load(open(sys.argv[1]))
frames = report["frames"]
print(f"frames {report['images_total']}, registered {report['images_registered']}, "
      f"points {report['points']}, error {report['mean_reprojection_error_px']:.3f} px")
print(f"wall {sys.argv[3]}, peak RSS {int(sys.argv[2]) / 1024:.0f} MB")
print("frames before | frames | shown: median s | p90 s | max s | adjusted: median s | p90 s | max s")
edges = [0, 50, 100, 200, 400, 800, 1600]

def stats(values):
    values = sorted(values)
    p90 = values[min(len(values) - 1, int(0.9 * len(values)))]
    return f"{statistics.median(values):6.2f} | {p90:5.2f} | {values[-1]:5.2f}"

for lo, hi in zip(edges, edges[1:]):
    window = [f for i, f in enumerate(frames) if lo <= i < hi]
    if not window:
        continue
    shown = [f["seconds_to_snapshot"] for f in window if f["seconds_to_snapshot"] > 0]
    adjusted = [f["seconds"] for f in window]
    print(f"{lo:>4}-{hi:<4} | {len(window):>6} | {stats(shown) if shown else '-'} | "
          f"{stats(adjusted)}")
PY
echo "work folder: $work"
