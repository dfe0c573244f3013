"""``intervened`` means the command flown differs from the nominal by more than INTERVENTION_THRESHOLD
(0.01 m/s^2), on the shield's results and in the evaluation record, which also reports the mean
|a_flown - a_nominal| and the share of agent-steps per shield status."""

from __future__ import annotations

import math

import numpy as np

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.runtime.bench import filter_view, record_views
from corridor_safe.runtime.evaluation import episode_seeds, evaluate_setting, run_batch
from corridor_safe.shields import INTERVENTION_THRESHOLD, STATUSES, CBFShield, ShieldConfig


def test_the_threshold_is_a_hundredth_of_a_metre_per_second_squared():
    assert INTERVENTION_THRESHOLD == 0.01


def test_a_shield_result_is_an_intervention_exactly_when_it_moves_the_command_past_the_threshold():
    """Flight views with 6 and 20 sensed objects (recorded under the linear-braking shield), filtered under
    both safe sets; some answers of the linear-braking closed form move the command by less than the
    threshold (a row that barely binds) and are not interventions."""
    linear = ShieldConfig(safe_set="linear_braking")
    views = [v for k in (6, 20) for v in record_views(k, 300, shield=CBFShield(linear))]
    for config in (ShieldConfig(), linear):
        results = [filter_view(CBFShield(config), v) for v in views]
        for r in results:
            change = np.linalg.norm(r.accel - r.nominal)
            assert r.intervened == (change > INTERVENTION_THRESHOLD)
            assert math.isclose(r.correction, change, rel_tol=1e-14)
            if r.status == "nominal":
                assert not r.intervened
    assert any(r.intervened for r in results)
    assert any(r.status == "solved_closed_form" and not r.intervened for r in results)


class RecordingScripted(ScriptedController):
    """The scripted controller, keeping every nominal command it returns (global frame, m/s^2)."""

    def __init__(self):
        super().__init__()
        self.nominals: list[np.ndarray] = []

    def __call__(self, env):
        nominal = super().__call__(env)
        self.nominals.append((nominal.copy(), env.flying.copy()))
        return nominal


def test_the_record_counts_interventions_mean_correction_and_status_shares():
    """Two shielded episodes (scripted, 12 UAVs) flown once to see every command, once for the record."""
    controllers: list[RecordingScripted] = []

    def make():
        controllers.append(RecordingScripted())
        return controllers[-1]

    flown, statuses = [], []

    def on_step(env, step):
        flown.append(np.asarray(step.accel).copy())
        statuses.append(step.shielded.status.copy())

    seeds = episode_seeds(0, 2)
    run_batch(make, seeds, CBFShield(), on_step=on_step, patterns=("cttcttc",), num_uavs=12)
    changes, status_counts = [], dict.fromkeys(STATUSES, 0)
    for (nominal, flying), accel, status in zip(controllers[0].nominals, flown, statuses):
        changes.extend(np.linalg.norm(accel - nominal, axis=-1)[flying])
        for code in status[flying]:
            status_counts[STATUSES[code]] += 1
    changes = np.array(changes)

    record = evaluate_setting(ScriptedController, "cttcttc", 12, 2, 0, batch=2, shield=CBFShield())
    steps = record["agent_steps"]
    assert steps == len(changes)
    assert record["shield_interventions"] == int((changes > INTERVENTION_THRESHOLD).sum())
    assert math.isclose(record["shield_delta_a_mean"], changes.mean(), rel_tol=1e-12)
    assert record["shield_status_share"] == {name: n / steps for name, n in status_counts.items()}
    assert math.isclose(sum(record["shield_status_share"].values()), 1.0)
    assert record["shield_intervention_rate"] < 1.0 - record["shield_status_share"]["nominal"]
