#!/usr/bin/env bash
# The live server under load (issue 27): one `handtree live` session replays a synthetic scene
# sequence in a loop, first watched by one page client, then by COUNT at once; each phase runs
# SECONDS and ends with Ctrl-C, and the session's own frames/s (its summary line) are compared.
# Run once at full speed (--fps 0: the rate the path sustains, the hard case) and once at a
# camera's 30 frames/s. Only 127.0.0.1 is used.
#
#   scripts/live-load.sh [COUNT] [SECONDS] [MODEL]
set -euo pipefail
cd "$(dirname "$0")/.."
count=${1:-32}
seconds=${2:-20}
model=${3:-models/handtree-synth-v1}
source scripts/live-fixture.sh
phase() { # fps clients -> prints the session's summary line and the viewers' line
  local fps=$1 clients=$2 log
  log=$(mktemp)
  "$bin" live --model "$model" --source "$seq/test" --loop --fps "$fps" --port "$port" >"$log" 2>&1 &
  local pid=$!
  local seen
  seen=$("$viewers" "127.0.0.1:$port" "$clients" "$seconds")
  kill -INT "$pid"
  wait "$pid"
  local session
  session=$(grep -E "^[0-9]+ frames in" "$log")
  rm -f "$log"
  echo "fps ${fps} clients ${clients}: session: ${session}"
  echo "fps ${fps} clients ${clients}: viewers: ${seen}"
}
for fps in ${FPS_LIST:-0 30}; do
  phase "$fps" 1
  phase "$fps" "$count"
done
