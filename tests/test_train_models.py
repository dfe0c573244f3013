from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
CONFIGS = Path(__file__).resolve().parents[1] / "configs"

from corridor_safe import CorridorEnv  # noqa: E402
from corridor_safe.core.controllers import RandomController  # noqa: E402
from corridor_safe.core.kinematics import beta_action_from_local_accel, policy_action_to_local_accel  # noqa: E402
from corridor_safe.train.config import TrainConfig, load_config  # noqa: E402
from corridor_safe.train.models import beta_distribution, make_model, parameter_count, to_tensors  # noqa: E402

FAMILIES = ["HTransRL-T", "HTransRL-F", "HD-T", "HD-F", "DS-T", "DS-F", "NNO-T", "NNO-F"]
SMALL = TrainConfig(d_model=16, n_heads=2, ffn_dim=16, embed_hidden=(16,), head_hidden=(16, 16, 16))


@pytest.fixture(scope="module")
def batch():
    """Observations of crowded UAVs (12 per env, NCFOs) a few random steps after release (off the grid),
    flattened to the flying rows."""
    env = CorridorEnv(num_envs=3, num_uavs=12, patterns=("cttct",), zeta=0.5)
    env.reset(seed=3)
    controller = RandomController(seed=0)
    for _ in range(3):
        obs = env.step(controller(env)).observation
    rows = env.flying.ravel()
    flat = obs.reshape(-1)[rows]
    assert flat.object_valid.sum(-1).max() >= 3 and flat.object_valid.sum(-1).min() < flat.objects.shape[1]
    return flat


def run(model, tensors):
    with torch.no_grad():
        return model(*tensors)


