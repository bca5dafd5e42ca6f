#!/usr/bin/env bash
# The GPU check in one command (bench/gpu_check.py says what it measures), for a bare GPU machine
# that has torch and timm but not hydra-core, omegaconf or antlr4:
#   bash bench/gpu_check.sh WHEELS_DIR [--out gpu_check.csv]   installs those from WHEELS_DIR, then runs
#   bash bench/gpu_check.sh --dry                               no install, no CUDA: a check of the script
# WHEELS_DIR comes from bench/fetch_gpu_wheels.sh, run where the package index is reachable.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
PY="${PYTHON:-python3}"
if [ "${1:-}" != "--dry" ]; then
  wheels="${1:?usage: bash bench/gpu_check.sh WHEELS_DIR [--out FILE] | --dry}"
  shift
  if ! "$PY" -c "import hydra, omegaconf" 2>/dev/null; then
    "$PY" -m pip install -q --no-index --find-links "$wheels" hydra-core omegaconf antlr4-python3-runtime
  fi
fi
exec "$PY" "$here/gpu_check.py" "$@"
