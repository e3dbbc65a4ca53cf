# Sourced by scripts/live-load.sh and scripts/live-soak.sh (from the repository root): builds
# the page-client example (`$viewers`), writes the scene sequence both replay (`$seq/test`: a
# hand moving in front of a body and a wall, an object nearer the camera, 300 frames; kept
# between runs, scripts/render-once.sh) and picks a port on 127.0.0.1 (`$port`). `$bin` is the handtree binary.
bin=${HANDTREE:-target/release/handtree}
cargo build --release -q -p handtree-live --example viewers
viewers=target/release/examples/viewers
seq=out/load-seq
source scripts/render-once.sh
render_once "$seq" --sequence --scene realistic --set scene.body=1 --set scene.object=1 \
  --set scene.object_in_front=1 --set scene.second_hand=0 --count 0 --test 300 --seed 5
port=$((20000 + RANDOM % 20000))
