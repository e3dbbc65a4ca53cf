# Sourced (from the repository root) by the scripts that score or replay synthetic frames:
# `render_once DIR SYNTH-ARGS...` runs `$bin synth SYNTH-ARGS --out DIR` unless DIR already holds
# a render of the current scene model, so that a set is rendered once and kept between runs, and
# rendered again when the renderer's scenes change. SCENE_MODEL names that model: since
# 2026-12-24 the realistic scenes' body stands within the arm's reach (scene.reach). `$bin` is
# the handtree binary.
SCENE_MODEL=reach
render_once() {
  local dir=$1
  shift
  if [ -f "$dir/test/labels_uvd.txt" ] && [ "$(cat "$dir/scenes" 2>/dev/null)" = "$SCENE_MODEL" ]; then
    return
  fi
  rm -rf "$dir"
  "$bin" synth "$@" --out "$dir" >/dev/null
  echo "$SCENE_MODEL" >"$dir/scenes"
}
