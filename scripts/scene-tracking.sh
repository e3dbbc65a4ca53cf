#!/usr/bin/env bash
# Live tracking in scenes, over many sequences rather than one: for each seed, 300 frames of one
# hand moving in front of a body, with an object in the scene and one nearer the camera than the
# hand (the replay of docs/live.md, seed 5 there), replayed through `handtree live --fps 0`; a
# frame is tracked where the predicted palm centre lies within 30 mm of the labels'. Prints the
# tracked frames and the mean 3D error per seed, then the total. The sequences are written once
# into out/scene-tracking/seq-SEED and kept, and written again after the scenes change
# (scripts/render-once.sh).
#
#   scripts/scene-tracking.sh [RUN] [SEEDS]     # default: the shipped model, seeds 5 to 12
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1:-}
seeds=${2:-5 6 7 8 9 10 11 12}
bin=${HANDTREE:-target/release/handtree}
out=out/scene-tracking
model=()
[[ -n "$run" ]] && model=(--model "$run")
mkdir -p "$out"
total=0
frames=0
source scripts/render-once.sh
for seed in $seeds; do
  seq=$out/seq-$seed
  render_once "$seq" --sequence --scene realistic --set scene.body=1 --set scene.object=1 \
    --set scene.object_in_front=1 --set scene.second_hand=0 --count 0 --test 300 --seed "$seed"
  rec=$out/live-$seed
  rm -rf "$rec"
  "$bin" live "${model[@]}" --source "$seq/test" --fps 0 --port 0 --record "$rec" >"$out/live-$seed.log" 2>&1
  read -r tracked labelled error < <(python3 -c "
import json, sys
d = json.load(open(sys.argv[1]))
print(d['tracked_frames'], d['labelled_frames'], round(d['mean_error_mm'], 1))" "$rec/live.json")
  echo "seed $seed: $tracked of $labelled tracked, mean error $error mm"
  total=$((total + tracked))
  frames=$((frames + labelled))
done
python3 -c "import sys; t, n = map(int, sys.argv[1:]); print(f'all: {t} of {n} tracked ({100 * t / n:.1f} %)')" "$total" "$frames"
