#!/usr/bin/env bash
# Retrains the centre network of the shipped model (models/handtree-synth-v1) with the hand score
# (`[centre.score]`, the default of runs trained since 2026-12-20; docs/real.md), on the same
# training frames and with the same settings as its first centre network, keeps its pose
# network, and assembles the folder again: its report re-scored (`eval --model`) and its
# SHA256SUMS rebuilt.
#
#   scripts/retrain-shipped-centre.sh [RUN]     # default runs/synth-v1-centre
#
# The centre stage is `handtree train --config <the model's config with [centre.score]> --steps 1`
# (stage 1 in full, then one pose step, which is not kept). A RUN that already holds its
# centre network is not trained again.
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${1:-runs/synth-v1-centre}
MODEL=models/handtree-synth-v1
HANDTREE=${HANDTREE:-target/release/handtree}
source scripts/model-folder.sh

config=$(mktemp --suffix .toml)
trap 'rm -f "$config"' EXIT
python3 - "$MODEL/config.toml" "$config" <<'PY'
import sys
text = open(sys.argv[1]).read()
if "[centre.score]" not in text:
    score = "[centre.score]\ncandidates = 4\nhand_mm = 100.0\nnot_hand_mm = 150.0\nweight = 0.1\n\n"
    at = text.index("[centre.fine]")
    text = text[:at] + score + text[at:]
open(sys.argv[2], "w").write(text)
PY
if [[ ! -f "$RUN/centre.safetensors" ]]; then
  "$HANDTREE" train --config "$config" --steps 1 --out "$RUN"
fi

tmp=$(mktemp -d "${MODEL}.tmpXXXXXX")
chmod 755 "$tmp"
cp -r "$MODEL"/. "$tmp"/
rm -f "$tmp/SHA256SUMS"
cp "$RUN/centre.safetensors" "$RUN/centre.json" "$tmp"/
cp "$config" "$tmp/config.toml"
# The report of the folder's held-out set with the new centres (the shipped engine, int8): the
# four files the folder keeps.
rescore_report "$tmp" out/retrain-shipped-centre "$MODEL"
put_in_place "$tmp" "$MODEL"
