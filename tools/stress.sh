#!/usr/bin/env bash
# Run the DDS and HIL tests (every test marked `ros`) N times with pytest -n 2 and
# print the pass count.  Usage: bash tools/stress.sh N [pytest args...]
# A run passes when pytest exits 0; the log of every failed run is kept.
set -uo pipefail
cd "$(dirname "$0")/.."
n=${1:?usage: bash tools/stress.sh N [pytest args...]}
shift
bash tools/setup.sh >/dev/null 2>&1 || { echo "stress: tools/setup.sh failed"; exit 1; }
export HOME=${HOME:-/tmp}
export PATH="$PWD/.venv/bin:$PATH"
logs=$(mktemp -d -t merlin-stress-XXXX)
pass=0
for i in $(seq 1 "$n"); do
    start=$(date +%s)
    if .venv/bin/python -m pytest -n 2 -p no:cacheprovider -q -m ros "$@" >"$logs/run$i.log" 2>&1; then
        pass=$((pass + 1))
        result=passed
    else
        result="FAILED (log kept: $logs/run$i.log)"
    fi
    echo "run $i/$n: $result in $(( $(date +%s) - start )) s: $(tail -n 1 "$logs/run$i.log")"
    [ "$result" = passed ] && rm "$logs/run$i.log"
done
echo "stress: $pass of $n runs passed (pytest -n 2 -m ros)"
[ "$pass" -eq "$n" ]
