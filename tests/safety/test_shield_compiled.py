"""The compiled common path (shields/_fast.c) against the numpy code it copies: same statuses, same rows,
the same command to rounding, and it hands to the numpy code exactly what that code does not answer in
closed form."""

import numpy as np
import pytest
from corridor_safe.shields import COMPILED, CBFShield
from corridor_safe.runtime.bench import record_views

from tests.safety.helpers import NOMINALS, nominal, random_safe_state

ANSWERED_IN_C = ("nominal", "solved_closed_form")


def test_the_install_built_the_extension():
    """setup.py builds it as optional (a host without a compiler still installs): here it must exist,
    or every other test in this file would silently compare the numpy code with itself."""
    assert COMPILED


def compare(views_or_states, call):
    compiled, numpy_only = CBFShield(), CBFShield(compiled=False)
    statuses, not_in_c = {}, 0
    for item in views_or_states:
        a, b = call(compiled, item), call(numpy_only, item)
        assert a.status == b.status and a.rows == b.rows, (a, b)
        assert np.max(np.abs(a.accel - b.accel)) <= 1e-12 and abs(a.slack - b.slack) <= 1e-12, (a, b)
        statuses[a.status] = statuses.get(a.status, 0) + 1
        not_in_c += a.status not in ANSWERED_IN_C
    # The numpy code ran for a call exactly when its answer is one the compiled path does not give (or
    # the numpy closed form answered after the compiled one declined - which this also rules out).
    assert compiled.deferred == not_in_c
    return statuses


@pytest.mark.skipif(not COMPILED, reason="the extension is not built")
@pytest.mark.parametrize("objects", [0, 6, 20])
def test_compiled_and_numpy_paths_agree_on_simulated_views(objects):
    views = record_views(objects, 400, seed=1)
    statuses = compare(
        views,
        lambda shield, v: shield._filter_one(
            v["pos"],
            v["vel"],
            v["a_nom"],
            v["route_arrays"],
            0,
            v["corridor"],
            v["obj_pos"],
            v["obj_vel"],
            v["coop"],
            v["mobile"],
        ),
    )
    assert statuses.get("solved_closed_form", 0) >= 200


@pytest.mark.skipif(not COMPILED, reason="the extension is not built")
def test_compiled_and_numpy_paths_agree_on_random_safe_states_and_adversarial_nominals():
    """Cylinders and tori of every allowed size, neighbours and static objects, mobile objects too."""
    rng = np.random.default_rng(7)
    cases = []
    for i in range(1500):
        state = random_safe_state(CBFShield(), rng, max_objects=4)
        mobile = (rng.uniform(size=len(state["coop"])) < 0.3) & ~state["coop"]
        state["obj_vel"] = np.where(mobile[:, None], rng.normal(size=(len(mobile), 3)), state["obj_vel"])
        cases.append((state, nominal(NOMINALS[i % len(NOMINALS)], state, rng), mobile))
    statuses = compare(
        cases,
        lambda shield, case: shield.filter(
            case[0]["pos"],
            case[0]["vel"],
            case[1],
            case[0]["route"],
            case[0]["corridor"],
            case[0]["obj_pos"],
            case[0]["obj_vel"],
            case[0]["coop"],
            case[2],
        ),
    )
    assert statuses.get("solved_closed_form", 0) >= 500 and statuses.get("nominal", 0) >= 50


@pytest.mark.skipif(not COMPILED, reason="the extension is not built")
def test_non_contiguous_inputs_are_copied_not_refused():
    shield = CBFShield()
    state = random_safe_state(shield, np.random.default_rng(3), max_objects=3)
    wide = np.zeros((len(state["obj_pos"]), 6))
    wide[:, ::2] = state["obj_pos"]
    a = shield.filter(
        state["pos"],
        state["vel"],
        np.array([0.3, 0.0, 0.0]),
        state["route"],
        state["corridor"],
        wide[:, ::2],
        state["obj_vel"],
        state["coop"],
    )
    b = shield.filter(
        state["pos"],
        state["vel"],
        np.array([0.3, 0.0, 0.0]),
        state["route"],
        state["corridor"],
        state["obj_pos"],
        state["obj_vel"],
        state["coop"],
    )
    assert np.array_equal(a.accel, b.accel) and a.status == b.status


def test_without_the_extension_the_shield_runs_its_numpy_code():
    """A host without a C compiler installs the package without _fast: the shield must still work, on the
    numpy code alone, with the same answers."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    code = f"""
import json, sys
import numpy as np
sys.modules["corridor_safe.shields._fast"] = None  # as if the extension had not been built
sys.path.insert(0, {str(Path(__file__).parent)!r})
from corridor_safe.shields import COMPILED, CBFShield
from helpers import random_safe_state
shield, rng, results = CBFShield(), np.random.default_rng(5), []
for _ in range(20):
    s = random_safe_state(shield, rng, max_objects=3)
    r = shield.filter(s["pos"], s["vel"], rng.uniform(-0.3, 0.3, 3), s["route"], s["corridor"], s["obj_pos"],
                      s["obj_vel"], s["coop"])
    results.append([r.status, r.accel.tolist()])
print(json.dumps({{"compiled": COMPILED, "uses_c": shield.compiled, "results": results}}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["compiled"] is False and got["uses_c"] is False
    shield, rng = CBFShield(), np.random.default_rng(5)
    for status, accel in got["results"]:
        s = random_safe_state(shield, rng, max_objects=3)
        r = shield.filter(
            s["pos"],
            s["vel"],
            rng.uniform(-0.3, 0.3, 3),
            s["route"],
            s["corridor"],
            s["obj_pos"],
            s["obj_vel"],
            s["coop"],
        )
        assert status == r.status and np.max(np.abs(np.array(accel) - r.accel)) <= 1e-12


@pytest.mark.skipif(not COMPILED, reason="the extension is not built")
def test_the_extension_refuses_a_configuration_vector_of_the_wrong_length():
    from corridor_safe.shields import _fast

    shield = CBFShield()
    state = random_safe_state(shield, np.random.default_rng(4), max_objects=0)
    ra = shield._route_arrays(state["route"])
    args = (
        (shield._shapes(ra, 0, state["corridor"]).packed,),
        False,
        state["pos"],
        state["vel"],
        np.zeros(3),
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        np.zeros(0, bool),
        np.zeros(0, bool),
    )
    assert _fast.filter(shield._compiled_config, *args)[0] in (0, 1, 2)
    for bad in (shield._compiled_config[:-3], np.append(shield._compiled_config, 0.0)):
        with pytest.raises(ValueError, match="configuration vector"):
            _fast.filter(bad, *args)