def perturbed_weights(model, seed=0, scale=0.3):
    """Random, non-trivial weights (the 0.01-gain policy output would hide differences)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g))
    return model


@pytest.mark.parametrize("family", FAMILIES)
def test_outputs_do_not_depend_on_object_order_or_extra_padding(family, batch):
    torch.manual_seed(0)
    model = perturbed_weights(make_model(family, SMALL))
    s, c, cv, o, ov = to_tensors(batch)
    ref = run(model, (s, c, cv, o, ov))

    # Shuffle each row's valid objects (valid entries stay a prefix, padding stays behind).
    rng = np.random.default_rng(1)
    o2 = o.clone()
    for i, n in enumerate(ov.sum(-1).tolist()):
        perm = torch.from_numpy(rng.permutation(n))
        o2[i, :n] = o[i, perm]
    shuffled = run(model, (s, c, cv, o2, ov))

    # Five extra padding columns filled with garbage that the mask must hide.
    o3 = torch.cat([o, 7.0 * torch.ones(o.shape[0], 5, o.shape[2])], dim=1)
    ov3 = torch.cat([ov, torch.zeros(ov.shape[0], 5, dtype=torch.bool)], dim=1)
    padded = run(model, (s, c, cv, o3, ov3))

    # NNO concatenates its nearest objects in distance order, so exact distance ties (common on the release
    # grid) make it order-dependent by design: compare it on rows whose four nearest distances differ.
    rows = torch.ones(len(s), dtype=torch.bool)
    if family.startswith("NNO"):
        d, v = o[:, :4, -1], ov[:, :4]
        rows = ((d[:, 1:] > d[:, :-1]) | ~v[:, 1:]).all(-1)
        assert rows.sum() >= len(s) // 2
    for a, b in zip(ref, shuffled):
        torch.testing.assert_close(a[rows], b[rows], rtol=1e-5, atol=1e-5)
    for a, b in zip(ref, padded):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("family", FAMILIES)
def test_beta_parameters_exceed_one_and_edge_log_probs_are_finite(family, batch):
    torch.manual_seed(0)
    eps = TrainConfig().action_eps
    model = perturbed_weights(make_model(family, SMALL), seed=2, scale=0.05)
    alpha, beta, value = run(model, to_tensors(batch))
    assert alpha.shape == beta.shape == (len(batch.self_state), 3) and value.shape == (len(batch.self_state),)
    assert (alpha > 1).all() and (beta > 1).all()
    # Drive the logits far out: softplus + 1 then rounds to exactly 1 in float32 (never below) or grows large,
    # the Beta densities pile up at the domain edges, and the clamped edge actions must stay finite.
    with torch.no_grad():
        model.policy_out.bias.copy_(torch.tensor([-40.0, 40.0, 0.0, 40.0, -40.0, 0.0]))
    extreme = run(model, to_tensors(batch))[:2]
    for params in (extreme, (alpha, beta)):
        assert (params[0] >= 1).all() and (params[1] >= 1).all()
        dist = beta_distribution(*params)
        for edge in (0.0, 1.0):
            u = torch.full_like(params[0], edge).clamp(eps, 1 - eps)
            assert torch.isfinite(dist.log_prob(u)).all()
    assert (extreme[0][:, 0] == 1).all() and (extreme[1][:, 0] > 30).all()


def test_deterministic_action_is_the_beta_mean(batch):
    model = perturbed_weights(make_model("HTransRL-T", SMALL))
    alpha, beta, _ = run(model, to_tensors(batch))
    mean = model.deterministic(alpha, beta)
    torch.testing.assert_close(mean, beta_distribution(alpha, beta).mean)
    torch.manual_seed(0)
    sample_mean = beta_distribution(alpha[:4], beta[:4]).sample((20000,)).mean(0)
    torch.testing.assert_close(sample_mean, mean[:4], atol=0.01, rtol=0)


def test_to_tensors_trims_padding_and_handles_no_objects():
    env = CorridorEnv(
        num_envs=1, num_uavs=1, patterns=("c",), static_ncfos=0, mobile_ncfos=0, object_capacity=8
    )
    obs = env.reset(seed=0).reshape(-1)
    assert obs.objects.shape[1] == 8
    s, c, cv, o, ov = to_tensors(obs)
    assert o.shape == (1, 0, 10) and ov.shape == (1, 0)
    for family in FAMILIES:
        alpha, beta, value = run(make_model(family, SMALL), (s, c, cv, o, ov))
        assert torch.isfinite(alpha).all() and torch.isfinite(value).all()


def test_initial_policy_is_nearly_uniform_beta():
    model = make_model("HTransRL-T", SMALL)
    env = CorridorEnv(num_envs=2, num_uavs=6, patterns=("cttct",))
    alpha, beta, _ = run(model, to_tensors(env.reset(seed=0).reshape(-1)))
    base = 1.0 + np.log(2.0)  # softplus(0) + 1
    assert torch.allclose(alpha, torch.full_like(alpha, base), atol=0.05)
    assert torch.allclose(beta, torch.full_like(beta, base), atol=0.05)


def test_make_model_rejects_unknown_names():
    for bad in ("HTransRL", "HTransRL-X", "LSTM-T"):
        with pytest.raises(ValueError):
            make_model(bad, SMALL)


def test_paper_config_parameter_count():
    """The paper's sizes: 501,575 parameters (the paper reports 1,226,822; train/models.py says why)."""
    config = load_config(CONFIGS / "paper.toml")
    assert parameter_count(make_model("HTransRL-T", config)) == 501_575
    # -F drops the 4-dim one-hot from the corridor embedding's first layer (4 x 64 weights).
    assert parameter_count(make_model("HTransRL-F", config)) == 501_575 - 4 * 64


def test_inverse_eq12_round_trips_local_accelerations():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(2000, 3))
    a *= 0.3 * rng.uniform(size=(2000, 1)) ** (1 / 3) / np.linalg.norm(a, axis=1, keepdims=True)
    a[:3] = [[0.2, 0.0, 0.0], [-0.2, -0.0, 0.1], [0.0, 0.0, -0.3]]  # a_y = 0 edges, straight back
    u = beta_action_from_local_accel(a)
    assert u.min() >= 0.0 and u.max() <= 1.0
    np.testing.assert_allclose(policy_action_to_local_accel(u), a, atol=1e-12)
