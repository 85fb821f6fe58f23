#!/usr/bin/env bash
# The full objective study on the demo corpus (SYNTHETIC ground truth), one command:
# builds the corpus if absent, trains the four ablations and the full model at one equal budget
# (one epoch of the default model's recipe, seed 1), then evaluates them with the two committed
# models and both references, greedy and sampled, with the as-say, dropped-input and ceiling rows
# (docs/evaluation.md, "What it costs"), and writes OUT/eval.{md,csv,json} and OUT/plots/.
#
#   tools/eval-demo.sh [CORPUS_DIR [RUNS_DIR [OUT_DIR]]]      (defaults: demo-corpus runs eval-demo)
#
# Every step resumes: an interrupted training continues from its state file (`train --resume`),
# finished checkpoints are kept, so running the script again picks up where it stopped.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="${UPPERFACE:-$here/build/app/upperface}"
corpus="${1:-demo-corpus}"
runs="${2:-runs}"
out="${3:-eval-demo}"
[ -x "$bin" ] || { echo "eval-demo: $bin not found; run ./setup.sh --no-run first" >&2; exit 1; }

[ -f "$corpus/manifest.json" ] || "$bin" corpus demo -o "$corpus" --jobs 2
mkdir -p "$runs"

# The autoregressive transformer's recipe (assets/transformer-ar.train.json) at a budget of one epoch for every variant
# (one thread each: docs/results/eval-demo.md's numbers were made so, two trainings at a time on two cores).
recipe=(--arch transformer --corpus "$corpus" --split si --batch 32 --warmup 300 --lr-scale 0.5 --clip 1
        --threads 1 --epochs 1 --patience 3 --seed 1)
train() {  # NAME [extra options]
  local name="$1"; shift
  local m="$runs/$name.safetensors"
  if [ -f "$m.state" ] && [ ! -f "$runs/$name.done" ]; then
    "$bin" train --out "$m" --resume
  elif [ ! -f "$runs/$name.done" ]; then
    "$bin" train "${recipe[@]}" --out "$m" "$@"
  fi
  touch "$runs/$name.done"
}
train full-1ep
for part in speech text cmam aur; do train "no-$part-1ep" --ablate "$part"; done

"$bin" eval --corpus "$corpus" --split si --seed 1 --sample 0.8 -o "$out" \
  --plot-ipus s07-nyc-m7_arctic_a0001:0,s08-gb-f5_arctic_a0067:0 \
  --model transformer="$here/assets/transformer-ar.safetensors" \
  --model lstm="$here/assets/baseline-lstm.safetensors" \
  --model full-1ep="$runs/full-1ep.safetensors" \
  --model no-speech-1ep="$runs/no-speech-1ep.safetensors" \
  --model no-text-1ep="$runs/no-text-1ep.safetensors" \
  --model no-cmam-1ep="$runs/no-cmam-1ep.safetensors" \
  --model no-aur-1ep="$runs/no-aur-1ep.safetensors"
