#!/usr/bin/env bash
# Installs what is missing, builds everything with warnings as errors (dev preset) and runs
# the whole test suite (unit, command-line, COLMAP interoperability, the hub end to end on
# loopback, under Xvfb the VTK panes against baseline images and the desktop app's GUI test,
# the installed program's start, and the .deb installed into a folder), runs the unit tests
# of the parsing libraries again under ASan + UBSan, fuzzes the request parsers and file
# readers for a bounded time each, then checks that the sources are clang-format clean.
# Exits non-zero on any failure.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bash packaging/install-deps.sh
cmake --preset dev >/dev/null
cmake --build --preset dev -j"$(nproc)"
ctest --preset dev -j"$(nproc)"

# The unit tests of the libraries that parse bytes and files or index memory by hand (util,
# geometry, the scene readers, capture, compare's k-d tree and M3C2) again under
# AddressSanitizer + UndefinedBehaviorSanitizer (the asan preset, Debug); any report fails.
cmake --preset asan >/dev/null
asan_tests=(util_test geometry_test scene_test capture_test compare_test)
cmake --build --preset asan -j"$(nproc)" --target "${asan_tests[@]}"
for t in "${asan_tests[@]}"; do
  echo "under ASan + UBSan: $t"
  ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
    "build/asan/tests/$t" --gtest_brief=1
done

# libFuzzer on what a client or a file can hand the hub (request parsing, PLY/XYZ clouds,
# COLMAP models, EXIF, the engine's checkpoints), each for a bounded number of inputs from its seed
# corpus in tests/fuzz/corpus/<target>; new inputs go to a temporary folder, not into the
# repository. -max_len is set per target so that inputs as large as real attacks fit (a
# 400 KB nested JSON array for the requests).
cmake --preset fuzz >/dev/null
cmake --build --preset fuzz -j"$(nproc)"
# A fixed seed and number of runs per target (about 30 s each here), so that CI fuzzes the
# same inputs every time: a finding is reproducible and a pass does not depend on luck.
# Longer, randomly seeded runs are for exploring (docs/benchmarks.md, "Fuzzing").
for spec in fuzz_request:524288:200000 fuzz_ply:65536:100000 fuzz_colmap:65536:80000 \
  fuzz_exif:65536:5000000 fuzz_checkpoint:262144:16000; do
  IFS=: read -r target max_len runs <<<"$spec"
  scratch=$(mktemp -d)
  mkdir "$scratch/corpus" "$scratch/tmp"
  echo "fuzzing $target: $runs inputs from seed 1"
  mkdir -p build/fuzz/artifacts
  if ! TMPDIR="$scratch/tmp" build/fuzz/tests/fuzz/"$target" -seed=1 -runs="$runs" \
    -max_total_time=120 -max_len="$max_len" -timeout=20 -rss_limit_mb=2048 -print_final_stats=1 \
    -artifact_prefix="build/fuzz/artifacts/$target-" "$scratch/corpus" \
    "tests/fuzz/corpus/$target" >"$scratch/log" 2>&1; then
    tail -n 60 "$scratch/log"
    echo "$target failed; the input is in build/fuzz/artifacts" >&2
    exit 1
  fi
  tail -n 6 "$scratch/log"
  rm -rf "$scratch"
done
bash packaging/check-format.sh
