#!/usr/bin/env bash
# Writes a copy of a model folder with one test-time setting of its `[model]` table set (a
# setting read only at inference, such as `recentre` or `turns_deg`: the networks are not
# touched), its `report/` re-scored as the shipped engine runs it and its SHA256SUMS rebuilt
# (scripts/model-folder.sh). Leg 13 of docs/model.md (the turns) was set by it.
#
#   scripts/set-test-time.sh SRC DEST 'KEY = VALUE'
#   scripts/set-test-time.sh models/handtree-synth-v1 out/synth-v1-turns 'turns_deg = [-20.0, -10.0, 10.0, 20.0]'
#
# DEST may be SRC itself (the folder replaced once the copy is whole).
set -euo pipefail
cd "$(dirname "$0")/.."
src=${1:?usage: scripts/set-test-time.sh SRC DEST 'KEY = VALUE'}
dest=${2:?usage: scripts/set-test-time.sh SRC DEST 'KEY = VALUE'}
setting=${3:?usage: scripts/set-test-time.sh SRC DEST 'KEY = VALUE'}
HANDTREE=${HANDTREE:-target/release/handtree}
source scripts/model-folder.sh

mkdir -p "$(dirname "$dest")"
tmp=$(mktemp -d "${dest%/}.tmpXXXXXX")
chmod 755 "$tmp"
cp -r "$src"/. "$tmp"/
rm -f "$tmp/SHA256SUMS"
python3 - "$tmp/config.toml" "$setting" <<'PY'
import re, sys
path, setting = sys.argv[1:]
key = setting.split("=", 1)[0].strip()
assert re.fullmatch(r"[a-z_]+", key), f"not a key: {key!r}"
text = open(path).read()
start = text.index("[model]\n") + len("[model]\n")
end = text.find("\n[", start)
end = len(text) if end < 0 else end + 1
table = [l for l in text[start:end].splitlines(keepends=True) if not re.match(rf"{key}\s*=", l)]
# The key after the table's plain keys (before any sub-table or array of tables).
at = next((i for i, l in enumerate(table) if l.startswith("[")), len(table))
while at > 0 and table[at - 1].strip() == "":
    at -= 1
table.insert(at, setting.strip() + "\n")
open(path, "w").write(text[:start] + "".join(table) + text[end:])
PY
# The folder must still load: `handtree eval` refuses a setting out of range by name.
rescore_report "$tmp" out/set-test-time "$dest"
put_in_place "$tmp" "$dest"
