#!/usr/bin/env bash
# The test command of the README: set up (idempotent), then run every test.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh >/dev/null
export HOME=${HOME:-/tmp}
export PATH="$PWD/.venv/bin:$PATH"   # colcon and the merlin executables
exec .venv/bin/python -m pytest -n 2 -p no:cacheprovider --durations=30 "$@"
