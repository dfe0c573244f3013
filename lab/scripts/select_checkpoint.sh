#!/usr/bin/env bash
# Pick the checkpoint to ship from a run's kept snapshots (RUN/snapshots/iter_N.pt) on validation episodes
# that the test tables never use: seed 777, 12 UAVs, 100 episodes on each evaluation path, no shield.
# Each snapshot is exported to fp32 ONNX and flown by `corridor-safe evaluate`; one JSON line per
# snapshot goes to RUN/selected/validation.jsonl (a snapshot already there is skipped, so an interrupted
# run resumes), and the one with the best mean arrival over both paths is copied to RUN/selected/checkpoint.pt.
#   lab/scripts/select_checkpoint.sh RUN [EPISODES]
set -euo pipefail
run=$1; episodes=${2:-100}
sel="$run/selected"; mkdir -p "$sel"; touch "$sel/validation.jsonl"
work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
for ckpt in $(ls "$run"/snapshots/iter_*.pt | sort -t_ -k2 -n); do
  it=$(basename "$ckpt" .pt); it=${it#iter_}
  grep -q "\"iteration\": $it," "$sel/validation.jsonl" && continue
  corridor-safe export --checkpoint "$ckpt" --out "$work/actor.onnx" --parity-observations 50 >/dev/null
  corridor-safe evaluate --controller "$work/actor.onnx" --path cttcttc,cttcttcttc --uavs 12 \
    --episodes "$episodes" --seed 777 --no-shield --json "$work/val.json" >/dev/null
  python3 - "$it" "$episodes" "$work/val.json" >>"$sel/validation.jsonl" <<'PY'
import json, sys
it, episodes, table = int(sys.argv[1]), int(sys.argv[2]), json.load(open(sys.argv[3]))
arrival = {r["path"]: r["arrival_rate"] for r in table["results"]}
print(json.dumps({"iteration": it, "validation_seed": 777, "episodes_per_path": episodes, "uavs": 12,
                  "arrival": arrival}))
PY
  rm -f "$work/val.json"; rm -rf "$work/val.json.batches"
done
best=$(python3 - "$sel/validation.jsonl" <<'PY'
import json, sys
rows = [json.loads(line) for line in open(sys.argv[1]) if line.strip()]
best = max(rows, key=lambda r: (sum(r["arrival"].values()) / len(r["arrival"]), r["iteration"]))
print(best["iteration"])
PY
)
cp "$run/snapshots/iter_$best.pt" "$sel/checkpoint.pt"
echo "selected iteration $best of $(wc -l <"$sel/validation.jsonl") validated snapshots"
