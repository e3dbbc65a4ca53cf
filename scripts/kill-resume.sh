#!/usr/bin/env bash
# kill -9 of a tiny training run at KILLS moments drawn over its length (checkpoint writes
# included), each time resumed with --resume; at the end its weights must be bit-identical to
# an uninterrupted run's. An attempt that ends before its kill does not count: attempts go on
# until KILLS kills have landed (at most 4 x KILLS attempts). The long form of the test in
# crates/handtree/tests/train.rs.
#
#   scripts/kill-resume.sh [KILLS] [STEPS]     # default 20 kills of a 400-step tiny run
#   (use 1200 steps or more for 20 kills)
set -euo pipefail
cd "$(dirname "$0")/.."
KILLS=${1:-20}
STEPS=${2:-400}
HANDTREE=${HANDTREE:-target/release/handtree}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
start=$(date +%s.%N)
"$HANDTREE" train --preset tiny --steps "$STEPS" --out "$dir/a" > /dev/null
whole=$(echo "$(date +%s.%N) - $start" | bc)
RANDOM=7
landed=0
attempts=0
while (( landed < KILLS )); do
  if [[ -f "$dir/b/model.safetensors" ]]; then
    echo "the run ended after $landed of $KILLS kills: give it more steps" >&2
    exit 1
  fi
  attempts=$((attempts + 1))
  if (( attempts > 4 * KILLS )); then
    echo "only $landed of $KILLS kills landed in $((attempts - 1)) attempts" >&2
    exit 1
  fi
  resume=(); [[ -f "$dir/b/config.toml" ]] && resume=(--resume)
  "$HANDTREE" train --preset tiny --steps "$STEPS" --out "$dir/b" "${resume[@]}" > /dev/null 2>&1 &
  pid=$!
  # Each attempt lives 2-8 % of an uninterrupted run (start-up included), so that the kills
  # spread over the run and it does not end before the last one.
  sleep "$(echo "$whole * (0.02 + 0.06 * $RANDOM / 32767)" | bc -l)"
  if kill -9 "$pid" 2>/dev/null; then landed=$((landed + 1)); fi
  wait "$pid" 2>/dev/null || true
done
resume=(); [[ -f "$dir/b/config.toml" ]] && resume=(--resume)
[[ -f "$dir/b/model.safetensors" ]] || "$HANDTREE" train --preset tiny --steps "$STEPS" --out "$dir/b" "${resume[@]}" > /dev/null
a=$(sha256sum < "$dir/a/model.safetensors"); b=$(sha256sum < "$dir/b/model.safetensors")
left=$(find "$dir/b" -name '*.tmp*' | wc -l)
echo "kills landed: $landed in $attempts attempts; weights identical: $([[ $a == "$b" ]] && echo yes || echo NO); temporary files left: $left"
[[ $a == "$b" && $left -eq 0 ]]
