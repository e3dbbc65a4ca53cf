#!/usr/bin/env bash
# Scores a trained run on the user's path (`handtree predict`: depth-only centres refined by the
# run's centre network, no labels) on two synthetic held-out sets, 300 frames each of seed 77
# (a seed no training stream uses): today's hand-only distribution and the realistic scenes;
# and on the six real NYU frames (`handtree eval --model`, which also scores the run's own
# held-out set, its report written to OUT/report). Prints one line per set.
#
#   scripts/score-distributions.sh runs/NAME [OUT]
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1:?usage: scripts/score-distributions.sh RUN [OUT]}
out=${2:-out/score/$(basename "$run")}
bin=${HANDTREE:-target/release/handtree}
source scripts/render-once.sh
for scene in hand-only realistic; do
  held=out/heldout-$scene
  render_once "$held" --scene "$scene" --count 0 --test 300 --seed 77
  "$bin" predict --model "$run" --dataset synth --input "$held"/test/depth_1_*.png --out "$out/$scene" >/dev/null
  "$bin" eval --dataset synth --gt "$held/test/labels_uvd.txt" --pred "$scene=$out/$scene/predictions_uvd.txt" \
    --out "$out/$scene/eval" | grep -E "^$scene "
done
"$bin" eval --model "$run" --frames 1000 --out "$out/report" | grep -E "^real NYU"
