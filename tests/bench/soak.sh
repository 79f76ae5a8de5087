#!/usr/bin/env bash
# Soak (a timed CLI run, not a unit test): PHONES virtual phones stream a synthetic capture
# into one `piazza serve` on loopback for MINUTES, in real time, half of them into each of two
# jobs, while the hub reconstructs. In the last fifth of the run the hub is killed (SIGKILL)
# KILLS times and restarted on the same data folder; the phones retry through it. Every 5 s
# it samples the hub's resident memory (VmRSS) and the jobs' stored and registered frames.
# At the end it checks that every frame a phone had acknowledged is stored once (the jobs'
# frame counts equal the frames the phones sent; ids are unique per device by schema), that
# every stored frame's image is on disk, and that no hub log holds an error; it prints the
# memory slope over the run before the first kill, after a warm-up of a fifth of the run.
# Then, for IDLE_MINUTES after the phones are done, no frame arrives while a client keeps
# reading every job, its model and its frames once a second: the slope of that phase tells a
# leak from memory that grows with the models.
#
#   tests/bench/soak.sh [BUILD_DIR] [WORK_DIR] [MINUTES] [PHONES] [KILLS] [IDLE_MINUTES]
#
# Defaults: build/release, a fresh temporary folder, 20 minutes, 10 phones, 5 kills, 5 idle
# minutes. SOAK_SERVE_ARGS adds options to `piazza serve` (e.g. "--descriptor-memory-mb 0").
set -euo pipefail
build=${1:-build/release}
work=${2:-$(mktemp -d -t piazza_soak_XXXXXX)}
minutes=${3:-20}
phones=${4:-10}
kills=${5:-5}
idle_minutes=${6:-5}
piazza="$build/app/piazza"
[ -x "$piazza" ] || { echo "no piazza binary at $piazza" >&2; exit 1; }
mkdir -p "$work"
seconds=$((minutes * 60))
frames=40  # Per phone, spread over the run.
fps=$(python3 -c "print($frames / ($seconds * 0.95))")

if [ ! -d "$work/synth/images/phone$phones" ]; then
  "$piazza" synth --output "$work/synth" --preset object --devices "$phones" --frames "$frames" \
    --arc 40 --seed 7 --no-depth --force >/dev/null
fi
rm -rf "$work/hub" "$work"/serve*.log "$work"/phone*.log
echo 'soak password' >"$work/pw"
"$piazza" user add --data "$work/hub" --name soak --password-file "$work/pw" >/dev/null
port=$((20000 + RANDOM % 20000))
url="http://127.0.0.1:$port"
serve=
start_hub() {
  # shellcheck disable=SC2086  # Word splitting of the extra options is meant.
  "$piazza" serve --data "$work/hub" --listen "127.0.0.1:$port" ${SOAK_SERVE_ARGS:-} \
    >>"$work/serve$1.log" 2>&1 &
  serve=$!
  for _ in $(seq 300); do
    curl -s -o /dev/null "$url/api/v1/health" && return 0
    sleep 0.1
  done
  echo "the hub did not start" >&2
  return 1
}
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  [ -n "$serve" ] && kill "$serve" 2>/dev/null || true
}
trap cleanup EXIT
start_hub 0

begin=$(date +%s)
for k in $(seq "$phones"); do
  job=soak$((k % 2))
  "$piazza" phone --hub "$url" --user soak --password-file "$work/pw" --job "$job" \
    --device "Synthetic Phone$k SimOS" --images "$work/synth/images/phone$k" --realtime \
    --fps "$fps" --retry-seconds 300 --wait-seconds 120 >"$work/phone$k.log" 2>&1 &
  pids+=($!)
  sleep 0.5
done

token=$(curl -s -X POST -d '{"name":"soak","password":"soak password"}' "$url/api/v1/login" |
  python3 -c 'import json,sys; print(json.load(sys.stdin)["token"])')
counts() {  # "stored registered" summed over the jobs
  curl -s -m 5 -H "Authorization: Bearer $token" "$url/api/v1/jobs" | python3 -c '
import json, sys, urllib.request
jobs = json.load(sys.stdin)["jobs"]
stored = registered = 0
for job in jobs:
    request = urllib.request.Request(sys.argv[1] + "/api/v1/jobs/%d" % job["id"],
                                     headers={"Authorization": "Bearer " + sys.argv[2]})
    detail = json.load(urllib.request.urlopen(request, timeout=5))
    stored += detail["frames"]["total"]
    registered += detail["frames"]["registered"]
print(stored, registered)' "$url" "$token" 2>/dev/null || echo "- -"
}
kill_from=$((seconds * 4 / 5))
kill_every=$(((seconds - kill_from) / (kills + 1)))
next_kill=$kill_from
killed=0
echo "seconds,rss_kb,stored,registered" >"$work/rss.csv"
echo "seconds | hub RSS MiB | stored | registered"
while true; do
  now=$(($(date +%s) - begin))
  alive=0
  for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive=$((alive + 1)); done
  ((alive == 0)) && break
  if ((killed < kills && now >= next_kill)); then
    kill -KILL "$serve"
    wait "$serve" 2>/dev/null || true
    killed=$((killed + 1))
    echo "$now s: hub killed ($killed of $kills), restarting"
    start_hub "$killed"
    token=$(curl -s -X POST -d '{"name":"soak","password":"soak password"}' \
      "$url/api/v1/login" | python3 -c 'import json,sys; print(json.load(sys.stdin)["token"])')
    next_kill=$((next_kill + kill_every))
  fi
  rss=$(awk '/VmRSS/ {print $2}' "/proc/$serve/status" 2>/dev/null || echo 0)
  read -r stored registered < <(counts)
  echo "$now,$rss,$stored,$registered" >>"$work/rss.csv"
  if ((now % 30 < 5)); then
    printf '%7d | %11.0f | %6s | %10s\n' "$now" "$(echo "$rss / 1024" | bc -l)" "$stored" \
      "$registered"
  fi
  sleep 5
