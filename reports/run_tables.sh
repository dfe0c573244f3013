#!/usr/bin/env bash
# The 300-episode evaluation tables quoted in the issues' closing notes; one JSON per run under reports/.
set -euo pipefail
cd "$(dirname "$0")/.."
E=${EPISODES:-300}
corridor-safe evaluate --controller scripted --path cttcttc,cttcttcttc --uavs 6,12,24,36 --episodes "$E" \
    --seed 0 --json reports/scripted_no_shield.json
for c in scripted full-thrust random; do
  corridor-safe evaluate --controller "$c" --shield --path cttcttc,cttcttcttc --uavs 12,36 --episodes "$E" \
      --seed 0 --json "reports/${c}_shield.json"
done
