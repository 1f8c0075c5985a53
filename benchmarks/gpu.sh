#!/usr/bin/env bash
# Frame times on a lent accelerator, in one short call (under 5 minutes), e.g. through the device tool:
#   bash benchmarks/gpu.sh            # on the GPU machine (Python 3.12, JAX with CUDA, no network)
#   bash benchmarks/gpu.sh --dry      # here, on the CPU, at a tiny size
# The GPU image has jax, equinox, jaxtyping and numpy; the render path needs nothing else (colour-science,
# OpenEXR, jaxopt and emcee stay out of it), so the project runs from the source tree without installing.
# Results go to $OUT (the device tool's output folder) or benchmarks/results/.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] && [ "${1:-}" = "--dry" ] && PY=.venv/bin/python
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
if [ "${1:-}" = "--dry" ]; then OUT_DIR=${OUT:-out/gpu_dry}; else OUT_DIR=${OUT:-benchmarks/results}; fi
"$PY" -c "import jax; print('devices:', jax.devices())"
timeout 280 "$PY" benchmarks/gpu_frames.py --out "$OUT_DIR" "$@"
