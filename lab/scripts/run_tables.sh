#!/usr/bin/env bash
# The 300-episode evaluation tables quoted in the issues' closing notes; one JSON per setting under
# lab/results/tables/ (a setting already there is skipped, and `evaluate` resumes a setting from its finished
# batches, so an interrupted run continues where it stopped).  Several runners may share the work: each
# setting is claimed with a lock directory, so two runners never evaluate the same one.
#   lab/scripts/run_tables.sh [scripted|shield|policy|precision12|precision36]...   (default: all, in this order)
set -euo pipefail
cd "$(dirname "$0")/../.."
E=${EPISODES:-300}
mkdir -p lab/results/tables
LOCKS=${TMPDIR:-/tmp}/corridor-safe-tables
mkdir -p "$LOCKS"
run() {  # name controller shield-flag path uavs
  local out="lab/results/tables/$1_$3_$4_$5.json" lock="$LOCKS/$1_$3_$4_$5.lock"
  [ -f "$out" ] && return 0
  mkdir "$lock" 2>/dev/null || { echo "skipping $out: another runner holds $lock" >&2; return 0; }
  local rc=0
  corridor-safe evaluate --controller "$2" "--$3" --path "$4" --uavs "$5" --episodes "$E" --seed 0 --json "$out" || rc=$?
  rmdir "$lock"
  return $rc
}
sections=${*:-scripted shield policy precision12 precision36}
for section in $sections; do case $section in
  scripted)   # the scripted controller without the shield, every UAV count
    for p in cttcttc cttcttcttc; do for n in 6 12 24 36; do run scripted scripted no-shield "$p" "$n"; done; done ;;
  shield)     # the shield's closed-loop table: three controllers, 12 and 36 UAVs
    for n in 12 36; do for c in scripted full-thrust random; do for p in cttcttc cttcttcttc; do
      run "$c" "$c" shield "$p" "$n"
    done; done; done ;;
  policy)     # the shipped policy (int8, one call per UAV as on board) without the shield, every UAV count
    for p in cttcttc cttcttcttc; do for n in 6 12 24 36; do run default-int8 default no-shield "$p" "$n"; done; done ;;
  precision12|precision36)  # int8 vs fp32 on the same seeded episodes, with and without the shield
    n=${section#precision}
    for p in cttcttc cttcttcttc; do for s in no-shield shield; do
      run default-int8 default "$s" "$p" "$n"
      run default-fp32 corridor_safe/assets/htransrl_t.fp32.onnx "$s" "$p" "$n"
    done; done ;;
  *) echo "unknown section $section" >&2; exit 2 ;;
esac; done
