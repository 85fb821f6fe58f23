#!/usr/bin/env bash
# One-command set-up: installs Debian packages, configures, builds, and runs the main job
# (the demo session: viewer when a display exists, otherwise a rendered video).
# Usage: ./setup.sh [--no-run] [--build-dir DIR]
set -euo pipefail
cd "$(dirname "$0")"
RUN=1
BUILD=build
while [ $# -gt 0 ]; do
  case "$1" in
    --no-run) RUN=0 ;;
    --build-dir) BUILD="$2"; shift ;;
    -h|--help) sed -n '2,4p' "$0"; exit 0 ;;
    *) echo "setup.sh: unknown option '$1'" >&2; exit 2 ;;
  esac
  shift
done

PACKAGES=(
  build-essential cmake pkg-config git ca-certificates
  libeigen3-dev libsndfile1-dev libsamplerate0-dev nlohmann-json3-dev
  libespeak-ng-dev espeak-ng-data
  libglfw3-dev libglm-dev libimgui-dev libtinygltf-dev libmeshoptimizer-dev libgl-dev mesa-common-dev
  libosmesa6-dev libgl1-mesa-dri
  libopencv-core-dev libopencv-imgproc-dev libopencv-imgcodecs-dev libopencv-videoio-dev
  doctest-dev libboost-math-dev libsdl2-dev libpugixml-dev libcpp-httplib-dev
  ffmpeg praat xvfb xauth
  libopenmpi-dev openmpi-bin
  clang libclang-rt-14-dev  # the fuzz harnesses (tools/fuzz.sh): clang's libFuzzer, ASan and UBSan
)
missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE=Release
cmake --build "$BUILD" -j"$(nproc)"

if [ "$RUN" -eq 1 ]; then
  "$BUILD"/app/upperface demo
fi
