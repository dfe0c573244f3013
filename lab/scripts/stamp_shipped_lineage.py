"""Give the shipped ONNX files (exported before exports wrote ``lineage``) their lineage metadata entry.

    python lab/scripts/stamp_shipped_lineage.py

The shipped weights are iteration 80 of lab/runs/finetune-dense (weights SHA-256 43e542e5..., as the files'
``weights_sha256`` says), warm-started from iteration 280 of lab/runs/no-bc-finetune; both checkpoints were
removed from the tree when the lab moved out of the package and are in git history at 9d1e632.  Only
metadata changes (the graph and weights are untouched; ``save_model`` adds the content digest), and the
manifest's SHA-256 and byte counts follow the new files.
"""

import json
from pathlib import Path

import onnx

from corridor_safe.core.io import write_json_atomic
from corridor_safe.export.exporter import save_model
from corridor_safe.runtime.onnx_actor import file_sha256
from corridor_safe.runtime.shipped import ASSETS_DIR, MANIFEST

LINEAGE = [
    {
        "run": "lab/runs/finetune-dense",
        "checkpoint": "training/finetune-dense/checkpoint.pt (git 9d1e632)",
        "iteration": 80,
        "config_sha256": "7dd05fe43d9037c688bb0d732006b727f0a1b36af8d853e4edfdbd7662e68147",
    },
    {
        "run": "lab/runs/no-bc-finetune",
        "checkpoint": "training/no-bc-finetune/selected/checkpoint.pt (git 9d1e632)",
        "iteration": 280,
        "config_sha256": "229c5d8823e028376cd8540d44a3e8880092bf9f72818a7fa0a40ae507befcda",
    },
]


def main() -> None:
    manifest_path = ASSETS_DIR / MANIFEST
    manifest = json.loads(manifest_path.read_text())
    for entry in manifest["models"].values():
        path = ASSETS_DIR / entry["file"]
        proto = onnx.load(str(path))
        kept = [(e.key, e.value) for e in proto.metadata_props if e.key != "lineage"]
        del proto.metadata_props[:]
        for key, value in kept + [("lineage", json.dumps(LINEAGE))]:
            item = proto.metadata_props.add()
            item.key, item.value = key, value
        save_model(proto, path)
        entry["sha256"], entry["bytes"] = file_sha256(path), Path(path).stat().st_size
    manifest["metadata"]["lineage"] = json.dumps(LINEAGE)
    write_json_atomic(manifest_path, manifest)


if __name__ == "__main__":
    main()
