#!/usr/bin/env bash
# Every figure of the model card (docs/model.md) for a model folder, through the user's path
# (depth-only centres, no labels before the score, seeds the training never used):
#   - the synthetic held-out sets of today's distribution and of the realistic scenes, and the
#     six real NYU frames (scripts/score-distributions.sh);
#   - two live replays, a hand alone and a scene (a body behind the hand, an object in front),
#     300 frames each at full speed: frames/s, stage times, frames tracked;
#   - the result files `handtree test` writes for NYU, ICVL and HANDS2017 on fixtures in each
#     dataset's layout and camera, scored by `handtree eval`.
#
#   scripts/score-shipped-model.sh [MODEL] [OUT]     # defaults: models/handtree-synth-v1, out/card
set -euo pipefail
cd "$(dirname "$0")/.."
model=${1:-models/handtree-synth-v1}
out=${2:-out/card}
bin=${HANDTREE:-target/release/handtree}
mkdir -p "$out"

echo "== held-out sets and the real NYU frames"
scripts/score-distributions.sh "$model" "$out/score"

echo "== live replays (300 frames each, --fps 0)"
source scripts/render-once.sh
render_once out/seq-hand --sequence --count 0 --test 300 --seed 5
render_once out/seq-scene --sequence --scene realistic --set scene.body=1 --set scene.object=1 \
  --set scene.object_in_front=1 --set scene.second_hand=0 --count 0 --test 300 --seed 5
for seq in hand scene; do
  rm -rf "$out/live-$seq"
  "$bin" live --model "$model" --source "out/seq-$seq/test" --fps 0 --record "$out/live-$seq" \
    >"$out/live-$seq.log" 2>&1
  echo "live $seq: $(grep -E '^[0-9]+ frames in|^mean 3D error|^tracked' "$out/live-$seq.log" | tr '\n' ' ')"
done

echo "== each dataset's result files (synthetic fixtures in its layout)"
for layout in nyu icvl hands2017; do
  fx=out/fx-$layout
  if [ ! -d "$fx" ]; then
    if [ "$layout" = hands2017 ]; then
      "$bin" synth --layout "$layout" --count 60 --test 10 --out "$fx" >/dev/null
    else
      "$bin" synth --layout "$layout" --count 4 --test 20 --out "$fx" >/dev/null
    fi
  fi
  "$bin" test --model "$model" --dataset "$layout" --root "$fx" --out "$out/$layout.txt" >/dev/null 2>&1
  gt=$(find "$fx" -maxdepth 1 -name '*test_groundtruth_label.txt' | head -n 1)
  echo "$layout: $("$bin" eval --dataset "$layout" --gt "$gt" --pred "ours=$out/$layout.txt" | grep -E '^ours ')"
done