done

# The idle phase: once every job's engine is idle (at most 15 minutes after the phones are
# done), nothing arrives for IDLE_MINUTES while a reader polls every job's detail, model and
# frames.
all_idle() {
  curl -s -m 5 -H "Authorization: Bearer $token" "$url/api/v1/jobs" | python3 -c '
import json, sys, urllib.request
for job in json.load(sys.stdin)["jobs"]:
    request = urllib.request.Request(sys.argv[1] + "/api/v1/jobs/%d" % job["id"],
                                     headers={"Authorization": "Bearer " + sys.argv[2]})
    if not json.load(urllib.request.urlopen(request, timeout=5))["idle"]:
        sys.exit(1)' "$url" "$token" 2>/dev/null
}
engine_wait=$(($(date +%s) - begin))
until all_idle || (($(date +%s) - begin > engine_wait + 900)); do
  now=$(($(date +%s) - begin))
  rss=$(awk '/VmRSS/ {print $2}' "/proc/$serve/status" 2>/dev/null || echo 0)
  read -r stored registered < <(counts)
  echo "$now,$rss,$stored,$registered" >>"$work/rss.csv"
  sleep 5
done
idle_begin=$(($(date +%s) - begin))
echo "$engine_wait s: the phones are done; $idle_begin s: every job is idle"
last_sample=0
last_print=0
while (($(date +%s) - begin < idle_begin + idle_minutes * 60)); do
  now=$(($(date +%s) - begin))
  for job in $(curl -s -m 5 -H "Authorization: Bearer $token" "$url/api/v1/jobs" |
    python3 -c 'import json,sys; print(" ".join(str(j["id"]) for j in json.load(sys.stdin)["jobs"]))' \
      2>/dev/null); do
    for path in "" /model /frames; do
      curl -s -o /dev/null -m 10 -H "Authorization: Bearer $token" "$url/api/v1/jobs/$job$path"
    done
  done
  if ((now - last_sample >= 5)); then
    last_sample=$now
    rss=$(awk '/VmRSS/ {print $2}' "/proc/$serve/status" 2>/dev/null || echo 0)
    read -r stored registered < <(counts)
    echo "$now,$rss,$stored,$registered" >>"$work/rss.csv"
    if ((now - last_print >= 30)); then
      last_print=$now
      printf '%7d | %11.0f | %6s | %10s\n' "$now" "$(echo "$rss / 1024" | bc -l)" "$stored" \
        "$registered"
    fi
  fi
  sleep 1
done
idle_end=$(($(date +%s) - begin))

sent=0
failed=0
for k in $(seq "$phones"); do
  line=$(grep -o 'offered [0-9]*, sent [0-9]*, failed [0-9]*' "$work/phone$k.log" | tail -n 1)
  [ -n "$line" ] || { tail -n 5 "$work/phone$k.log"; echo "phone $k printed no summary"; exit 1; }
  sent=$((sent + $(awk '{print $4}' <<<"${line//,/}")))
  failed=$((failed + $(awk '{print $6}' <<<"${line//,/}")))
done
read -r stored registered < <(counts)
images=$(find "$work/hub/jobs" -path '*/images/*' -type f | wc -l)
errors=$(cat "$work"/serve*.log | grep -c "\[error\]\| error " || true)
echo "phones sent $sent frames ($failed failed); the hub stores $stored ($images image files),"
echo "registered $registered; hub killed $killed times; $errors error lines in the hub's logs"
python3 - "$work/rss.csv" "$((seconds / 5))" "$kill_from" "$idle_begin" "$idle_end" <<'PY'
import csv, sys
rows = [r for r in csv.DictReader(open(sys.argv[1])) if r["rss_kb"] not in ("", "0")]
def phase(name, start, stop):
    sel = [(float(r["seconds"]), float(r["rss_kb"]) / 1024, r["registered"]) for r in rows
           if start <= float(r["seconds"]) < stop]
    n = len(sel)
    if n < 3:
        print(f"{name}: too few samples ({n})")
        return
    mx = sum(t for t, _, _ in sel) / n
    my = sum(m for _, m, _ in sel) / n
    slope = sum((t - mx) * (m - my) for t, m, _ in sel) / sum((t - mx) ** 2 for t, _, _ in sel)
    print(f"{name}, {start:.0f}-{stop:.0f} s: RSS {min(m for _, m, _ in sel):.0f}-"
          f"{max(m for _, m, _ in sel):.0f} MiB, slope {slope * 60:.2f} MiB/min ({n} samples), "
          f"registered {sel[0][2]} -> {sel[-1][2]}")
phase("capture (before the first kill)", float(sys.argv[2]), float(sys.argv[3]))
phase("idle, reading only", float(sys.argv[4]), float(sys.argv[5]))
PY
[ "$sent" -eq "$stored" ] || { echo "FAILED: $sent frames sent but $stored stored"; exit 1; }
[ "$images" -eq "$stored" ] || { echo "FAILED: $stored frames but $images images"; exit 1; }
[ "$failed" -eq 0 ] || { echo "FAILED: $failed frames failed"; exit 1; }
[ "$errors" -eq 0 ] || { grep "\[error\]\| error " "$work"/serve*.log | head; exit 1; }
echo "soak passed"
