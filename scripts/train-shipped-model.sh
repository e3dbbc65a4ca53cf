#!/usr/bin/env bash
# Trains the model shipped in models/handtree-synth-v1 (docs/model.md) and assembles its folder.
#
#   scripts/train-shipped-model.sh [RUN_FOLDER]        # default runs/synth-v1
#
# The cpu preset on the realistic scenes, labelled in the union of the datasets' joints
# (union24: writes NYU's 14, ICVL's 16, MSRA's and HANDS2017's 21). Interrupted, it is run again
# with the same arguments: the training resumes from its last checkpoint (`train --resume`).
# The schedule: 100,000 steps of batch 32, the learning rate 0.01, dropped tenfold at step 60,000
# and again at 90,000 (docs/model.md says how the shipped folder came to it, in legs); the centre
# network's hand score chooses among four blob centres and two places within the blobs.
# Each frame is cropped three times at test time: at the depth path's centre, then twice at the palm
# centre the last crop's joints give (`model.recentre = 2`), each of those two read again turned
# ±15° in its plane (`model.turns_deg`), the mean of the seven views its pose.
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${1:-runs/synth-v1}
MODEL=models/handtree-synth-v1
HANDTREE=${HANDTREE:-target/release/handtree}
source scripts/model-folder.sh

if [[ -f "$RUN/checkpoint.safetensors" && ! -f "$RUN/model.safetensors" ]]; then
  "$HANDTREE" train --out "$RUN" --resume
elif [[ ! -f "$RUN/model.safetensors" ]]; then
  "$HANDTREE" train --preset cpu --scene realistic --joints union24 --steps 100000 --seed 1 \
    --set 'train.lr_steps=[60000, 90000]' \
    --set centre.steps=3000 --set centre.train_frames=16384 --set centre.score.ends=2 \
    --set model.recentre=2 --set 'model.turns_deg=[-15.0, 15.0]' \
    --set train.eval_every=1000 --set train.checkpoint_every=500 \
    --out "$RUN"
fi

# The int8 graph is made (calibrated on the run's training crops) the first time its engine runs.
"$HANDTREE" eval --model "$RUN" --engine onnxruntime-int8 >/dev/null

mkdir -p "$(dirname "$MODEL")"
tmp=$(mktemp -d "${MODEL}.tmpXXXXXX")
chmod 755 "$tmp"
for f in config.toml model.safetensors centre.safetensors centre.json palm_template.json \
  model_int8.onnx metrics.jsonl; do
  cp "$RUN/$f" "$tmp/"
done
mkdir -p "$tmp/report"
for f in evaluation.json table.txt real_nyu.json centres.json; do
  [[ -f "$RUN/report/$f" ]] && cp "$RUN/report/$f" "$tmp/report/"
done
put_in_place "$tmp" "$MODEL"
