#!/usr/bin/env bash
# The renderer's changes one at a time, and the realistic scenes themselves (issue 24's table
# in docs/real.md): each row trains the cpu preset at equal steps for each seed, then scores it
# with scripts/score-distributions.sh (the user's path: depth-only centres; today's and the
# realistic held-out sets, seed 77; the six real NYU frames). The rows named after one part of
# the realistic scenes train today's hand-only distribution with that part switched on;
# `realistic` is every part, and `realistic-right` every part but the left hands; `backs` is
# today's views with every yaw (the back of the hand towards the camera half the time), and
# `realistic-frontal` the realistic scenes with half their third-person views drawn within today's
# pitch and yaw (data.synth.view.frontal = 0.5). Suffixes add settings: +upright turns crops with
# model.roll = "arm_down" (the presets' default since 2026-12-18), +widest with "arm_down_widest"
# (the arm as the widest crossing of the ring), +capMM leaves centre offsets over MM mm out of
# the pose network's jitter (+cap60: centre.jitter_max_mm = 60), +endsN has the hand score choose
# among N places within the blobs after their centres (centre.score.ends, 0 in the presets;
# +ends2 is the scenes' setting), +csN trains each centre pass N steps (centre.steps; 600 in the
# cpu preset), +wrist draws the wrist over its anatomical range of motion (flexion 80, extension
# 70, radial 20, ulnar 30 degrees; WristRange::ANATOMICAL) instead of the symmetric 30;
# +reach and +noreach set data.synth.scene.reach (the body within the arm's reach; the realistic
# scenes' default since 2026-12-24); e.g. realistic-right+widest+cap60. Rows
# already trained (their folder holds model.safetensors) are only scored.
#
#   scripts/scene-ablation.sh [STEPS] [SEEDS] [ROWS]
#   e.g. scripts/scene-ablation.sh 1000 "1 2" "chirality views"
#
# Runs go to runs/ablation/ROW-sSEED, scores to runs/ablation/ROW-sSEED.score.
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-1000}
seeds=${2:-1 2}
rows=${3:-chirality thickness views surroundings sensors surface realistic realistic-right}
bin=${HANDTREE:-target/release/handtree}
# The training arguments of each row (the realistic scenes' values).
row_args() {
  local extra=() base=${1%%+*} suffix
  local rest=${1#"$base"}
  for suffix in ${rest//+/ }; do
    case $suffix in
      upright) extra+=(--set 'model.roll="arm_down"') ;;
      widest) extra+=(--set 'model.roll="arm_down_widest"') ;;
      cap[0-9]*) extra+=(--set "centre.jitter_max_mm=${suffix#cap}") ;;
      ends[0-9]*) extra+=(--set "centre.score.ends=${suffix#ends}") ;;
      cs[0-9]*) extra+=(--set "centre.steps=${suffix#cs}") ;;
      wrist) extra+=(--set 'data.synth.shape.wrist_deg={flexion=80.0, extension=70.0, radial=20.0, ulnar=30.0}') ;;
      reach) extra+=(--set 'data.synth.scene.reach=true') ;;
      noreach) extra+=(--set 'data.synth.scene.reach=false') ;;
      *) echo "unknown suffix '+$suffix' in row '$1' (upright widest capMM endsN csN wrist reach noreach)" >&2; exit 2 ;;
    esac
  done
  case "$base" in
    hand-only) args=(--scene hand-only) ;;
    chirality) args=(--scene hand-only --set 'data.synth.chirality="both"') ;;
    thickness) args=(--scene hand-only --set 'data.synth.shape.thickness=[0.95, 1.35]') ;;
    views) args=(--scene hand-only --set 'data.synth.view={kind="wide", roll_deg=180.0, pitch_deg=60.0, yaw_deg=100.0, egocentric=0.2}') ;;
    backs) args=(--scene hand-only --set 'data.synth.view={kind="around", roll_deg=60.0, pitch_deg=40.0, yaw_deg=180.0}') ;;
    surroundings) args=(--scene hand-only --set 'data.synth.scene={arm=true, body=0.75, body_behind_mm=[150.0, 600.0], plane=0.5, object=0.25, object_in_front=0.35, second_hand=0.1, reach=true}') ;;
    sensors) args=(--scene hand-only --set 'data.synth.sensor_models=["kinect_v1", "time_of_flight", "coded_light", "active_stereo"]') ;;
    surface) args=(--scene hand-only --set 'data.synth.surface={kind="blended", radius_mm=8.0}') ;;
    realistic) args=(--scene realistic --set 'data.synth.chirality="both"') ;;
    realistic-right) args=(--scene realistic --set 'data.synth.chirality="right"') ;;
    realistic-frontal) args=(--scene realistic --set 'data.synth.view.frontal=0.5') ;;
    *) echo "unknown row '$1' (hand-only chirality thickness views backs surroundings sensors surface realistic realistic-right realistic-frontal, each with optional suffixes +upright, +widest, +capMM, +endsN, +csN, +wrist, +reach, +noreach)" >&2; exit 2 ;;
  esac
  args+=("${extra[@]}")
}
mkdir -p runs/ablation
for row in $rows; do
  row_args "$row"
  for seed in $seeds; do
    run=runs/ablation/$row-s$seed
    if [ ! -f "$run/model.safetensors" ]; then
      "$bin" train --preset cpu --steps "$steps" --seed "$seed" "${args[@]}" --out "$run" >"$run.log" 2>&1
    fi
    scripts/score-distributions.sh "$run" "out/score/ablation/$row-s$seed" >"$run.score"
    echo "$row seed $seed: $(tr '\n' ' ' <"$run.score")"
  done
done
