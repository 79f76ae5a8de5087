#!/usr/bin/env bash
# Installs every Debian 12 package Piazza needs to build, run and test.
# Idempotent and non-interactive: when everything is present it only runs dpkg-query
# and exits within a second. Run as root, or with sudo available.
set -euo pipefail

packages=(
  # toolchain
  build-essential cmake ninja-build ccache pkg-config git clang-format
  # the fuzz preset: clang with libFuzzer and the sanitizer runtimes
  clang libclang-rt-14-dev
  # core libraries
  libeigen3-dev libopencv-dev libceres-dev libpcl-dev libspdlog-dev libfmt-dev
  nlohmann-json3-dev libcli11-dev libsqlite3-dev libsodium-dev libssl-dev
  libcurl4-openssl-dev libqrencode-dev
  # images (core/image): JPEG and PNG without OpenCV's imgcodecs
  libturbojpeg0-dev libpng-dev
  # network
  libboost-dev libboost-system-dev libboost-thread-dev
  # GUI and rendering (Qt6 + VTK 9; VTK's CMake config wants MPI for C)
  qt6-base-dev qt6-base-dev-tools libqt6opengl6-dev libgl-dev
  libvtk9-dev libopenmpi-dev
  # tests and benchmarks
  libgtest-dev libgmock-dev libbenchmark-dev
  # peers and test tools; chromium and ffmpeg test the web pages with a fake camera
  colmap cloudcompare xvfb xauth openssl chromium ffmpeg
  # the web pages are bundled at build time (npm packages pinned by resources/web's lock)
  nodejs
)

missing=()
for p in "${packages[@]}"; do
  status=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
  [[ "$status" == "install ok installed" ]] || missing+=("$p")
done

# Debian's nodejs comes without npm (a separate package); other builds of nodejs bundle it.
if ! command -v npm >/dev/null 2>&1; then missing+=(npm); fi

if ((${#missing[@]} == 0)); then
  echo "install-deps: all ${#packages[@]} packages present"
  exit 0
fi

echo "install-deps: installing ${#missing[@]} missing package(s): ${missing[*]}"
sudo_cmd=()
if [[ $(id -u) -ne 0 ]]; then sudo_cmd=(sudo); fi
export DEBIAN_FRONTEND=noninteractive
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
echo "install-deps: done"
