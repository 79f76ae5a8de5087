#!/usr/bin/env bash
# Sustained throughput of a hub (a timed CLI run, not a unit test): DEVICES virtual phones
# stream a synthetic capture (phones walking full circles) into `piazza serve` on loopback in
# real time, FPS frames per second each. Every 5 s it prints the job's queue (frames stored
# and waiting for the engine), frames stored and frames registered, then the time from the
# last upload to the job going idle.
#
#   tests/bench/hub_throughput.sh [BUILD_DIR] [WORK_DIR] [DEVICES] [FRAMES] [FPS]
#
# Defaults: build/release, a fresh temporary folder, 3 devices x 100 frames at 1 frame/s.
set -euo pipefail
build=${1:-build/release}
work=${2:-$(mktemp -d -t piazza_throughput_XXXXXX)}
devices=${3:-3}
frames=${4:-100}
fps=${5:-1}
piazza="$build/app/piazza"
[ -x "$piazza" ] || { echo "no piazza binary at $piazza" >&2; exit 1; }

if [ ! -d "$work/synth/images" ]; then
  "$piazza" synth --output "$work/synth" --devices "$devices" --frames "$frames" --arc 360 \
    --seed 4 --no-depth >/dev/null
fi
rm -rf "$work/hub"
echo 'throughput bench password' >"$work/pw"
"$piazza" user add --data "$work/hub" --name bench --password-file "$work/pw" >/dev/null
port=$((20000 + RANDOM % 20000))
"$piazza" serve --data "$work/hub" --listen "127.0.0.1:$port" >"$work/serve.log" 2>&1 &
serve=$!
phones=()
cleanup() {
  for p in "${phones[@]}"; do kill "$p" 2>/dev/null || true; done
  kill "$serve" 2>/dev/null || true
  wait "$serve" 2>/dev/null || true
}
trap cleanup EXIT
url="http://127.0.0.1:$port"
for _ in $(seq 100); do
  curl -s -o /dev/null "$url/api/v1/jobs" && break
  sleep 0.1
done
token=$(curl -s -X POST -d '{"name":"bench","password":"throughput bench password"}' \
  "$url/api/v1/login" | python3 -c 'import json,sys; print(json.load(sys.stdin)["token"])')

start=$(date +%s.%N)
for k in $(seq "$devices"); do
  "$piazza" phone --hub "$url" --user bench --password-file "$work/pw" --job bench \
    --device "Synthetic Phone$k SimOS" --images "$work/synth/images/phone$k" --realtime \
    --fps "$fps" --wait-seconds 0 >"$work/phone$k.log" 2>&1 &
  phones+=($!)
done

status() {
  curl -s -H "Authorization: Bearer $token" "$url/api/v1/jobs?name=bench" |
    python3 -c 'import json,sys; j=json.load(sys.stdin)["jobs"]; print(j[0]["id"] if j else "")'
}
job=""
echo "seconds | queue | stored | registered | idle"
uploads_done=""
while true; do
  sleep 5
  [ -n "$job" ] || job=$(status)
  [ -n "$job" ] || continue
  now=$(python3 -c "import time; print(f'{time.time() - $start:.0f}')")
  line=$(curl -s -H "Authorization: Bearer $token" "$url/api/v1/jobs/$job" | python3 -c '
import json, sys
j = json.load(sys.stdin)
print(j["queue"], j["frames"]["total"], j["frames"]["registered"], "yes" if j["idle"] else "no")')
  read -r queue stored registered idle <<<"$line"
  echo "$now | $queue | $stored | $registered | $idle"
  if [ -z "$uploads_done" ]; then
    running=0
    for p in "${phones[@]}"; do kill -0 "$p" 2>/dev/null && running=1; done
    [ "$running" = 0 ] && uploads_done=$now && echo "last upload by $now s"
  fi
  if [ -n "$uploads_done" ] && [ "$idle" = yes ]; then
    echo "idle $((now - uploads_done)) s after the last upload (+- 5 s)"
    break
  fi
done
