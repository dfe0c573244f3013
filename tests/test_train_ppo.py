import argparse
import json
import os
import signal
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
CONFIGS = Path(__file__).resolve().parents[1] / "configs"

from corridor_safe.core.env import ARRIVED, BREACHED, COLLIDED_UAV, EpisodeOutcome  # noqa: E402
from corridor_safe.shields import CBFShield  # noqa: E402
from corridor_safe.train import trainer  # noqa: E402
from corridor_safe.train.cli import add_train_parser  # noqa: E402
from corridor_safe.train.config import TrainConfig, load_config  # noqa: E402
from corridor_safe.train.models import beta_distribution, make_model, to_tensors  # noqa: E402
from corridor_safe.train.ppo import (  # noqa: E402
    Curriculum,
    behaviour_cloning,
    collect_rollout,
    generalized_advantages,
    make_env,
    make_optimizer,
    ppo_update,
    scripted_dataset,
    set_learning_rate,
)

SMOKE = load_config(CONFIGS / "smoke.toml")


def params(model_state):
    return {k: v.clone() for k, v in model_state.items()}


def assert_same_state(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The smoke run in one go, its final checkpoint (TensorBoard on, which must not change the result)."""
    out = tmp_path_factory.mktemp("full")
    summary = trainer.run_training(replace(SMOKE, tensorboard=True), out)
    assert summary["iteration"] == SMOKE.total_iterations and not summary["interrupted"]
    assert list((out / "tb").glob("events.out.tfevents.*"))
    return trainer.load_checkpoint(out / trainer.CHECKPOINT)


# --------------------------------------------------------------------------- GAE
def test_gae_per_slot_with_termination_truncation_and_autoreset():
    g, lam = 0.9, 0.8
    # Slot 0: t0, t1 (terminated). Slot 1: t0, t1, t2 (truncated).
    # Slot 0 again: t2 (a new trajectory, terminated).
    steps = [
        dict(
            rows=np.array([0, 1]),
            value=np.array([1.0, 2.0]),
            reward=np.array([0.5, 0.1]),
            term=np.array([False, False]),
            trunc=np.array([False, False]),
        ),
        dict(
            rows=np.array([0, 1]),
            value=np.array([3.0, 4.0]),
            reward=np.array([-1.0, 0.2]),
            term=np.array([True, False]),
            trunc=np.array([False, False]),
        ),
        dict(
            rows=np.array([0, 1]),
            value=np.array([5.0, 6.0]),
            reward=np.array([2.0, 0.3]),
            term=np.array([True, False]),
            trunc=np.array([False, True]),
        ),
    ]
    adv = generalized_advantages(steps, 3, g, lam)
    # slot 0, first trajectory
    d01 = -1.0 - 3.0
    d00 = 0.5 + g * 3.0 - 1.0
    # slot 1: truncated at t2 bootstraps with its own value 6
    d12 = 0.3 + g * 6.0 - 6.0
    d11 = 0.2 + g * 6.0 - 4.0
    d10 = 0.1 + g * 4.0 - 2.0
    a12 = d12
    a11 = d11 + g * lam * a12
    a10 = d10 + g * lam * a11
    expected = [d00 + g * lam * d01, a10, d01, a11, 2.0 - 5.0, a12]
    np.testing.assert_allclose(adv, expected)


# --------------------------------------------------------------------------- one iteration
def test_rollout_stores_only_flying_uavs_and_whole_episodes():
    config = replace(SMOKE, batch_transitions=200)
    env = make_env(config, 0.3)
    model = make_model(config.model, config)
    ro = collect_rollout(model, env, config, seed=5)
    n = len(ro.actions)
    assert n >= config.batch_transitions
    assert ro.obs.self_state.shape == (n, 6) and ro.log_probs.shape == ro.values.shape == (n,)
    assert ro.actions.min() >= config.action_eps and ro.actions.max() <= 1 - config.action_eps
    # Every stored transition belongs to a recorded episode: transitions = sum of the episodes' UAV steps.
    assert n == sum(int(o.travel_time.sum()) for o in ro.outcomes)
    assert len(ro.uav_returns) == sum(o.n_uavs for o in ro.outcomes)
    # Same seed, same model, same torch RNG -> the same rollout.
    torch.manual_seed(0)
    a = collect_rollout(model, make_env(config, 0.3), config, seed=5)
    torch.manual_seed(0)
    b = collect_rollout(model, make_env(config, 0.3), config, seed=5)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.advantages, b.advantages)


def test_one_smoke_iteration_changes_parameters_with_finite_losses():
    config = SMOKE
    torch.manual_seed(0)
    model = make_model(config.model, config)
    optimizer = make_optimizer(model, config)
    before = params(model.state_dict())
    set_learning_rate(optimizer, config, 0)
    rollout = collect_rollout(model, make_env(config, 0.1), config, seed=1)
    losses = ppo_update(model, optimizer, rollout, config, np.random.default_rng(0))
    for k in ("policy_loss", "value_loss", "entropy", "loss", "approx_kl", "clip_fraction", "grad_norm"):
        assert np.isfinite(losses[k]), k
    changed = [k for k, v in model.state_dict().items() if not torch.equal(v, before[k])]
    assert "policy_out.weight" in changed and "value_out.weight" in changed
    assert any(k.startswith("encoders.") for k in changed) and any(k.startswith("decoders.") for k in changed)


def test_actor_and_critic_learning_rates_and_annealing():
    config = replace(SMOKE, actor_lr=1e-3, critic_lr=1e-4, total_iterations=4)
    model = make_model(config.model, config)
    opt = make_optimizer(model, config)
    critic = {id(p) for p in model.value_out.parameters()}
    groups = {g["name"]: g for g in opt.param_groups}
    assert {id(p) for p in groups["critic"]["params"]} == critic
    assert sum(p.numel() for g in opt.param_groups for p in g["params"]) == sum(
        p.numel() for p in model.parameters()
    )
    set_learning_rate(opt, config, 3)
    assert groups["actor"]["lr"] == pytest.approx(0.25e-3) and groups["critic"]["lr"] == pytest.approx(
        0.25e-4
    )


def test_fine_tuning_decays_the_rate_at_the_curriculum_end_to_zero():
    config = replace(SMOKE, actor_lr=1e-3, critic_lr=1e-4, total_iterations=100, finetune_iterations=4)
    opt = make_optimizer(make_model(config.model, config), config)
    assert set_learning_rate(opt, config, 20) == pytest.approx(0.8)  # curriculum running: plain annealing
    fracs = [set_learning_rate(opt, config, i, curriculum_finished_at=20) for i in range(20, 25)]
    assert fracs == pytest.approx([0.8, 0.6, 0.4, 0.2, 0.0])
    assert {g["name"]: g["lr"] for g in opt.param_groups} == {"actor": 0.0, "critic": 0.0}
    plain = replace(config, finetune_iterations=0)  # off: the finish changes nothing
    assert set_learning_rate(opt, plain, 22, curriculum_finished_at=20) == pytest.approx(0.78)


# --------------------------------------------------------------------------- curriculum and shaping
def outcome(arrived, n=4):
    return EpisodeOutcome(
        "c", np.array([ARRIVED] * arrived + [4] * (n - arrived)), np.ones(n), np.ones(n), 10
    )


def test_curriculum_follows_algorithm_1():
    c = Curriculum(replace(SMOKE, milestone_episodes=3, milestone_arrival=0.8, zeta_start=0.1, zeta_step=0.1))
    assert c.zeta == 0.1
    c.record([outcome(4), outcome(4)])
    assert not c.advance()  # fewer than 3 episodes in the window
    c.record([outcome(3)])  # mean (1 + 1 + 0.75) / 3 = 0.917 > 0.8
    assert c.advance() and c.zeta == 0.2 and not c.window
    c.record([outcome(3)] * 3)  # 0.75: not above 0.8
    assert not c.advance() and c.zeta == 0.2
    c.record([outcome(4)] * 3)  # the window keeps the last 3 episodes
    assert c.advance() and c.zeta == 0.3
    for _ in range(7):
        c.record([outcome(4)] * 3)
        assert c.advance()
    assert c.zeta == 1.0 and not c.finished  # 0.3 -> 1.0 in 7 milestones
    c.record([outcome(4)] * 3)
    assert c.advance(42) and c.zeta == 1.0 and c.finished  # the milestone at zeta = 1 ends the curriculum
    assert c.finished_at == 42
    c.record([outcome(4)] * 3)
    assert not c.advance(43) and c.finished_at == 42
    restored = Curriculum(c.config)
    restored.load_state_dict(json.loads(json.dumps(c.state_dict())))
    assert restored.state_dict() == c.state_dict()


# --------------------------------------------------------------------------- behaviour cloning
def test_behaviour_cloning_raises_the_likelihood_of_scripted_actions():
    config = replace(SMOKE, bc_steps=30, bc_transitions=600, bc_lr=3e-3, bc_minibatch=256, bc_zeta=0.3)
    torch.manual_seed(0)
    model = make_model(config.model, config)
    obs, targets = scripted_dataset(config, 300, seed=11)
    assert len(targets) >= 300 and targets.min() >= 0 and targets.max() <= 1

    def nll():
        with torch.no_grad():
            a, b, _ = model(*to_tensors(obs))
            t = torch.from_numpy(np.clip(targets, config.bc_margin, 1 - config.bc_margin))
            return -float(beta_distribution(a, b).log_prob(t).sum(-1).mean())

    before = nll()
    stats = behaviour_cloning(model, config, np.random.default_rng(0))
    assert np.isfinite(stats["bc_nll"])
    assert nll() < before - 0.3


# --------------------------------------------------------------------------- checkpoints and resume
def test_resume_matches_an_uninterrupted_run(tmp_path, uninterrupted):
    k = 1
    first = trainer.run_training(SMOKE, tmp_path, max_iterations=k)
    assert first["iteration"] == k
    ckpt = trainer.load_checkpoint(tmp_path / trainer.CHECKPOINT)
    assert ckpt["iteration"] == k and ckpt["config"] == SMOKE.to_dict()
    second = trainer.run_training(SMOKE, tmp_path, resume=True)
    assert second["iteration"] == SMOKE.total_iterations
    final = trainer.load_checkpoint(tmp_path / trainer.CHECKPOINT)
    assert_same_state(final["model"], uninterrupted["model"])
    assert final["numpy_rng"] == uninterrupted["numpy_rng"]
    assert torch.equal(final["torch_rng"], uninterrupted["torch_rng"])
    assert final["curriculum"] == uninterrupted["curriculum"]
    records = [json.loads(line) for line in (tmp_path / "progress.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in records] == [1, 2]
    # Exported weights sit beside the checkpoint with their config and observation-spec version.
    from safetensors import safe_open

    with safe_open(str(tmp_path / "model.safetensors"), "pt") as f:
        assert int(f.metadata()["obs_spec_version"]) == ckpt["obs_spec_version"]
        assert torch.equal(f.get_tensor("policy_out.weight"), final["model"]["policy_out.weight"])


def test_sigterm_mid_iteration_saves_the_last_boundary_and_resumes_exactly(
    tmp_path, uninterrupted, monkeypatch
):
    calls = []
    real_update = trainer.ppo_update

    def update_then_signal(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:  # during the second iteration's update
            os.kill(os.getpid(), signal.SIGTERM)
        return real_update(*args, **kwargs)

    monkeypatch.setattr(trainer, "ppo_update", update_then_signal)
    summary = trainer.run_training(SMOKE, tmp_path)
    assert summary["interrupted"] and summary["iteration"] == 1
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers restored
    monkeypatch.setattr(trainer, "ppo_update", real_update)
    trainer.run_training(SMOKE, tmp_path, resume=True)
    assert_same_state(trainer.load_checkpoint(tmp_path / trainer.CHECKPOINT)["model"], uninterrupted["model"])


def test_train_subcommand(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_train_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "run"
    args = parser.parse_args(["train", "--config", str(CONFIGS / "smoke.toml"), "--out", str(out)])
    args.func(args)
    assert json.loads(capsys.readouterr().out)["iteration"] == SMOKE.total_iterations
    with pytest.raises(ValueError, match="already holds a checkpoint"):
        args.func(args)
    args = parser.parse_args(["train", "--resume", str(out)])
    args.func(args)  # already complete: resumes and stops at once
    assert trainer.load_checkpoint(out / trainer.CHECKPOINT)["iteration"] == SMOKE.total_iterations
    args = parser.parse_args(["train", "--resume", str(out), "--config", str(CONFIGS / "paper.toml")])
    with pytest.raises(ValueError, match="differs"):
        args.func(args)


def test_snapshots_keep_the_state_after_every_nth_iteration(tmp_path):
    config = replace(SMOKE, bc_steps=0, total_iterations=4)
    trainer.run_training(config, tmp_path, snapshot_every=2)
    kept = sorted(p.name for p in (tmp_path / "snapshots").iterdir())
    assert kept == ["iter_2.pt", "iter_4.pt"]
    last = trainer.load_checkpoint(tmp_path / "snapshots" / "iter_4.pt")
    final = trainer.load_checkpoint(tmp_path / trainer.CHECKPOINT)
    assert (
        last["iteration"]
        == 2 * trainer.load_checkpoint(tmp_path / "snapshots" / "iter_2.pt")["iteration"]
        == 4
    )
    assert all(torch.equal(last["model"][k], v) for k, v in final["model"].items())
    assert "optimizer" not in last and last["curriculum"] == final["curriculum"]


def test_fine_tuning_ends_the_run_its_iterations_after_the_last_milestone():
    config = replace(SMOKE, finetune_iterations=3)
    curriculum = Curriculum(config)
    curriculum.finished, curriculum.finished_at = True, 5
    assert [trainer.curriculum_done(config, curriculum, i, True) for i in (5, 7, 8)] == [False, False, True]
    assert not trainer.curriculum_done(config, curriculum, 7, False)  # --keep-training cannot outlast it
    plain = replace(config, finetune_iterations=0)
    assert trainer.curriculum_done(plain, curriculum, 5, True) and not trainer.curriculum_done(
        plain, curriculum, 5, False
    )
    curriculum.finished = False
    assert not trainer.curriculum_done(config, curriculum, 100, True)


def test_the_shipped_recipe_is_the_first_one_less_bc_plus_fine_tuning_then_a_warm_started_phase():
    first = load_config(CONFIGS / "recipe-2026-12-14.toml")
    curriculum = load_config(CONFIGS / "default-curriculum.toml")
    differs = {k for k, v in first.to_dict().items() if curriculum.to_dict()[k] != v}
    assert differs == {"bc_steps", "finetune_iterations"} and curriculum.bc_steps == 0
    default = load_config(CONFIGS / "default.toml")
    differs = {k for k, v in curriculum.to_dict().items() if default.to_dict()[k] != v}
    assert differs == {
        "curriculum",
        "zeta_start",
        "total_iterations",
        "finetune_iterations",
        "actor_lr",
        "critic_lr",
        "num_uavs",
    }
    runs = CONFIGS.parent / "lab" / "runs"  # the finished runs' records: the second phase was warm-started
    phase2 = json.loads((runs / "finetune-dense" / "config.json").read_text())["config"]
    phase2 = TrainConfig.from_dict(phase2)
    assert phase2 == replace(default, init_from=phase2.init_from)
    assert Path(phase2.init_from).parts[-3:] == ("no-bc-finetune", "selected", "checkpoint.pt")
    phase1 = json.loads((runs / "no-bc-finetune" / "config.json").read_text())["config"]
    assert TrainConfig.from_dict(phase1) == curriculum


def test_shipped_configs_load_and_name_no_checkpoint():
    for path in CONFIGS.rglob("*.toml"):
        assert load_config(path).init_from == "", path
    for name in ("smoke", "default", "paper"):
        config = load_config(CONFIGS / f"{name}.toml")
        make_model(config.model, config)
    paper = load_config(CONFIGS / "paper.toml")
    assert (paper.batch_transitions, paper.minibatch_size, paper.epochs) == (16384, 1024, 4)
    assert (paper.actor_lr, paper.critic_lr, paper.gamma, paper.gae_lambda) == (1.5e-3, 1.5e-4, 0.99, 0.95)
    with pytest.raises(ValueError, match="unknown"):
        TrainConfig.from_dict({"learning_rate": 1.0})


# --------------------------------------------------------------------------- learning
def test_ppo_learns_to_fly_one_uav_through_a_short_cylinder(tmp_path):
    """One UAV, one straight cylinder of 5-6.5 m (zeta 0.1), no NCFOs, paper rewards, no shaping, no BC:
    ~40 iterations x 512 transitions (~24k UAV steps, ~25 s here) raise the arrival rate of the sampled
    policy from the untrained one's (~10%) to >= 90%, both measured on the same 150+ held-out episodes."""
    config = TrainConfig(
        seed=0,
        total_iterations=40,
        tensorboard=False,
        checkpoint_every=1000,
        d_model=32,
        n_heads=2,
        ffn_dim=32,
        embed_hidden=(32,),
        head_hidden=(64, 64, 64),
        num_envs=16,
        num_uavs=(1, 1),
        patterns=("c",),
        static_ncfos=0,
        mobile_ncfos=0,
        batch_transitions=512,
        minibatch_size=128,
        epochs=4,
        curriculum=False,
        zeta_start=0.1,
        actor_lr=3e-3,
        critic_lr=1e-3,
        ent_coef=0.0,
        shaping_coef=0.0,
    )
    evaluation = replace(config, batch_transitions=1500)

    def arrival(model):
        ro = collect_rollout(model, make_env(evaluation, 0.1), evaluation, seed=12345)
        assert len(ro.outcomes) >= 150
        return float(np.mean([o.status[0] == ARRIVED for o in ro.outcomes]))

    torch.manual_seed(config.seed)
    untrained = arrival(make_model(config.model, config))
    trainer.run_training(config, tmp_path)
    model = make_model(config.model, config)
    model.load_state_dict(trainer.load_checkpoint(tmp_path / trainer.CHECKPOINT)["model"])
    trained = arrival(model)
    print(f"arrival: untrained {untrained:.3f} -> trained {trained:.3f}")
    assert untrained < 0.5
    assert trained >= 0.9


def test_rollout_with_the_shield_in_the_loop_flies_shielded_commands():
    """An untrained policy breaches often; with the shield in the loop none of its UAVs may breach or
    collide with another UAV, and the stored actions are the policy's own (pre-shield) samples."""

    config = replace(
        SMOKE,
        num_envs=2,
        num_uavs=[4, 6],
        batch_transitions=200,
        intervention_penalty=10.0,
        static_ncfos=0,
        mobile_ncfos=0,
    )
    torch.manual_seed(0)
    model = make_model(config.model, config)
    plain = collect_rollout(model, make_env(config, 0.3), config, seed=3)
    shielded = collect_rollout(model, make_env(config, 0.3), config, seed=3, shield=CBFShield())
    status = lambda r: np.concatenate([o.status for o in r.outcomes])  # noqa: E731
    assert (status(plain) == BREACHED).sum() > 0  # the unshielded policy does breach
    assert (status(shielded) == BREACHED).sum() == 0 and (status(shielded) == COLLIDED_UAV).sum() == 0
    assert np.all((shielded.actions > 0) & (shielded.actions < 1))


# --------------------------------------------------------------------------- config variants and budget
def test_a_config_can_name_a_base_and_override_it(tmp_path):
    (tmp_path / "base.toml").write_text('seed = 3\nepochs = 2\nmodel = "DS-F"\n')
    (tmp_path / "variant.toml").write_text('base = "base.toml"\nepochs = 5\n')
    config = load_config(tmp_path / "variant.toml")
    assert (config.seed, config.epochs, config.model) == (3, 5, "DS-F")
    (tmp_path / "loop.toml").write_text('base = "loop.toml"\n')
    with pytest.raises(ValueError, match="loops"):
        load_config(tmp_path / "loop.toml")


def test_each_ablation_turns_off_one_lever_of_the_first_recipe_under_one_budget():
    default = load_config(CONFIGS / "recipe-2026-12-14.toml")
    baseline = load_config(CONFIGS / "ablations" / "baseline.toml")
    assert baseline == replace(default, max_seconds=baseline.max_seconds) and baseline.max_seconds > 0
    levers = {
        "no-shaping": {"shaping_coef"},
        "no-bc": {"bc_steps"},
        "paper-width": {"d_model", "embed_hidden"},
        "no-bucketing": {"bucket_by_objects"},
    }
    for name, changed in levers.items():
        variant = load_config(CONFIGS / "ablations" / f"{name}.toml")
        differs = {k for k, v in baseline.to_dict().items() if variant.to_dict()[k] != v}
        assert differs == changed, name


def test_training_stops_at_its_wall_clock_budget(tmp_path):
    summary = trainer.run_training(replace(SMOKE, bc_steps=0, total_iterations=3, max_seconds=1e-9), tmp_path)
    assert summary["iteration"] == 1 and not summary["interrupted"]  # the first iteration spends the budget
    assert summary["seconds"] >= 1e-9


def test_init_from_starts_a_run_from_another_runs_weights(tmp_path):
    source = replace(SMOKE, bc_steps=0, total_iterations=1)
    trainer.run_training(source, tmp_path / "source")
    trained = trainer.load_checkpoint(tmp_path / "source" / trainer.CHECKPOINT)["model"]
    warm = replace(source, init_from=str(tmp_path / "source" / trainer.CHECKPOINT))
    trainer.run_training(warm, tmp_path / "warm", max_iterations=0)
    assert_same_state(trainer.load_checkpoint(tmp_path / "warm" / trainer.CHECKPOINT)["model"], trained)
    trainer.run_training(source, tmp_path / "cold", max_iterations=0)  # same seed, no warm start
    cold = trainer.load_checkpoint(tmp_path / "cold" / trainer.CHECKPOINT)["model"]
    assert not all(torch.equal(cold[k], v) for k, v in trained.items())
    with pytest.raises(ValueError, match="do not fit"):
        trainer.run_training(replace(warm, head_hidden=(32,)), tmp_path / "misfit", max_iterations=0)
    with pytest.raises(ValueError, match="two warm starts"):
        replace(warm, bc_steps=10)


def test_the_warm_start_is_a_command_line_argument_recorded_in_the_run(tmp_path, capsys):
    source = tmp_path / "source"
    trainer.run_training(replace(SMOKE, bc_steps=0, total_iterations=1), source)
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(f'base = "{CONFIGS / "smoke.toml"}"\nbc_steps = 0\ntotal_iterations = 1\n')
    (tmp_path / "named.toml").write_text(f'base = "{recipe}"\ninit_from = "{source / trainer.CHECKPOINT}"\n')
    with pytest.raises(ValueError, match="names no checkpoint"):
        load_config(tmp_path / "named.toml")
    parser = argparse.ArgumentParser()
    add_train_parser(parser.add_subparsers(dest="command"))
    out, start = tmp_path / "warm", str(source / trainer.CHECKPOINT)
    args = parser.parse_args(["train", "--config", str(recipe), "--out", str(out), "--init-from", start])
    args.func(args)
    assert trainer.load_checkpoint(out / trainer.CHECKPOINT)["config"]["init_from"] == start
    assert json.loads((out / "config.json").read_text())["config"]["init_from"] == start
    args = parser.parse_args(["train", "--resume", str(out), "--config", str(recipe)])
    args.func(args)  # the recorded warm start is no difference from the recipe; nothing to repeat
    args = parser.parse_args(["train", "--resume", str(out), "--init-from", start])
    with pytest.raises(ValueError, match="keeps the warm start it recorded"):
        args.func(args)
    args = parser.parse_args(["train", "--config", str(recipe), "--init-from", str(tmp_path / "gone.pt")])
    with pytest.raises(ValueError, match="no such checkpoint"):
        args.func(args)
    capsys.readouterr()


def test_a_missing_or_broken_config_file_is_named(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_config(tmp_path / "nope.toml")
    (tmp_path / "bad.toml").write_text("seed = = 1\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_config(tmp_path / "bad.toml")
