#!/usr/bin/env bash
# Scores a trained run on the user's path for each depth-camera model of the renderer: 300
# held-out frames of the realistic scenes (seed 79, a seed no training stream or model-card set
# uses) rendered through each `--sensor` with its own camera and files (`--camera-files`: its
# intrinsics, frame size and depth unit, as that camera's software exports them), then
# `handtree predict --camera` (depth-only centres refined by the run's centre network) and
# `handtree eval --camera` (the 21 canonical joints, in that camera's mm). The same scenes with
# the renderer's default Kinect-like effects and NYU's camera come first, for the difference.
# Prints one line per set.
#
#   scripts/score-sensors.sh runs/NAME [OUT]
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1:?usage: scripts/score-sensors.sh RUN [OUT]}
out=${2:-out/score-sensors/$(basename "$run")}
bin=${HANDTREE:-target/release/handtree}
source scripts/render-once.sh
held=out/heldout79-default
render_once "$held" --scene realistic --count 0 --test 300 --seed 79
"$bin" predict --model "$run" --dataset synth --input "$held"/test/depth_1_*.png --out "$out/default" >/dev/null
"$bin" eval --dataset synth --gt "$held/test/labels_uvd.txt" --pred "default=$out/default/predictions_uvd.txt" \
  --out "$out/default/eval" | grep -E "^default "
for sensor in kinect_v1 time_of_flight coded_light active_stereo; do
  held=out/heldout79-$sensor
  render_once "$held" --scene realistic --sensor "$sensor" --camera-files --count 0 --test 300 --seed 79
  "$bin" predict --model "$run" --camera "$held/camera.toml" --dataset synth --input "$held"/test/depth_*.png \
    --out "$out/$sensor" >/dev/null
  "$bin" eval --dataset synth --camera "$held/camera.toml" --gt "$held/test/labels_uvd.txt" \
    --pred "$sensor=$out/$sensor/predictions_uvd.txt" --out "$out/$sensor/eval" | grep -E "^$sensor "
done
