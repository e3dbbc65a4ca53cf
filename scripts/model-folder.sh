# Sourced (from the repository root) by the scripts that assemble a model folder
# (train-shipped-model.sh, retrain-shipped-centre.sh, retrain-shipped-pose.sh,
# assemble-shipped-model.sh). `$HANDTREE` is the handtree binary.
#
# `rescore_report TMP OUT DEST`: scores the held-out set of the folder being assembled in TMP as
# the shipped engine runs it (`eval --model TMP --engine onnxruntime-int8`, its report in OUT)
# and keeps the four files the folder holds in TMP/report, the model named by DEST, where it
# will be (the report names the folder it scored).
rescore_report() {
  local tmp=$1 report=$2 dest=$3 f
  rm -rf "$report"
  "$HANDTREE" eval --model "$tmp" --engine onnxruntime-int8 --out "$report" >/dev/null
  mkdir -p "$tmp/report"
  for f in evaluation.json table.txt real_nyu.json centres.json; do
    cp "$report/$f" "$tmp/report/"
  done
  python3 - "$tmp/report/evaluation.json" "$tmp" "$dest" <<'PY'
import json, sys
path, tmp, dest = sys.argv[1:]
text = open(path).read()
named = json.dumps(tmp)
assert text.count(named) == 1, f"{path}: the scored folder {tmp} is not named once"
open(path, "w").write(text.replace(named, json.dumps(dest)))
PY
}
# `put_in_place TMP DEST`: writes TMP's SHA256SUMS (checked before every use of the folder;
# `sha256sum -c SHA256SUMS` too) and moves TMP to DEST, in place of what was there.
put_in_place() {
  local tmp=$1 dest=$2
  (cd "$tmp" && find . -type f ! -name SHA256SUMS -printf '%P\n' | sort | xargs sha256sum > SHA256SUMS)
  rm -rf "$dest"
  mv "$tmp" "$dest"
  du -sh "$dest"
}
# `with_test_time_ends SRC DEST`: writes the run configuration SRC to DEST with the folder's
# test-time choice among the places within the blobs (`ends = 2` under `[centre.score]`; leg 5 of
# docs/model.md): the runs train their hand score on blob centres alone (ends = 0, left out of
# their files).
with_test_time_ends() {
  python3 - "$1" "$2" <<'PY'
import sys
text = open(sys.argv[1]).read()
at = text.index("[centre.score]\n") + len("[centre.score]\n")
assert "\nends = " not in text[at:text.index("[centre.fine]")], "the run's config names ends"
text = text[:at] + text[at:].replace("candidates = 4\n", "candidates = 4\nends = 2\n", 1)
open(sys.argv[2], "w").write(text)
PY
}
