#!/usr/bin/env bash
# A long session for the viewer's benchmark (`upperface-view SESSION --bench-frames N`): the MFA
# recording of ../shared looped to about MINUTES minutes (default 30), its word tier repeated at
# every loop, SYNTHETIC ground-truth and prediction curves (sums of sines with a fast component,
# 24 fps) and a SYNTHETIC source video (ffmpeg's testsrc2, 320x240, 25 fps, a key frame every
# second) as long as the recording.
#
#   tools/long-session.sh OUT_DIR [MINUTES]     then: upperface-view OUT_DIR/long.session.json
#   UPPERFACE=path/to/upperface  UPPERFACE_SHARED_DIR=path/to/shared (default ../shared)
#
# Everything but the recording and its words is SYNTHETIC. A second run reuses what exists.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="${UPPERFACE:-$here/build/app/upperface}"
shared="${UPPERFACE_SHARED_DIR:-$here/../shared}"
[ $# -ge 1 ] || { echo "usage: tools/long-session.sh OUT_DIR [MINUTES]" >&2; exit 2; }
out="$1"
minutes="${2:-30}"
[[ "$minutes" =~ ^[0-9]+$ ]] && [ "$minutes" -ge 1 ] && [ "$minutes" -le 240 ] ||
  { echo "long-session: MINUTES must be a whole number in 1..240, got '$minutes'" >&2; exit 2; }
[ -x "$bin" ] || { echo "long-session: $bin not found; run ./setup.sh --no-run first" >&2; exit 1; }
wav="$shared/data/speech/mfa/acoustic_corpus.wav"
grid="$shared/data/speech/mfa/acoustic_corpus.TextGrid"
[ -f "$wav" ] || { echo "long-session: $wav not found (set UPPERFACE_SHARED_DIR)" >&2; exit 1; }
command -v ffmpeg >/dev/null || { echo "long-session: ffmpeg not found" >&2; exit 1; }
mkdir -p "$out"

# The loop count from the recording's length (26.72325 s for the MFA recording).
len="$(awk 'NR == 5 { print $1 }' "$grid")"
loops="$(awk -v m="$minutes" -v l="$len" 'BEGIN { n = int(m * 60 / l + 0.999); print (n < 1 ? 1 : n) }')"
dur="$(awk -v n="$loops" -v l="$len" 'BEGIN { printf "%.5f", n * l }')"
echo "long-session: $loops loops of ${len} s = ${dur} s" >&2

step() { [ -s "$1" ] && { echo "long-session: $1 exists, kept" >&2; return 1; }; return 0; }

if step "$out/long.wav"; then
  ffmpeg -hide_banner -loglevel error -y -stream_loop $((loops - 1)) -i "$wav" -c:a pcm_s16le \
    "$out/long.tmp.wav"
  mv "$out/long.tmp.wav" "$out/long.wav"
fi
if step "$out/long.words.csv"; then
  "$bin" words "$grid" -o "$out/one.words.csv" >/dev/null
  awk -F, -v n="$loops" -v l="$len" 'NR == 1 { print; next } { row[++k] = $0; s[k] = $1; e[k] = $2 }
    END { for (i = 0; i < n; ++i) for (j = 1; j <= k; ++j) {
            w = substr(row[j], length(s[j]) + length(e[j]) + 3)
            printf "%.5f,%.5f,%s\n", s[j] + i * l, e[j] + i * l, w } }' \
    "$out/one.words.csv" >"$out/long.words.tmp.csv"
  mv "$out/long.words.tmp.csv" "$out/long.words.csv"
  rm -f "$out/one.words.csv"
fi
# SYNTHETIC curves: slow sines plus a fast one (so that a zoomed-out lane has a real envelope).
curves() {
  awk -v d="$dur" -v ph="$2" 'BEGIN {
    print "frame,timestamp,AU01_r,AU02_r,AU04_r,AU05_r,AU06_r,AU07_r,pose_Rx,pose_Ry,pose_Rz"
    n = int(d * 24)
    for (k = 0; k < n; ++k) {
      t = k / 24; line = (k + 1) "," t
      for (c = 0; c < 6; ++c) {
        v = 2.0 + 1.2 * sin(t * (0.9 + 0.15 * c) + c + ph) + 0.6 * sin(t * (7.1 + c) + ph)
        line = line "," sprintf("%.4f", v < 0 ? 0 : v)
      }
      for (c = 0; c < 3; ++c) line = line "," sprintf("%.4f", 0.2 * sin(t * (0.7 + 0.3 * c) + ph) + 0.05 * sin(t * 5.3 + c))
      print line
    } }' >"$1.tmp"
  mv "$1.tmp" "$1"
}
step "$out/gt.csv" && curves "$out/gt.csv" 0.0
step "$out/pred.csv" && curves "$out/pred.csv" 0.9
if step "$out/video.mp4"; then
  ffmpeg -hide_banner -loglevel error -y -f lavfi -i "testsrc2=size=320x240:rate=25:duration=$dur" \
    -c:v libx264 -preset ultrafast -g 25 -pix_fmt yuv420p -an "$out/video.tmp.mp4"
  mv "$out/video.tmp.mp4" "$out/video.mp4"
fi
"$bin" session new --audio "$out/long.wav" --words "$out/long.words.csv" --gt "$out/gt.csv" --synthetic \
  --video "$out/video.mp4" -o "$out/long.session.json" >&2
"$bin" session add-prediction "$out/long.session.json" --name sines --path "$out/pred.csv" >&2
echo "$out/long.session.json"
