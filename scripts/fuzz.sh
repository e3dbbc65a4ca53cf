#!/usr/bin/env bash
# Runs the fuzz targets of fuzz/ (cargo-fuzz, libFuzzer) over handtree's parsers, each for a
# stated number of executions, starting from and adding to the corpus in fuzz/corpus/<target>,
# then minimises that corpus (cargo fuzz cmin). A crash, a hang (over 10 s on one input) or an
# allocation over 2 GiB stops the target with its input in fuzz/artifacts/<target>/ and makes
# the script exit non-zero. The corpus is replayed in CI by crates/handtree-fuzz/tests/corpus.rs.
#
#   scripts/fuzz.sh [RUNS] [TARGET...]    # default 200000 runs of every target
#
# MAX_SECONDS (default 600) bounds each target's time; the runs done are reported.
#
# Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). Writes, per target,
# a line "target runs crashes seconds" to fuzz/last-run.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-200000}
MAX_SECONDS=${MAX_SECONDS:-600}
shift || true
TARGETS=("$@")
if [[ ${#TARGETS[@]} -eq 0 ]]; then
  mapfile -t TARGETS < <(sed -n 's/^name = "\(.*\)"$/\1/p' fuzz/Cargo.toml | grep -v '^handtree-fuzz-targets$')
fi
# The targets link libtorch (the run configuration's parser lives in the model crate).
LIBTORCH_LIB=$(readlink -f .venv/libtorch/lib)
export RUSTFLAGS="${RUSTFLAGS:+$RUSTFLAGS }-C link-arg=-Wl,-rpath,$LIBTORCH_LIB"
: > fuzz/last-run.txt
status=0
for t in "${TARGETS[@]}"; do
  mkdir -p "fuzz/corpus/$t"
  start=$(date +%s)
  if cargo +nightly fuzz run --sanitizer none "$t" "fuzz/corpus/$t" -- \
      -runs="$RUNS" -max_total_time="$MAX_SECONDS" -timeout=10 -rss_limit_mb=2048 -max_len=1048576 -print_final_stats=1 \
      > "fuzz/$t.log" 2>&1; then
    crashes=0
  else
    crashes=1
    status=1
    echo "$t: FAILED (see fuzz/$t.log and fuzz/artifacts/$t/)"
  fi
  secs=$(( $(date +%s) - start ))
  done_runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "fuzz/$t.log" | tail -1)
  echo "$t ${done_runs:-?} $crashes $secs" | tee -a fuzz/last-run.txt
  # Keep the smallest corpus that covers what this one covers.
  cargo +nightly fuzz cmin --sanitizer none "$t" "fuzz/corpus/$t" > "fuzz/$t.cmin.log" 2>&1 || true
done
exit $status
