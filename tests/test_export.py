"""Export to ONNX, int8 quantization, the ONNX actor's checks, the shipped policy, the demo."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from corridor_safe.cli import main
from corridor_safe.core.controllers import LearnedController
from corridor_safe.core.env import CorridorEnv
from corridor_safe.core.errors import PolicyFileError
from corridor_safe.export.exporter import (
    TrainedActor,
    config_sha256,
    export_onnx,
    load_trained,
    save_model,
    set_metadata,
)
from corridor_safe.export.parity import parity_report
from corridor_safe.export.quantize import FLOAT_SCOPES, count_ops, float_weight_linears
from corridor_safe.runtime.evaluation import SafePolicyController
from corridor_safe.runtime.observation_sets import simulator_observations
from corridor_safe.runtime.onnx_actor import INPUT_NAMES, OnnxActor, file_sha256
from corridor_safe.runtime.policy import SafePolicy
from corridor_safe.runtime.shipped import ASSETS_DIR, MANIFEST
from corridor_safe.shields import STATUSES, CBFShield
from corridor_safe.train import trainer
from corridor_safe.train.config import TrainConfig, load_config
from corridor_safe.train.models import make_model

REPO = Path(__file__).resolve().parents[1]
SMOKE = load_config(REPO / "configs" / "smoke.toml")


def test_exported_graph_has_symbolic_dims_metadata_and_passes_the_checker(exported):
    trained, fp32, _, metadata, _ = exported
    model = onnx.load(str(fp32))
    onnx.checker.check_model(model, full_check=True)
    dims = {
        i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in model.graph.input
    }
    assert list(dims) == list(INPUT_NAMES)
    assert dims["self_state"] == ["batch", 6] and dims["objects"] == ["batch", "objects", 10]
    assert dims["object_valid"] == ["batch", "objects"] and dims["corridors"] == ["batch", 4, 15]
    stored = {p.key: p.value for p in model.metadata_props}
    assert stored["model_family"] == "HTransRL-T" and stored["obs_spec_version"] == "1"
    assert stored["weights_sha256"] == metadata["weights_sha256"] and len(stored["weights_sha256"]) == 64
    assert stored["training_iteration"] == "1" and stored["precision"] == "fp32"
    assert json.loads(stored["lineage"]) == [  # a cold start: the chain is the exported checkpoint alone
        {
            "run": str(trained.source.parent),
            "checkpoint": str(trained.source),
            "iteration": 1,
            "config_sha256": stored["config_sha256"],
        }
    ]
    # every encoder and decoder attention block is one onnxruntime MultiHeadAttention node
    blocks = trained.config.n_encoders + trained.config.n_decoders
    assert sum(n.op_type == "MultiHeadAttention" for n in model.graph.node) == blocks > 0
    assert stored["fused_attention"] == str(blocks)


def test_parity_with_torch_on_simulator_observations(exported):
    trained, fp32, *_ = exported
    report = parity_report(trained.model, fp32, observations=1000)
    assert report["observations"] == 1000
    assert report["class_counts"]["0-0"] > 0 and report["class_counts"]["1-1"] > 0
    assert report["class_counts"][">=9"] > 0 and report["max_objects"] >= 9
    assert report["max_abs_diff_mean"] <= 1e-5 and report["max_rel_diff_beta"] <= 1e-5


@pytest.mark.parametrize("family, attention_blocks", [("HD-F", SMOKE.hd_decoders), ("DS-T", 0), ("NNO-F", 0)])
def test_every_baseline_family_exports_with_parity(family, attention_blocks, tmp_path):
    config = replace(SMOKE, model=family)
    torch.manual_seed(0)
    model = make_model(family, config).eval()
    metadata = export_onnx(TrainedActor(model, config, tmp_path, 0, 0, 0.1, False), tmp_path / "actor.onnx")
    assert metadata["model_family"] == family and metadata["fused_attention"] == str(attention_blocks)
    report = parity_report(model, tmp_path / "actor.onnx", observations=200)
    assert report["class_counts"][">=9"] > 0 and report["max_abs_diff_mean"] <= 1e-5


def test_dynamic_int8_quantizes_every_linear_layer_but_the_token_embeddings(exported):
    _, fp32, int8, _, summary = exported
    fp32_model = onnx.load(str(fp32))
    weights = {t.name for t in fp32_model.graph.initializer}
    nodes = fp32_model.graph.node
    linears = sum(1 for n in nodes if n.op_type in ("MatMul", "Gemm") and any(i in weights for i in n.input))
    activation_matmuls = sum(
        1 for n in nodes if n.op_type == "MatMul" and not any(i in weights for i in n.input)
    )
    kept = float_weight_linears(int8)
    # corridor and object embeddings: 2 Linear layers each (embed_hidden has one hidden layer)
    assert len(kept) == 2 * len(FLOAT_SCOPES) == summary["float_linears"]
    ops = count_ops(int8)
    # every other Linear (Gemm for 2-D inputs, which pre-processing turns into MatMul + Add) is MatMulInteger
    assert linears == summary["weight_linears"] > len(kept)
    assert ops.get("MatMulInteger", 0) == linears - len(kept) == summary["MatMulInteger"]
    assert ops.get("MatMul", 0) == activation_matmuls + sum(1 for k in kept if "MatMul" in k)
    assert summary["int8_bytes"] < summary["fp32_bytes"]
    assert summary["action_error_vs_fp32"]["max"] < 0.2


def test_int8_actor_acts_inside_the_action_domain(exported):
    actor = OnnxActor(exported[2])
    assert actor.precision == "int8-dynamic"
    obs = simulator_observations(200, seed=1)
    mean = actor.action_mean_batch(obs)
    alpha, beta, _ = actor.outputs_batch(obs)
    assert (
        mean.shape == (200, 3)
        and np.all((mean >= 0) & (mean <= 1))
        and np.all(alpha >= 1)
        and np.all(beta >= 1)
    )
    fp32 = OnnxActor(exported[1]).action_mean_batch(obs)
    assert np.abs(mean - fp32).max() < 0.1  # a coarse sanity bound; closed-loop figures decide


def _rewrite(src: Path, dst: Path, edit) -> Path:
    """A copy of ``src`` edited by ``edit`` and saved by the exporter (so with a fresh content digest)."""
    model = onnx.load(str(src))
    edit(model)
    save_model(model, dst)
    return dst


def test_wrong_truncated_and_mismatched_files_are_rejected_by_name(exported, tmp_path):
    fp32 = exported[1]
    with pytest.raises(PolicyFileError, match="nothing.onnx: does not exist"):
        OnnxActor(tmp_path / "nothing.onnx")
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(fp32.read_bytes()[:5000])
    with pytest.raises(PolicyFileError, match="cut.onnx: is not a loadable ONNX model"):
        OnnxActor(cut)
    with pytest.raises(PolicyFileError, match="SHA-256"):
        OnnxActor(fp32, expected_sha256="0" * 64)

    def old_spec(m):
        meta = {p.key: p.value for p in m.metadata_props}
        set_metadata(m, dict(meta, obs_spec_version="0"))

    with pytest.raises(PolicyFileError, match="spec version 0"):
        OnnxActor(_rewrite(fp32, tmp_path / "old.onnx", old_spec))
    with pytest.raises(PolicyFileError, match="lacks the corridor_safe metadata"):
        OnnxActor(_rewrite(fp32, tmp_path / "bare.onnx", lambda m: set_metadata(m, {})))

    def rename_input(m):
        old = m.graph.input[0].name
        m.graph.input[0].name = "state"
        for node in m.graph.node:
            node.input[:] = ["state" if i == old else i for i in node.input]

    with pytest.raises(PolicyFileError, match="has inputs.*'state'"):
        OnnxActor(_rewrite(fp32, tmp_path / "renamed.onnx", rename_input))


@pytest.mark.parametrize("which", ["fp32", "int8"])
def test_learned_controller_and_safe_policy_fly_the_same_commands(exported, which):
    """On the same states, the batched evaluation path (LearnedController + filter_batch) and per-UAV
    SafePolicy.act() give the same commands up to rounding and solver tolerance, and the same shield
    statuses (how the QP optimum was reached aside; int8: one call per UAV, since dynamic quantization
    scales activations per call).  Whole episodes are not compared: rounding differences grow along a
    trajectory."""
    actor = OnnxActor(exported[1] if which == "fp32" else exported[2])
    batched = LearnedController(actor.action_mean_batch, one_at_a_time=which == "int8")
    shield = CBFShield()
    per_uav = SafePolicyController(SafePolicy(actor, CBFShield()))
    env = CorridorEnv(num_envs=2, num_uavs=6, patterns=("cttct",), static_ncfos=2, mobile_ncfos=1)
    env.reset(seed=3)
    solved = [STATUSES.index(s) for s in ("solved_closed_form", "solved_polished")]

    def same_kind(status):  # the QP optimum, however reached (closed form, OSQP, OSQP polished)
        return np.where(np.isin(status, solved), STATUSES.index("solved"), status)

    compared = 0
    for _ in range(60):
        flying = env.flying
        if not flying.any():
            break
        reference = shield.filter_batch(env.traffic(), batched(env))
        onboard = per_uav(env)
        # float32 rounding in the actor, then OSQP's own tolerance (its warm starts differ between the two)
        assert np.abs(reference.accel - onboard.accel)[flying].max() < 1e-4
        assert np.array_equal(same_kind(reference.status[flying]), same_kind(onboard.status[flying]))
        compared += int(flying.sum())
        env.step(reference.accel)
    assert compared > 300


def test_export_and_quantize_commands(exported, tmp_path, capsys):
    run = exported[0].source.parent
    out = tmp_path / "cli.onnx"
    assert main(["export", "--checkpoint", str(run), "--out", str(out), "--parity-observations", "100"]) == 0
    assert "parity with torch" in capsys.readouterr().out
    report = tmp_path / "q.json"
    assert (
        main(
            ["quantize", "--model", str(out), "--out", str(tmp_path / "cli.int8.onnx"), "--json", str(report)]
        )
        == 0
    )
    assert json.loads(report.read_text())["results"][0]["MatMulInteger"] > 0
    assert (
        OnnxActor(tmp_path / "cli.int8.onnx").metadata["reduce_range"] == "true"
    )  # 7-bit weights by default
    assert (
        main(
            ["quantize", "--model", str(out), "--out", str(tmp_path / "full.int8.onnx"), "--no-reduce-range"]
        )
        == 0
    )
    assert OnnxActor(tmp_path / "full.int8.onnx").metadata["reduce_range"] == "false"
    assert (
        main(["quantize", "--model", str(tmp_path / "cli.int8.onnx"), "--out", str(tmp_path / "x.onnx")]) == 2
    )
    assert "already quantized" in capsys.readouterr().err


# ----------------------------------------------------------------------------- the shipped policy
def test_shipped_manifest_matches_the_files():
    manifest = json.loads((ASSETS_DIR / MANIFEST).read_text())
    for label in ("int8", "fp32"):
        entry = manifest["models"][label]
        assert file_sha256(ASSETS_DIR / entry["file"]) == entry["sha256"], label
    actor = SafePolicy.default().actor
    assert actor.precision == "int8-dynamic" and actor.family == "HTransRL-T"
    assert actor.metadata["curriculum_zeta"] == "1" and actor.metadata["curriculum_finished"] == "true"
    assert (ASSETS_DIR / "training_report.png").is_file() and (ASSETS_DIR / "training_report.json").is_file()


DEFAULT_NO_TORCH = textwrap.dedent("""
    import importlib.abc, sys

    class BlockTorch(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError("torch is blocked in this test")
            return None

    sys.meta_path.insert(0, BlockTorch())
    import numpy as np
    from corridor_safe import FlightObservation, SafePolicy
    from corridor_safe.core.geometry import Route

    route = Route.generate("cttcttc", 1.0, np.random.default_rng(0))
    point, tangent = route[0].point_at(2.0)
    policy = SafePolicy.default()
    action = policy.act(FlightObservation(point, 0.5 * tangent, route, 0, point + [[0.3, 0.2, 2.0]],
                                          [[0.0, 0.0, -0.5]], [True]))
    assert np.all(np.isfinite(action.accel)) and np.linalg.norm(action.accel) <= 0.3 + 1e-9
    assert action.objects_to_model == 1 and action.inference_us > 0
    assert not [m for m in sys.modules if m == "torch" or m.startswith("torch.")]
    print("DEFAULT-NO-TORCH-OK", action.status, policy.actor.precision)
""")


def test_shipped_policy_acts_without_torch():
    proc = subprocess.run(
        [sys.executable, "-c", DEFAULT_NO_TORCH], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert "DEFAULT-NO-TORCH-OK" in proc.stdout and "int8-dynamic" in proc.stdout


def test_evaluate_flies_the_default_policy(capsys):
    assert (
        main(["evaluate", "--controller", "default", "--path", "cttcttc", "--uavs", "6", "--episodes", "2"])
        == 0
    )
    assert "cttcttc" in capsys.readouterr().out


def test_report_command_writes_curves_and_steps_to_each_zeta(exported, tmp_path, capsys):
    run = exported[0].source.parent
    assert main(["report", "--run", str(run), "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "training_report.json").read_text())
    assert data["iterations"] == 1 and "0.1" in data["first_iteration_at_zeta"]
    assert (tmp_path / "training_report.png").stat().st_size > 10_000
    assert main(["report", "--run", str(tmp_path / "nothing")]) == 2


def test_a_warm_started_run_reports_and_exports_its_whole_lineage(exported, tmp_path):
    from corridor_safe.export.ship import lineage, training_report

    source = exported[0].source  # RUN/checkpoint.pt after one smoke iteration
    warm = replace(SMOKE, bc_steps=0, total_iterations=1, init_from=str(source))
    trainer.run_training(warm, tmp_path / "warm")
    records = lineage(tmp_path / "warm")
    assert [r["iteration"] for r in records] == [1, 2]
    assert [r["run"] for r in records] == [str(source.parent), str(tmp_path / "warm")]
    assert (
        records[1]["agent_steps"] > records[0]["agent_steps"]
        and records[1]["seconds"] > records[0]["seconds"]
    )
    trained = load_trained(tmp_path / "warm")
    assert trained.agent_steps == records[1]["agent_steps"] and trained.iteration == 1
    assert trained.warm_start == f"{source} (iteration 1)"
    assert [(link["run"], link["checkpoint"], link["iteration"]) for link in trained.lineage] == [
        (str(tmp_path / "warm"), str(tmp_path / "warm" / trainer.CHECKPOINT), 1),
        (str(source.parent), str(source), 1),
    ]
    assert trained.lineage[0]["config_sha256"] == config_sha256(warm)
    assert trained.lineage[1]["config_sha256"] == config_sha256(exported[0].config)
    report = training_report(tmp_path / "warm", tmp_path / "r.png", tmp_path / "r.json", shipped_iteration=1)
    assert [p["first_iteration"] for p in report["phases"]] == [1, 2] and report["shipped_at"][
        "iteration"
    ] == 2
    config = json.loads((tmp_path / "warm" / "config.json").read_text())
    config["config"]["init_from"] = str(tmp_path / "gone.pt")
    (tmp_path / "warm" / "config.json").write_text(json.dumps(config))
    state = trainer.load_checkpoint(tmp_path / "warm" / trainer.CHECKPOINT)
    state["config"]["init_from"] = str(tmp_path / "gone.pt")
    torch.save(state, tmp_path / "orphan.pt")
    with pytest.raises(ValueError, match="warm-started from .*gone.pt"):
        load_trained(tmp_path / "orphan.pt")
    state["config"]["init_from"] = str(tmp_path / "loop.pt")  # a chain that comes back to itself
    torch.save(state, tmp_path / "loop.pt")
    with pytest.raises(ValueError, match="comes back to it"):
        load_trained(tmp_path / "loop.pt")
    with pytest.raises(ValueError, match="no progress.jsonl"):
        lineage(tmp_path / "warm")
    config["config"]["init_from"] = str(
        tmp_path / "warm" / trainer.CHECKPOINT
    )  # its progress comes from itself
    (tmp_path / "warm" / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="comes back to it"):
        lineage(tmp_path / "warm")


def test_bench_act_writes_one_record_per_target_precision_and_object_count(tmp_path, capsys):
    out = tmp_path / "act.json"
    assert main(["bench", "act", "--calls", "30", "--views", "5", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    rows = {(r["target"], r["precision"], r["objects"]) for r in data["results"]}
    for k in (0, 6, 20):
        assert {("actor", "int8", k), ("actor", "fp32", k), ("shield", "-", k), ("act", "int8", k)} <= rows
    assert all(r["p50_us"] <= r["p99_us"] <= r["max_us"] and r["calls"] == 30 for r in data["results"])
    assert data["cpu"] and data["threads"] == 1


def test_the_config_hash_survives_a_new_config_field_and_tracks_every_change():
    recorded = json.loads((ASSETS_DIR / MANIFEST).read_text())["metadata"]
    warm_start = recorded["warm_start"].rsplit(" (iteration ", 1)[0]  # the recipe's --init-from, as recorded
    shipped = replace(load_config(ASSETS_DIR.parents[1] / "configs" / "default.toml"), init_from=warm_start)
    defaults = TrainConfig().to_dict()
    for field in (k for k, v in shipped.to_dict().items() if v == defaults[k]):
        older = TrainConfig.from_dict({k: v for k, v in shipped.to_dict().items() if k != field})
        assert config_sha256(older) == config_sha256(shipped), field  # a checkpoint written before the field
    assert config_sha256(replace(shipped, epochs=shipped.epochs + 1)) != config_sha256(shipped)
    assert recorded["config_sha256"] == config_sha256(shipped)  # trained with configs/default.toml
