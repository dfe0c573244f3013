"""The shield's rows are exact for one step at the trained control period only: any other dt is refused,
naming dt, by ShieldConfig and by SafePolicy."""

import types

import pytest

from corridor_safe import DEFAULT_SCENARIO, SafePolicy, Scenario, ScriptedActor
from corridor_safe.shields import CBFShield, ShieldConfig


@pytest.mark.parametrize("dt", [0.1, 0.5, 0.999999, 2.0])
def test_shield_config_refuses_any_other_control_period(dt):
    with pytest.raises(ValueError, match=r"scenario\.dt must be 1\.0 s.*got " + str(dt)):
        ShieldConfig(scenario=Scenario(dt=dt))


def test_safe_policy_refuses_a_shield_built_for_another_period():
    stand_in = types.SimpleNamespace(filter=lambda *args: None, config=types.SimpleNamespace())
    stand_in.config.scenario = DEFAULT_SCENARIO.with_(dt=0.5)
    stand_in.config.accel_offset = 0.2
    with pytest.raises(ValueError, match=r"scenario\.dt must be 1\.0 s.*re-send"):
        SafePolicy(ScriptedActor(), stand_in)


def test_the_trained_period_is_accepted():
    assert ShieldConfig(scenario=Scenario(dt=1.0)).scenario.dt == 1.0
    assert SafePolicy(ScriptedActor(), CBFShield()).scenario.dt == 1.0
