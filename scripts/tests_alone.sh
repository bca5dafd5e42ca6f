#!/usr/bin/env bash
# Test files (or -k selections) run on their own, each in one process without test workers, as a developer
# runs one: the shared fixtures must build what each needs (the study, the trained study, the cluster).
#   scripts/tests_alone.sh                       the files that lean most on the shared fixtures
#   scripts/tests_alone.sh tests/unit/test_x.py  those named ("-k slurm" runs a selection)
set -uo pipefail
cd "$(dirname "$0")/.."
if [ $# -eq 0 ]; then
  set -- "-k slurm" tests/integration/test_predict.py tests/integration/test_bad_artifacts.py tests/e2e/test_snakemake.py
fi
failed=()
for sel in "$@"; do
  echo "== pytest $sel"
  # shellcheck disable=SC2086  (a "-k expr" selection is two words)
  if ! .venv/bin/python -m pytest -q -p no:cacheprovider $sel; then failed+=("$sel"); fi
done
if [ ${#failed[@]} -gt 0 ]; then
  echo "failed on their own: ${failed[*]}"
  exit 1
fi
echo "all passed on their own"
