"""``corridor-safe verify``: the shipped int8 file passes every check; a flipped weight bit fails the
integrity check (exit 1, reported, not a crash); weights altered under a consistent content hash load but
fail the action error against the shipped fp32; a missing or truncated file is one line and exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import numpy_helper

from corridor_safe.cli import main
from corridor_safe.export.exporter import save_model, set_metadata
from corridor_safe.runtime.onnx_actor import CONTENT_DIGEST_KEY
from corridor_safe.runtime.scenarios import SCENARIOS
from corridor_safe.runtime.shipped import shipped_models
from corridor_safe.runtime.verify import ACTION_ERROR_BOUND, CHECKS, verify_model
from tests.test_policy_files import flip_bit, largest_weight

INT8, FP32 = (shipped_models()[p][0] for p in ("int8", "fp32"))


def stamped_copy(src: Path, dst: Path, edit=None) -> Path:
    """``src`` re-serialised to ``dst`` with a fresh content digest (``save_model``), after
    ``edit(model)``."""
    model = onnx.load(str(src))
    if edit is not None:
        edit(model)
    save_model(model, dst)
    return dst


def test_the_shipped_int8_file_passes_every_check(tmp_path, capsys):
    out = tmp_path / "verify.json"
    args = ["--episodes", "2", "--observations", "200", "--latency-calls", "200", "--json", str(out)]
    assert main(["verify", str(INT8), *args]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1] == "verify: PASS"
    report = json.loads(out.read_text())
    assert [c["name"] for c in report["checks"]] == list(CHECKS)
    assert {c["name"]: c["status"] for c in report["checks"]} == dict.fromkeys(CHECKS, "passed")
    assert report["passed"] and report["failed_checks"] == [] and report["reference"] == str(FP32)
    checks = {c["name"]: c["details"] for c in report["checks"]}
    flown = {s["name"]: s for s in checks["scenarios"]["scenarios"]}
    assert list(flown) == [s.name for s in SCENARIOS]
    known = [s for s in flown.values() if s["known_failure"]]
    assert known == []
    assert all(s["breaches"] == s["body_breaches"] == 0 for s in flown.values())
    assert [(s["path"], s["uav_flights"]) for s in checks["closed_loop"]["settings"]] == [
        ("cttcttc", 24),
        ("cttcttcttc", 24),
    ]
    assert checks["action_error"]["max"] <= ACTION_ERROR_BOUND
    assert checks["action_error"]["observations"] == 200 and report["latency"]["calls"] == 200
    assert [row["objects"] for row in report["latency"]["act"]] == [0, 6, 20]
    assert all(0 < row["p50_us"] <= row["p99_us"] for row in report["latency"]["act"])


def test_one_flipped_weight_bit_fails_the_integrity_check(tmp_path, capsys):
    weight = largest_weight(INT8)
    flipped = flip_bit(INT8, tmp_path / "flipped.onnx", INT8.read_bytes().find(weight) + len(weight) // 2)
    out = tmp_path / "verify.json"
    assert main(["verify", str(flipped), "--json", str(out)]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("integrity     FAIL    content SHA-256") and "tampered" in lines[0]
    assert lines[-1] == "verify: FAIL (1 check)"
    report = json.loads(out.read_text())
    assert report["failed_checks"] == ["integrity"]
    assert [c["status"] for c in report["checks"][1:]] == ["not_run"] * (len(CHECKS) - 1)


def test_a_file_without_its_content_digest_fails_the_integrity_check(tmp_path):
    model = onnx.load(str(INT8))
    set_metadata(model, {p.key: p.value for p in model.metadata_props if p.key != CONTENT_DIGEST_KEY})
    stripped = tmp_path / "stripped.onnx"
    stripped.write_bytes(model.SerializeToString())
    report = verify_model(stripped, latency=False)
    assert [c.name for c in report.failed] == ["integrity"]
    assert "carries no content_sha256 metadata entry" in report.checks[0].summary


def test_altered_weights_under_a_consistent_hash_fail_the_action_error_check(tmp_path):
    def negate_largest(model):
        tensor = max(model.graph.initializer, key=lambda t: len(t.raw_data))
        tensor.CopyFrom(numpy_helper.from_array(-numpy_helper.to_array(tensor), tensor.name))

    altered = stamped_copy(FP32, tmp_path / "altered.onnx", negate_largest)
    checks = ("integrity", "action_error")
    report = verify_model(altered, reference=FP32, checks=checks, latency=False, observations=200)
    integrity, error = report.checks
    assert integrity.status == "passed"  # it loads: only its outputs tell
    assert error.status == "failed" and error.details["max"] > ACTION_ERROR_BOUND
    assert not report.passed and np.isfinite(error.details["p50"])


def test_a_missing_or_truncated_file_is_one_line_and_exit_2(tmp_path, capsys):
    missing = tmp_path / "missing.onnx"
    assert main(["verify", str(missing)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [f"corridor-safe verify: error: {missing}: does not exist"]
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(INT8.read_bytes()[:1000])
    assert main(["verify", str(truncated)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.splitlines()) == 1
    assert "truncated.onnx: is not a loadable ONNX model" in captured.err
    assert main(["verify", str(INT8), "--reference", str(missing)]) == 2
    assert capsys.readouterr().err.startswith(f"corridor-safe verify: error: argument --reference: {missing}")
