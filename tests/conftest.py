"""Fixtures shared by test modules."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def exported(tmp_path_factory):
    """A smoke-trained model (one iteration), exported and dynamically quantized: (trained actor, fp32
    file, int8 file, export metadata, quantization summary).  Tests copy the files before changing them."""
    from corridor_safe.export.exporter import export_onnx, load_trained
    from corridor_safe.export.quantize import quantize_model
    from corridor_safe.train import trainer
    from corridor_safe.train.config import load_config

    run = tmp_path_factory.mktemp("run")
    trainer.run_training(replace(load_config(REPO / "configs" / "smoke.toml"), total_iterations=1), run)
    trained = load_trained(run)
    fp32 = run / "actor.onnx"
    metadata = export_onnx(trained, fp32)
    int8 = run / "actor.int8.onnx"
    summary = quantize_model(fp32, int8, "dynamic")
    return trained, fp32, int8, metadata, summary
