#!/usr/bin/env bash
# A soak of the live server (issue 27): one `handtree live` session replays a synthetic scene
# sequence in a loop at 30 frames/s for MINUTES, watched by VIEWERS page clients on 127.0.0.1.
# The session's resident memory is read every minute; at the end it prints the RSS at minute 1
# and at the last minute (and the growth), and the longest gap between two frames, as the
# session handed them over and as the viewers received them.
#
#   scripts/live-soak.sh [MINUTES] [VIEWERS] [MODEL]     (default 20 minutes, 4 viewers)
set -euo pipefail
cd "$(dirname "$0")/.."
minutes=${1:-20}
clients=${2:-4}
model=${3:-models/handtree-synth-v1}
source scripts/live-fixture.sh
log=$(mktemp)
"$bin" live --model "$model" --source "$seq/test" --loop --fps 30 --port "$port" >"$log" 2>&1 &
pid=$!
trap 'kill -INT $pid 2>/dev/null || true' EXIT
"$viewers" "127.0.0.1:$port" "$clients" $((minutes * 60)) >"$log.viewers" &
viewers_pid=$!
rss=()
for m in $(seq 1 "$minutes"); do
  sleep 60
  rss+=("$(awk '/^VmRSS/ {print $2}' /proc/$pid/status)")
  echo "minute $m: RSS ${rss[-1]} kB"
done
wait "$viewers_pid"
kill -INT "$pid"
wait "$pid"
trap - EXIT
first=${rss[0]}
last=${rss[-1]}
echo "RSS minute 1: $first kB, minute $minutes: $last kB, growth $(awk -v a="$first" -v b="$last" 'BEGIN {printf "%.2f", 100 * (b - a) / a}') %"
echo "session: $(grep -E '^[0-9]+ frames in' "$log")"
echo "viewers: $(cat "$log.viewers")"
rm -f "$log" "$log.viewers"
