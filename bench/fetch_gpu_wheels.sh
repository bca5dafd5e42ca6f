#!/usr/bin/env bash
# The wheels bench/gpu_check.sh installs on a GPU machine without network: hydra-core, omegaconf and
# antlr4 (and PyYAML and packaging, which timm brings anyway), at the versions constraints.txt pins: about 1.3 MiB.
#   bash bench/fetch_gpu_wheels.sh [DIR]     (default: gpu_wheels/)
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
dir="${1:-gpu_wheels}"
mkdir -p "$dir"
pins=$(grep -E '^(hydra-core|omegaconf|antlr4-python3-runtime|PyYAML|packaging)==' "$root/constraints.txt")
# antlr4 4.9.3 ships as an sdist only; pip builds its wheel here
python3 -m pip wheel -q --no-deps -w "$dir" $pins
ls -l "$dir"
