#!/usr/bin/env bash
# Retrains the pose network of the shipped model (models/handtree-synth-v1) with the jitter cap
# (`centre.jitter_max_mm = 60`, the presets' default since 2026-12-23; docs/real.md, "Training
# crops that lost the hand"), from its seed, on the folder's own configuration and schedule
# (or the settings given after DEST) and on its own centre network, which is kept; then
# assembles the folder again: the int8 graph, the report re-scored (`eval --model`) and
# SHA256SUMS rebuilt. Legs 7, 8, 10 and 11 of docs/model.md were trained by it; leg 9 (trained on by
# `train --resume --steps 20000`) was assembled by it.
#
#   scripts/retrain-shipped-pose.sh [RUN] [DEST] [TRAIN ARGS...]   # defaults: runs/synth-v1-pose, the shipped folder
#
# TRAIN ARGS go to `handtree train` after the folder's own settings when RUN is new, e.g. a schedule
# of its own (an interrupted RUN resumes on the settings it started with):
#   scripts/retrain-shipped-pose.sh runs/synth-v3 out/synth-v1-candidate --set 'train.lr_steps=[10875]'
#
# DEST elsewhere (e.g. out/synth-v1-candidate) assembles the new folder there and leaves the
# shipped one as it is, to be scored first (scripts/score-shipped-model.sh DEST).
# The centre network is kept by copying it into RUN before `train` (stage 1 finds its key).
# Its key names no `centre.score.ends` (its hand score was trained on blob centres alone), so
# the run trains with ends = 0 and the folder keeps its ends = 2, a test-time choice (leg 5 of
# docs/model.md). A RUN that already holds its pose network is not trained again; an
# interrupted one resumes from its checkpoint.
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${1:-runs/synth-v1-pose}
MODEL=models/handtree-synth-v1
DEST=${2:-$MODEL}
shift $(( $# < 2 ? $# : 2 ))
HANDTREE=${HANDTREE:-target/release/handtree}
source scripts/model-folder.sh

if [[ -f "$RUN/checkpoint.safetensors" && ! -f "$RUN/model.safetensors" ]]; then
  "$HANDTREE" train --out "$RUN" --resume
elif [[ ! -f "$RUN/model.safetensors" ]]; then
  mkdir -p "$RUN"
  cp "$MODEL/centre.safetensors" "$MODEL/centre.json" "$RUN"/
  "$HANDTREE" train --config "$MODEL/config.toml" --set centre.jitter_max_mm=60 \
    --set centre.score.ends=0 --set 'train.precision="auto"' "$@" --out "$RUN"
fi
# The int8 graph, calibrated on the run's training crops.
"$HANDTREE" eval --model "$RUN" --engine onnxruntime-int8 >/dev/null

mkdir -p "$(dirname "$DEST")"
tmp=$(mktemp -d "${DEST}.tmpXXXXXX")
chmod 755 "$tmp"
cp -r "$MODEL"/. "$tmp"/
rm -f "$tmp/SHA256SUMS"
for f in model.safetensors palm_template.json model_int8.onnx metrics.jsonl; do
  cp "$RUN/$f" "$tmp/"
done
# The run's configuration, with the folder's test-time choice among the places within the blobs.
with_test_time_ends "$RUN/config.toml" "$tmp/config.toml"
rescore_report "$tmp" out/retrain-shipped-pose "$DEST"
put_in_place "$tmp" "$DEST"
