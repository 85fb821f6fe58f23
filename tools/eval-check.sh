#!/usr/bin/env bash
# The new-speech check (SYNTHETIC ground truth): the project's own 12 sentences
# (assets/check_sentences.txt, not from ARCTIC) spoken by the four espeak-ng voices the demo corpus
# does not have (s09..s12), with new gesture speakers (speaker seeds moved by 100), then every given
# model evaluated on all its IPUs as `say` decodes it, beside the same model with its inputs dropped,
# the references and the generator's ceiling.
#
#   tools/eval-check.sh MODEL [MODEL ...]      MODEL: NAME=M.safetensors or M.safetensors
#   CHECK_CORPUS=DIR (default check-corpus)  CHECK_OUT=DIR (default eval-check)
#   EVAL_ARGS="--threads 1 --bootstrap 200"  (passed on to upperface eval)
#
# Idempotent and resumable: `corpus demo` keeps every finished utterance and recording, so a second
# run (or one after Ctrl-C) only makes what is missing; the evaluation is rerun each time.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="${UPPERFACE:-$here/build/app/upperface}"
corpus="${CHECK_CORPUS:-check-corpus}"
out="${CHECK_OUT:-eval-check}"
[ -x "$bin" ] || { echo "eval-check: $bin not found; run ./setup.sh --no-run first" >&2; exit 1; }
[ $# -ge 1 ] || { echo "usage: tools/eval-check.sh NAME=M.safetensors [...]" >&2; exit 2; }

"$bin" corpus demo -o "$corpus" --prompts-file "$here/assets/check_sentences.txt" \
  --speakers s09-us-m2,s10-rp-f3,s11-sc-f1,s12-029-m4 --speaker-seed-offset 100 --jobs 2

models=()
for m in "$@"; do
  if [[ "$m" == *=* ]]; then models+=(--model "$m"); else models+=(--model "$(basename "$m" .safetensors)=$m"); fi
done
# shellcheck disable=SC2086  # EVAL_ARGS is a list of options
"$bin" eval --corpus "$corpus" --split all --seed 1 --ceiling-draws 6 -o "$out" "${models[@]}" ${EVAL_ARGS:-}
