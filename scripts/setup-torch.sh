#!/usr/bin/env bash
# Installs the libtorch that handtree's model crate links against: PyPI's torch==2.13.0 in the
# project's own virtual environment (.venv), and a stable link .venv/libtorch to it (named by
# .cargo/config.toml). Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."
TORCH_VERSION=2.13.0
# ONNX Runtime's CPU provider for inference (loaded at run time by the binary; optional: without
# it inference runs on libtorch).
ORT_VERSION=1.32.0
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
if ! .venv/bin/python -c "import torch, sys; sys.exit(0 if torch.__version__.split('+')[0] == '$TORCH_VERSION' else 1)" 2>/dev/null; then
  .venv/bin/pip install --quiet --progress-bar off "torch==$TORCH_VERSION"
fi
if ! .venv/bin/python -c "import onnxruntime, sys; sys.exit(0 if onnxruntime.__version__ == '$ORT_VERSION' else 1)" 2>/dev/null; then
  .venv/bin/pip install --quiet --progress-bar off "onnxruntime==$ORT_VERSION" \
    || echo "warning: onnxruntime==$ORT_VERSION not installed: inference will run on libtorch"
fi
# numpy and Pillow for the PyTorch whole-pipeline reference of `handtree bench`
# (scripts/reference_pipeline.py); nothing else needs them.
if ! .venv/bin/python -c "import numpy, PIL" 2>/dev/null; then
  .venv/bin/pip install --quiet --progress-bar off "numpy==2.2.6" "pillow==11.3.0" \
    || echo "warning: numpy/Pillow not installed: handtree bench will skip the PyTorch pipeline reference"
fi
# Headers for data-parallel training (crates/handtree-c10d); the symbols are libtorch's own.
# Gloo's (ProcessGroupGloo.hpp includes them, the wheel lacks them): Debian's libgloo-dev,
# downloaded and unpacked into .venv/gloo, nothing installed system-wide.
mkdir -p .venv/gloo
if [ ! -f .venv/gloo/include/gloo/context.h ] && [ ! -f /usr/include/gloo/context.h ]; then
  tmp=$(mktemp -d)
  if (cd "$tmp" && apt-get download libgloo-dev >/dev/null 2>&1) \
      && dpkg-deb -x "$tmp"/libgloo-dev_*.deb "$tmp/x"; then
    rm -rf .venv/gloo/include && mv "$tmp/x/usr/include" .venv/gloo/include
  else
    echo "warning: gloo headers (Debian's libgloo-dev) not found: training runs in one process only"
  fi
  rm -rf "$tmp"
fi
# For NCCL on CUDA: the CUDA CRT and CCCL headers of the wheel's CUDA 13.0 (the runtime and NCCL
# headers come with torch's own dependencies).
if ! .venv/bin/python -c "import importlib.metadata as m; m.version('nvidia-cuda-crt'); m.version('nvidia-cuda-cccl')" 2>/dev/null; then
  .venv/bin/pip install --quiet --progress-bar off "nvidia-cuda-crt==13.0.*" "nvidia-cuda-cccl==13.0.*" \
    || echo "warning: CUDA header wheels not installed: no NCCL data parallelism on GPUs"
fi
TORCH_DIR=$(.venv/bin/python -c "import torch, pathlib; print(pathlib.Path(torch.__file__).parent)")
ln -sfn "$TORCH_DIR" .venv/libtorch
test -f .venv/libtorch/lib/libtorch_cpu.so
ls .venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* >/dev/null 2>&1 \
  && echo "ONNX Runtime $ORT_VERSION ready in .venv"
echo "libtorch $TORCH_VERSION ready at .venv/libtorch -> $TORCH_DIR"
