"""Tamper-evident policy files: ``export`` and ``quantize`` write a content digest into the ONNX metadata
and ``OnnxActor`` / ``SafePolicy.load`` refuse a file that disagrees with it (one flipped weight bit, weights
edited and re-serialised, the entry stripped); the shipped files, which predate the entry, load only
against the manifest's file SHA-256."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from corridor_safe.core.errors import PolicyFileError
from corridor_safe.export.exporter import set_metadata
from corridor_safe.runtime.onnx_actor import CONTENT_DIGEST_KEY, OnnxActor, content_sha256
from corridor_safe.runtime.policy import SafePolicy
from corridor_safe.runtime.shipped import ASSETS_DIR, shipped_models

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def files(exported):
    """The exported fp32 file and its int8 quantization (conftest's smoke export)."""
    return {"fp32": exported[1], "int8": exported[2]}


def largest_weight(path: Path) -> bytes:
    model = onnx.load(str(path))
    return max((t.raw_data for t in model.graph.initializer), key=len)


def flip_bit(src: Path, dst: Path, at: int, bit: int = 0) -> Path:
    data = bytearray(src.read_bytes())
    data[at] ^= 1 << bit
    dst.write_bytes(bytes(data))
    return dst


@pytest.mark.parametrize("precision", ["fp32", "int8"])
def test_exported_and_quantized_files_carry_a_digest_that_verifies(files, precision):
    data = files[precision].read_bytes()
    recorded, computed = content_sha256(data)
    assert recorded == computed and len(computed) == 64
    meta = {p.key: p.value for p in onnx.load(str(files[precision])).metadata_props}
    assert meta[CONTENT_DIGEST_KEY] == recorded and meta["precision"].startswith(precision)
    assert OnnxActor(files[precision]).metadata[CONTENT_DIGEST_KEY] == recorded


@pytest.mark.parametrize("precision", ["fp32", "int8"])
@pytest.mark.parametrize("bit", [0, 7])
def test_one_flipped_weight_bit_is_refused(files, precision, bit, tmp_path):
    src = files[precision]
    weight = largest_weight(src)
    at = src.read_bytes().find(weight) + len(weight) // 2
    flipped = flip_bit(src, tmp_path / "flipped.onnx", at, bit)
    assert onnx.load(str(flipped)) is not None  # still a well-formed model: only the digest tells
    with pytest.raises(
        PolicyFileError, match=r"flipped.onnx: content SHA-256 .* differs from its content_sha256"
    ):
        OnnxActor(flipped)
    with pytest.raises(PolicyFileError, match="tampered"):
        SafePolicy.load(flipped)


def test_weights_edited_and_reserialised_are_refused(files, tmp_path):
    model = onnx.load(str(files["fp32"]))
    tensor = max(model.graph.initializer, key=lambda t: len(t.raw_data))
    values = numpy_helper.to_array(tensor).copy()
    values.reshape(-1)[0] += 0.5
    tensor.CopyFrom(numpy_helper.from_array(values, tensor.name))
    edited = tmp_path / "edited.onnx"
    edited.write_bytes(model.SerializeToString())  # the old digest entry kept
    with pytest.raises(PolicyFileError, match="content SHA-256"):
        OnnxActor(edited)


def test_a_file_without_the_digest_loads_only_against_an_expected_sha256(files, tmp_path):
    model = onnx.load(str(files["fp32"]))
    kept = {p.key: p.value for p in model.metadata_props if p.key != CONTENT_DIGEST_KEY}
    set_metadata(model, kept)
    stripped = tmp_path / "stripped.onnx"
    stripped.write_bytes(model.SerializeToString())
    with pytest.raises(PolicyFileError, match="carries no content_sha256 metadata entry"):
        SafePolicy.load(stripped)
    digest = hashlib.sha256(stripped.read_bytes()).hexdigest()
    assert SafePolicy.load(stripped, expected_sha256=digest).actor.metadata["precision"] == "fp32"
    with pytest.raises(PolicyFileError, match="SHA-256 .* differs from the expected"):
        SafePolicy.load(files["fp32"], expected_sha256=digest)


def test_shipped_files_verify_against_the_manifest_and_a_flipped_copy_does_not(tmp_path):
    manifest = json.loads((ASSETS_DIR / "policy.json").read_text())
    for label, (path, digest) in shipped_models().items():
        assert digest == manifest["models"][label]["sha256"]
        assert OnnxActor(path, expected_sha256=digest, warmup=1).precision.startswith(label)
        weight = largest_weight(path)
        copy = shutil.copy(path, tmp_path / path.name)
        flipped = flip_bit(
            Path(copy), tmp_path / f"flipped-{path.name}", path.read_bytes().find(weight) + 100
        )
        with pytest.raises(PolicyFileError, match="differs from the expected"):
            SafePolicy.load(flipped, expected_sha256=digest)
        with pytest.raises(PolicyFileError, match="differs from its content_sha256 entry"):  # its own digest
            SafePolicy.load(flipped)


def test_a_file_that_is_not_protobuf_is_refused_before_onnxruntime(tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(PolicyFileError, match="junk.onnx: is not a loadable ONNX model"):
        OnnxActor(junk)


def test_shipped_files_carry_their_lineage_back_to_the_warm_start():
    for path, _ in shipped_models().values():
        metadata = OnnxActor(path, warmup=1).metadata
        lineage = json.loads(metadata["lineage"])
        assert lineage[0]["config_sha256"] == metadata["config_sha256"]
        assert lineage[0]["iteration"] == int(metadata["training_iteration"])
        assert (
            metadata["warm_start"]
            == f"{lineage[1]['checkpoint'].split(' ')[0]} (iteration {lineage[1]['iteration']})"
        )
