#!/usr/bin/env bash
# The 300-episode evaluation tables quoted in the issues' closing notes; one JSON per setting under
# reports/tables/ (a setting already there is skipped, so an interrupted run continues where it stopped).
set -euo pipefail
cd "$(dirname "$0")/.."
E=${EPISODES:-300}
mkdir -p reports/tables
run() {  # controller shield-flag path uavs
  local out="reports/tables/$1_$2_$3_$4.json"
  [ -f "$out" ] && return 0
  corridor-safe evaluate --controller "$1" "--$2" --path "$3" --uavs "$4" --episodes "$E" --seed 0 --json "$out"
}
for p in cttcttc cttcttcttc; do for n in 6 12 24 36; do run scripted no-shield "$p" "$n"; done; done
for n in 12 36; do for c in scripted full-thrust random; do for p in cttcttc cttcttcttc; do
  run "$c" shield "$p" "$n"
done; done; done
