#!/usr/bin/env bash
# The lever ablations of the training issue: the default recipe and one-lever-off variants
# (configs/ablations/*.toml), each trained under the same wall-clock budget (max_seconds) into
# lab/runs/ablations/<name>/, then `corridor-safe report` (steps and time to each zeta, PNG + JSON) per run.
# Run them on one machine in one go so the budget means the same for all; a run already there resumes
# (--resume), a finished one is skipped.  Two runners can share a 2-core machine: each run is claimed
# with a lock directory.
#   lab/scripts/run_ablations.sh [NAME ...]        (default: baseline no-shaping no-bc paper-width no-bucketing)
set -euo pipefail
cd "$(dirname "$0")/../.."
LOCKS=${TMPDIR:-/tmp}/corridor-safe-ablations
mkdir -p "$LOCKS"
for name in ${*:-baseline no-shaping no-bc paper-width no-bucketing}; do
  out="lab/runs/ablations/$name"
  [ -f "$out/training_report.json" ] && continue
  mkdir "$LOCKS/$name.lock" 2>/dev/null || { echo "skipping $name: another runner holds it" >&2; continue; }
  if [ -f "$out/checkpoint.pt" ]; then args=(--resume "$out"); else args=(--config "configs/ablations/$name.toml" --out "$out"); fi
  summary=$(corridor-safe train "${args[@]}") || { rmdir "$LOCKS/$name.lock"; exit 1; }
  echo "$summary"
  rmdir "$LOCKS/$name.lock"
  # Ctrl-C/SIGTERM saved a checkpoint: stop here; rerunning this script resumes the run.
  if grep -q '"interrupted": true' <<<"$summary"; then exit 130; fi
  corridor-safe report --run "$out" --out "$out"
done
